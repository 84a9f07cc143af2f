"""How far each training stage's step is from what the core can do: FLOPs per sample, achieved
FLOP/s per core, and that as a fraction of the core's peak for the precision the stages use.

For the Stage I step (`train_embedding`: the embedding network on 32³ volumes), the `pretrain` step
(the backbone with a CAD-model classifier) and the Stage II step (`train_regressor`: the full
regression network, 32 bins, disentangled embedding), each at the `cpu` profile's sizes, with the
stages' optimiser (`train.schedule.make_optimizer`) and memory layouts:

- FLOPs per sample: `torch.utils.flop_counter.FlopCounterMode` over one forward and backward pass
  (matrix products and convolutions; a multiply-add counts 2), divided by the batch;
- the step's time split into making the batch (Stage I: rotating the volumes and encoding the
  rotations; Stage II: cutting, blurring and normalising the crops), forward, backward and the
  optimiser step, each the median over the timed steps;
- achieved FLOP/s per thread = FLOPs of a step / its forward+backward time (the optimiser and the
  data do no counted FLOPs), and its fraction of the peak.

The peak per core is the CPU's vector arithmetic at its nominal clock (the "@ x.xxGHz" of its model
name, else the kernel's current MHz): fp32, 2 FMA units x lanes (16 with AVX-512, 8 with AVX2) x 2
FLOPs; bf16, AMX's 1,024 multiply-adds a cycle, or AVX512-BF16's 2 x 32. Turbo clocks and a single
FMA unit (some Xeon Silver parts) move it by up to 2x, and a virtual machine may report no nominal
clock at all: the fraction is an order of magnitude, not a measurement of the hardware. So the
table also sets each step against a measured ceiling, the rate of one large matrix product
(2,048², best of 5) in the same precision on the same threads: what the core's best-tuned kernel
reaches, whatever the clock.

Run: `python benchmarks/bench_roofline.py [--threads 1] [--steps 6] [--precision auto|fp32|bf16]`
(one thread, as each stage of `make repro` runs).
"""

from __future__ import annotations

import argparse
import re
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from shapepose.categories import CATEGORIES
from shapepose.data.augment import blur, blur_sigmas, cut_crops, normalize
from shapepose.data.voxels import VolumeRotator, voxelize_models
from shapepose.geometry.bins import RotationCodec
from shapepose.geometry.rotations import random_rotations
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.losses import rotation_bin_loss, rotation_delta_loss, shape_loss
from shapepose.models.embedding import EmbeddingNet
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.runtime import autocast, resolve_dtype, set_threads
from shapepose.synth.cad import build_database
from shapepose.train.pretrain import ShapeClassifier
from shapepose.train.schedule import make_optimizer

PHASES = ("data", "forward", "backward", "optimiser")


@dataclass
class Step:
    """One training step in parts: ``data()`` makes the inputs, ``forward(inputs)`` returns the
    loss; the optimiser steps the ``model``'s parameters."""

    name: str
    batch: int
    model: torch.nn.Module
    data: Callable[[], tuple]
    forward: Callable[..., torch.Tensor]


def cpu_flags() -> set[str]:
    """The CPU's feature flags (/proc/cpuinfo; empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    match = re.search(r"^flags\s*:(.*)$", text, re.M)
    return set(match.group(1).split()) if match else set()


def nominal_ghz() -> float | None:
    """The model name's nominal clock, else the kernel's current one (GHz)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    match = re.search(r"^model name\s*:.*@\s*([\d.]+)\s*GHz", text, re.M)
    if match:
        return float(match.group(1))
    match = re.search(r"^cpu MHz\s*:\s*([\d.]+)", text, re.M)
    return float(match.group(1)) / 1000 if match else None


def peak_flops_per_cycle(flags: set[str], dtype: torch.dtype | None) -> tuple[float, str]:
    """FLOPs a core can do a cycle in ``dtype`` (None: fp32) and how that was reckoned."""
    if dtype == torch.bfloat16:
        if "amx_bf16" in flags:
            return 2048.0, "AMX: 1,024 bf16 multiply-adds a cycle"
        if "avx512_bf16" in flags:
            return 128.0, "AVX512-BF16: 2 units x 32 bf16 multiply-adds"
        return float("nan"), "no bf16 instructions (bf16 is emulated)"
    lanes = 16 if "avx512f" in flags else 8 if "avx2" in flags else 4
    return 2 * lanes * 2.0, f"fp32: 2 FMA units x {lanes} lanes x 2"


def stage1_step(batch: int) -> Step:
    """`train_embedding`'s step at the cpu profile's sizes (32³, 79 models, 32 bins)."""
    models = [m for c in build_database(list(CATEGORIES)).values() for m in c]
    _, _, samples = voxelize_models([m.mesh() for m in models])
    rotator = VolumeRotator(samples)
    codec = RotationCodec(rotation_bins(32, "hopf"))
    rng = np.random.default_rng(0)
    net = EmbeddingNet("disentangled", len(models), 32, dropout=False, pose_hidden=512).to(
        memory_format=torch.channels_last_3d)

    def data() -> tuple:
        ids = torch.as_tensor(rng.integers(0, len(models), batch))
        R = torch.as_tensor(random_rotations(batch, rng), dtype=torch.float32)
        labels, deltas = codec.encode(R)
        return rotator(ids, R).contiguous(memory_format=torch.channels_last_3d), ids, labels, deltas

    def forward(x, ids, labels, deltas) -> torch.Tensor:
        out = net(x)
        return (shape_loss(out["shape_logits"], ids) + rotation_bin_loss(out["bin_logits"], labels)
                + rotation_delta_loss(out["sixd"], deltas, labels))
    return Step("Stage I (train_embedding)", batch, net, data, forward)


def crops_data(batch: int, size: int) -> Callable[[], tuple]:
    """Batches as `pretrain` and `train_regressor` make them from the 80 px crop cache."""
    rng = np.random.default_rng(0)
    cache = torch.from_numpy(rng.integers(0, 256, (batch, 80, 80, 3), dtype=np.uint8))
    cache_boxes = np.tile([40.0, 40.0, 80.0], (batch, 1))

    def data() -> tuple:
        boxes = cache_boxes * np.array([1.0, 1.0, 0.8]) + rng.normal(0, 2.0, (batch, 3))
        images = blur(cut_crops(cache, cache_boxes, boxes, size), blur_sigmas(batch, 0.2, rng))
        return (normalize(images).contiguous(memory_format=torch.channels_last),)
    return data


def pretrain_step(batch: int, size: int, backbone: str) -> Step:
    """`pretrain`'s step: the backbone and a linear classifier over the 79 CAD models."""
    net = ShapeClassifier(backbone, 79).to(memory_format=torch.channels_last)
    labels = torch.randint(0, 79, (batch,), generator=torch.Generator().manual_seed(0))
    return Step("pretrain", batch, net, crops_data(batch, size),
                lambda x: torch.nn.functional.cross_entropy(net(x).float(), labels))


def stage2_step(batch: int, size: int, backbone: str) -> Step:
    """`train_regressor`'s step of `full-b32` (its loss terms stood in for by squared outputs)."""
    net = RegressionNet(RegressorSpec(backbone, "disentangled", 79, 32, 27)).to(
        memory_format=torch.channels_last)
    return Step("Stage II (train_regressor)", batch, net, crops_data(batch, size),
                lambda x: sum(v.float().square().mean() for v in net(x).values()))


def flops_per_step(step: Step, dtype: torch.dtype | None) -> int:
    """FLOPs of one forward and backward pass of ``step``."""
    inputs = step.data()
    counter = FlopCounterMode(display=False)
    with counter:
        with autocast(torch.device("cpu"), dtype):
            loss = step.forward(*inputs)
        loss.backward()
    step.model.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def timed_parts(step: Step, dtype: torch.dtype | None, steps: int) -> dict[str, float]:
    """Median seconds of each phase over ``steps`` steps, after two warm-up steps."""
    optimizer = make_optimizer(step.model, lr=1e-4, weight_decay=0.05)
    times: dict[str, list[float]] = {p: [] for p in PHASES}
    for k in range(steps + 2):
        t0 = time.perf_counter()
        inputs = step.data()
        t1 = time.perf_counter()
        with autocast(torch.device("cpu"), dtype):
            loss = step.forward(*inputs)
        t2 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        optimizer.step()
        t4 = time.perf_counter()
        if k >= 2:
            for phase, seconds in zip(PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                times[phase].append(seconds)
    return {p: statistics.median(v) for p, v in times.items()}


def gemm_rate(dtype: torch.dtype | None, n: int = 2048, repeats: int = 5) -> float:
    """FLOP/s of one ``n x n`` matrix product in ``dtype`` (fp32 when None), best of ``repeats``:
    the ceiling a convolution lowered to matrix products can reach on these threads."""
    a = torch.randn(n, n, dtype=dtype or torch.float32)
    b = torch.randn(n, n, dtype=dtype or torch.float32)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 / best


def step_arguments(doc: str) -> argparse.ArgumentParser:
    """The command line of a benchmark of the three training steps (this one, bench_compile)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--size", type=int, default=64, help="Stage II input size (cpu profile)")
    parser.add_argument("--backbone", default="resnet10s4", help="regressor.backbone")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                        help="device.precision (auto: bf16 where the CPU has bf16 instructions)")
    return parser


def training_steps(args: argparse.Namespace) -> list[Callable[[], Step]]:
    """Builders of the Stage I, ``pretrain`` and Stage II steps at ``args``' sizes."""
    return [lambda: stage1_step(args.batch),
            lambda: pretrain_step(args.batch, args.size, args.backbone),
            lambda: stage2_step(args.batch, args.size, args.backbone)]


def main() -> None:
    args = step_arguments(__doc__).parse_args()
    set_threads(args.threads)
    dtype = resolve_dtype(args.precision, torch.device("cpu"))
    flags = cpu_flags()
    per_cycle, how = peak_flops_per_cycle(flags, dtype)
    ghz = nominal_ghz()
    peak = per_cycle * (ghz or float("nan")) * 1e9
    precision = "bf16" if dtype == torch.bfloat16 else "fp32"
    gemm = gemm_rate(dtype) / args.threads
    clock = f"{ghz:.2f} GHz" if ghz else "an unknown clock"
    print(f"precision {precision}, {args.threads} thread(s); peak per core {peak / 1e9:.0f} GFLOP/s "
          f"({how}, at {clock}); a 2,048² matrix product {gemm / 1e9:.1f} GFLOP/s per thread "
          f"({gemm / peak:.0%} of that peak)\n")
    print("| step | batch | GFLOPs / sample | data ms | forward ms | backward ms | optimiser ms | "
          "step ms | GFLOP/s per thread | of peak | of the matrix product |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for build in training_steps(args):
        torch.manual_seed(0)
        step = build()
        flops = flops_per_step(step, dtype)
        parts = timed_parts(step, dtype, args.steps)
        rate = flops / (parts["forward"] + parts["backward"]) / args.threads
        cells = " | ".join(f"{parts[p] * 1e3:.1f}" for p in PHASES)
        print(f"| {step.name} | {step.batch} | {flops / step.batch / 1e9:.2f} | {cells} | "
              f"{sum(parts.values()) * 1e3:.1f} | {rate / 1e9:.1f} | {rate / peak:.1%} | "
              f"{rate / gemm:.0%} |", flush=True)
    print("\nGFLOP/s per thread = the counted FLOPs of forward and backward / their time; the data "
          "and optimiser columns do no counted FLOPs.")


if __name__ == "__main__":
    main()
