"""The matrix-product weight gradient of small-map convolutions against PyTorch's own."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from shapepose.models.regression import build_backbone
from shapepose.models.window_conv import (MAX_POSITIONS, WindowGradConv2d, use_window_weight_grad,
                                          window_weight_grad)


@pytest.mark.parametrize("kernel,stride,padding,side", [(3, 1, 1, 4), (3, 2, 1, 4), (3, 1, 1, 2),
                                                        (1, 2, 0, 8), (7, 4, 3, 9), (3, 1, 0, 5)])
def test_window_weight_grad_is_the_convolutions_weight_gradient(kernel: int, stride: int,
                                                                padding: int, side: int) -> None:
    torch.manual_seed(0)
    x = torch.randn(3, 5, side, side, dtype=torch.float64)
    w = torch.randn(6, 5, kernel, kernel, dtype=torch.float64, requires_grad=True)
    y = torch.nn.functional.conv2d(x, w, stride=stride, padding=padding)
    grad = torch.randn_like(y)
    y.backward(grad)
    assert torch.allclose(window_weight_grad(grad, x, kernel, stride, padding), w.grad, atol=1e-10)


def _pair(stride: int) -> tuple[nn.Conv2d, nn.Conv2d]:
    torch.manual_seed(1)
    stock = nn.Conv2d(8, 16, 3, stride, 1, bias=False)
    window = nn.Conv2d(8, 16, 3, stride, 1, bias=False)
    window.load_state_dict(stock.state_dict())
    return stock, use_window_weight_grad(window)


@pytest.mark.parametrize("side,stride", [(4, 1), (2, 1), (8, 2), (8, 1)])
def test_a_window_conv_trains_like_nn_conv2d(side: int, stride: int) -> None:
    """Same output and gradients in fp32, on small maps (the matrix product) and larger ones
    (``nn.Conv2d`` itself: 8x8 at stride 1 has 64 positions)."""
    stock, window = _pair(stride)
    assert type(window) is WindowGradConv2d
    x = torch.randn(4, 8, side, side).contiguous(memory_format=torch.channels_last)
    grads = []
    for conv in (stock, window):
        xi = x.clone().requires_grad_()
        y = conv(xi)
        y.backward(torch.ones_like(y) * torch.arange(y.numel()).view_as(y).sin())
        grads.append((y, xi.grad, conv.weight.grad))
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-5)


def test_under_bf16_autocast_it_computes_in_bf16_and_its_gradients_agree() -> None:
    stock, window = _pair(1)
    x = torch.randn(16, 8, 4, 4).contiguous(memory_format=torch.channels_last)
    outs, grads = [], []
    for conv in (stock, window):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = conv(x)
        outs.append(y)
        y.float().square().sum().backward()
        grads.append(conv.weight.grad)
    assert outs[0].dtype == outs[1].dtype == torch.bfloat16
    assert torch.equal(outs[0], outs[1])  # the forward pass is the same kernel
    assert grads[1].dtype == torch.float32
    assert ((grads[0] - grads[1]).norm() / grads[0].norm()) < 1e-2  # bf16 rounding


def test_only_plain_convolutions_are_converted_and_the_state_dict_keeps_its_keys() -> None:
    net = nn.Sequential(nn.Conv2d(3, 4, 3, bias=False), nn.Conv2d(4, 4, 3, groups=2, bias=False),
                        nn.Conv2d(4, 4, 3), nn.Conv2d(4, 4, 3, dilation=2, bias=False),
                        nn.Conv2d(4, 4, 1, stride=2, bias=False))
    keys = list(net.state_dict())
    use_window_weight_grad(net)
    assert [type(m) is WindowGradConv2d for m in net] == [True, False, False, False, False]
    assert list(net.state_dict()) == keys


def test_every_backbone_convolution_but_the_1x1_is_a_window_conv_with_small_maps_at_64px() -> None:
    net = build_backbone("resnet10s4")
    convs = [m for m in net.modules() if isinstance(m, nn.Conv2d) and m.kernel_size != (1, 1)]
    assert convs and all(type(m) is WindowGradConv2d for m in convs)
    sides = []
    for conv in convs:
        conv.register_forward_hook(lambda m, i, o: sides.append(o.shape[-1] * o.shape[-2]))
    net(torch.randn(2, 3, 64, 64))
    assert min(sides) <= MAX_POSITIONS < max(sides)
