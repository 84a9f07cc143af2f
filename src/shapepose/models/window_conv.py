"""2D convolutions whose weight gradient on small maps is one matrix product (CPU).

oneDNN's backward-weights kernel runs at a fraction of its forward speed on the small maps of the
last ResNet stages at 64 px: for a 256-channel 3x3 convolution in bf16 on one thread, 4x4 maps
took 9-10 ms against 1.6 ms forward, 2x2 maps 7-8 ms against 1.2 ms (a micro-benchmark of
``aten.convolution_backward``). ``python benchmarks/bench_backbones.py`` times one convolution's
forward and backward both ways (its last table) and whole training steps. On these maps the
weight gradient is cheap to write as a matrix product: the output gradient, (positions, out
channels), times the input's kernel windows, (positions, in channels x taps), an im2col of a few
thousand rows. The forward pass and the input gradient stay oneDNN's; the weight gradient is the
same sum in another order (equal up to rounding), so nothing else changes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# Output maps of at most this many positions (4x4) take the matrix-product weight gradient; on 8x8
# maps oneDNN's kernel is already faster than the im2col.
MAX_POSITIONS = 16


def window_weight_grad(grad: torch.Tensor, x: torch.Tensor, kernel: int, stride: int,
                       padding: int) -> torch.Tensor:
    """dL/dW (out, in, kernel, kernel) of ``conv2d(x, W, stride, padding)`` given dL/dy ``grad``:
    the sum over images and output positions of the gradient times the input window under each
    kernel tap, as one (out x positions) @ (positions x taps*in) product.

    The windows are one strided view of the padded channels-last input, copied once; the product
    comes out in (out, kernel, kernel, in) order, which is the channels-last layout of the weight,
    so a channels-last parameter takes it without another copy."""
    b, out_ch, ho, wo = grad.shape
    in_ch = x.shape[1]
    padded = F.pad(x, (padding,) * 4).permute(0, 2, 3, 1).contiguous()  # (B, H, W, C)
    sb, sh, sw, sc = padded.stride()
    windows = padded.as_strided((b, ho, wo, kernel, kernel, in_ch),
                                (sb, sh * stride, sw * stride, sh, sw, sc))
    products = grad.permute(0, 2, 3, 1).reshape(b * ho * wo, out_ch).t() @ windows.reshape(
        b * ho * wo, kernel * kernel * in_ch)
    return products.view(out_ch, kernel, kernel, in_ch).permute(0, 3, 1, 2)


class _WindowGradConv(torch.autograd.Function):
    """conv2d without bias (square kernel, stride and padding) with :func:`window_weight_grad`."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, stride: int,
                padding: int) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding = stride, padding
        return F.conv2d(x, weight, None, stride, padding)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        s, p = ctx.stride, ctx.padding
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad, x, weight, None, [s, s], [p, p], [1, 1], False, [0, 0], 1,
                [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            grad_w = window_weight_grad(grad, x, weight.shape[-1], s, p)
        return grad_x, grad_w, None, None


class WindowGradConv2d(nn.Conv2d):
    """An ``nn.Conv2d`` (no bias, groups 1, no dilation, square geometry) that trains on CPU with
    :func:`window_weight_grad` where its output map has at most :data:`MAX_POSITIONS` positions.

    Under CPU autocast it computes in the autocast dtype, as ``nn.Conv2d`` does; on other devices,
    on larger maps and without autograd it is ``nn.Conv2d``."""

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor,
                      bias: torch.Tensor | None) -> torch.Tensor:
        k, s, p = self.kernel_size[0], self.stride[0], self.padding[0]
        ho, wo = ((n + 2 * p - k) // s + 1 for n in x.shape[-2:])
        if x.device.type != "cpu" or not torch.is_grad_enabled() or ho * wo > MAX_POSITIONS:
            return super()._conv_forward(x, weight, bias)
        dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
        with torch.autocast("cpu", enabled=False):
            return _WindowGradConv.apply(x.to(dtype), weight.to(dtype), s, p)


def _convertible(conv: nn.Conv2d) -> bool:
    square = (len(set(conv.kernel_size)) == len(set(conv.stride)) == len(set(conv.padding)) == 1)
    return (type(conv) is nn.Conv2d and conv.bias is None and conv.groups == 1 and square
            and conv.kernel_size[0] > 1 and conv.dilation == (1, 1)
            and conv.padding_mode == "zeros" and not isinstance(conv.padding, str))


def use_window_weight_grad(net: nn.Module) -> nn.Module:
    """Make every plain bias-free ``nn.Conv2d`` of ``net`` with a kernel larger than 1x1 a
    :class:`WindowGradConv2d`, in place (same parameters and ``state_dict``), and return ``net``.
    A 1x1 convolution's weight gradient is already one matrix product in oneDNN, and the
    window copy only slows it down."""
    for module in net.modules():
        if isinstance(module, nn.Conv2d) and _convertible(module):
            module.__class__ = WindowGradConv2d
    return net
