"""Stage II training throughput of the candidate backbones, and where a step's time goes.

1. Training images/s (forward, backward and AdamW step of the whole regression network with a
   32-bin head, bf16 autocast, channels-last, as `train_regressor` runs it) of each backbone at the
   profile's input size, with the ratio to ``resnet10``.
2. One 3x3 convolution of each ResNet stage at its map size, forward+backward: at 64 px the last
   stage works on 2x2 maps, where 512 channels cost several times what their FLOPs predict.

Run: `python benchmarks/bench_backbones.py [--size 64] [--batch 64] [--threads 2] [--precision bf16]`
(``--precision fp32``: no autocast; on a CPU without bf16 instructions, bf16 is emulated and many
times slower than fp32).
"""

from __future__ import annotations

import argparse
import time

import torch

from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.runtime import autocast, resolve_dtype, set_threads


def images_per_s(step, batch: int, repeats: int = 8) -> float:
    """Images per second of ``step()`` (after two warm-up steps)."""
    for _ in range(2):
        step()
    tic = time.perf_counter()
    for _ in range(repeats):
        step()
    return batch * repeats / (time.perf_counter() - tic)


def network_step(backbone: str, size: int, batch: int, dtype: torch.dtype | None):
    model = RegressionNet(RegressorSpec(backbone, "none", 79, 32, 27)).to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    images = torch.randn(batch, 3, size, size).contiguous(memory_format=torch.channels_last)

    def step() -> None:
        with autocast(torch.device("cpu"), dtype):
            out = model(images)
        loss = sum(v.float().square().mean() for v in out.values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def conv_step(channels: int, side: int, batch: int, dtype: torch.dtype | None):
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, bias=False).to(memory_format=torch.channels_last)
    x = torch.randn(batch, channels, side, side).contiguous(memory_format=torch.channels_last).requires_grad_()

    def step() -> None:
        with autocast(torch.device("cpu"), dtype):
            y = conv(x)
        y.float().sum().backward()
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precision", choices=("bf16", "fp32"), default="bf16")
    args = parser.parse_args()
    set_threads(args.threads)
    dtype = resolve_dtype(args.precision, torch.device("cpu"))
    print(f"training step, {args.size} px, batch {args.batch}, {args.threads} threads, "
          f"{args.precision}")
    base = None
    for backbone in ("resnet10", "resnet10s", "resnet18"):
        rate = images_per_s(network_step(backbone, args.size, args.batch, dtype), args.batch)
        base = base or rate
        print(f"  {backbone:<10} {rate:7.0f} images/s  x{rate / base:.2f}")
    print("one 3x3 convolution per stage, forward+backward (the stage's map at this input size)")
    side = args.size // 4
    for channels in (64, 128, 256, 512):
        rate = images_per_s(conv_step(channels, side, args.batch, dtype), args.batch)
        macs = 2 * 3 * 9 * channels * channels * side * side  # fwd + 2 bwd products, per image
        print(f"  {channels:>3} channels at {side}x{side}: {rate:7.0f} images/s, "
              f"{rate * macs / 1e9:6.1f} GMAC/s")
        side = max(1, side // 2)


if __name__ == "__main__":
    main()
