"""Stage II training throughput of the candidate backbones, and where a step's time goes.

1. Training images/s (forward, backward and AdamW step of the whole regression network with a
   32-bin head, bf16 autocast, channels-last, as `train_regressor` runs it) of each backbone at the
   profile's input size, with the ratio to the first (``resnet10``; ``--backbones`` names
   others). The candidates are run four times, interleaved (``resnet10, resnet10s, ...,
   resnet10, resnet10s, ...``), and each gets its better round: the
   host's speed drifts by 10% within minutes, which one pass would read as a difference.
   A ``(stock)`` row is the same network with oneDNN's weight gradient everywhere instead of the
   matrix product on small maps (:mod:`shapepose.models.window_conv`).
2. One 3x3 convolution of each ResNet stage at its map size, forward+backward, with oneDNN's weight
   gradient and with the matrix product: at 64 px the last stage works on 2x2 maps, where 512
   channels cost several times what their FLOPs predict.

Run: `python benchmarks/bench_backbones.py [--size 64] [--batch 64] [--threads 2] [--precision bf16]
[--backbones resnet10s4 resnet50]`
(``--precision fp32``: no autocast; on a CPU without bf16 instructions, bf16 is emulated and many
times slower than fp32).
"""

from __future__ import annotations

import argparse
import time

import torch

from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.models.window_conv import WindowGradConv2d, use_window_weight_grad
from shapepose.runtime import autocast, resolve_dtype, set_threads
from shapepose.train.schedule import make_optimizer


def images_per_s(step, batch: int, repeats: int = 8) -> float:
    """Images per second of ``step()`` (after two warm-up steps)."""
    for _ in range(2):
        step()
    tic = time.perf_counter()
    for _ in range(repeats):
        step()
    return batch * repeats / (time.perf_counter() - tic)


def network_step(backbone: str, size: int, batch: int, dtype: torch.dtype | None, window: bool = True):
    model = RegressionNet(RegressorSpec(backbone, "disentangled", 79, 32, 27)).to(
        memory_format=torch.channels_last)
    if not window:
        for module in model.modules():
            if type(module) is WindowGradConv2d:
                module.__class__ = torch.nn.Conv2d
    optimizer = make_optimizer(model, lr=1e-3, weight_decay=0.05)  # the stages' optimiser
    images = torch.randn(batch, 3, size, size).contiguous(memory_format=torch.channels_last)

    def step() -> None:
        with autocast(torch.device("cpu"), dtype):
            out = model(images)
        loss = sum(v.float().square().mean() for v in out.values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def conv_step(channels: int, side: int, batch: int, dtype: torch.dtype | None, window: bool):
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, bias=False).to(memory_format=torch.channels_last)
    if window:
        use_window_weight_grad(conv)
    x = torch.randn(batch, channels, side, side).contiguous(memory_format=torch.channels_last).requires_grad_()

    def step() -> None:
        with autocast(torch.device("cpu"), dtype):
            y = conv(x)
        y.float().sum().backward()
    return step


#: The default networks: the slim ResNets, each with and without the window weight gradient.
CANDIDATES = ("resnet10", "resnet10s", "resnet10s (stock)", "resnet10s4", "resnet10s4 (stock)",
              "resnet8s4", "resnet18")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precision", choices=("bf16", "fp32"), default="bf16")
    parser.add_argument("--backbones", nargs="+", default=list(CANDIDATES),
                        help="the networks to time; the ratios are to the first")
    args = parser.parse_args()
    set_threads(args.threads)
    dtype = resolve_dtype(args.precision, torch.device("cpu"))
    print(f"training step, {args.size} px, batch {args.batch}, {args.threads} threads, "
          f"{args.precision}")
    candidates = args.backbones
    steps = {name: network_step(name.split()[0], args.size, args.batch, dtype, "stock" not in name)
             for name in candidates}
    rates = {name: 0.0 for name in candidates}
    for _ in range(4):
        for name in candidates:
            rates[name] = max(rates[name], images_per_s(steps[name], args.batch))
    for name in candidates:
        print(f"  {name:<18} {rates[name]:7.0f} images/s  x{rates[name] / rates[candidates[0]]:.2f}")
    print("one 3x3 convolution per stage, forward+backward (the stage's map at this input size)")
    side = args.size // 4
    print("  (oneDNN's weight gradient | the matrix product of shapepose.models.window_conv)")
    for channels in (64, 128, 256, 512):
        macs = 2 * 3 * 9 * channels * channels * side * side  # fwd + 2 bwd products, per image
        cells = []
        for window in (False, True):
            rate = images_per_s(conv_step(channels, side, args.batch, dtype, window), args.batch)
            cells.append(f"{rate:7.0f} images/s, {rate * macs / 1e9:6.1f} GMAC/s")
        print(f"  {channels:>3} channels at {side}x{side}: " + " | ".join(cells))
        side = max(1, side // 2)


if __name__ == "__main__":
    main()
