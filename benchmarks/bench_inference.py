"""Stage II inference throughput and retrieval cost, measured side by side on this machine.

1. Evaluation images/s (crop resampling + network + decoding + retrieval, as `evaluate` runs it)
   against a bare backbone forward on the same batches: the pipeline's overhead as a ratio, and
   each step's share of the pipeline's time (crop resampling, forward, decoding, retrieval).
2. Nearest-embedding retrieval time against database size (79 to 100k vectors).

Run: `python benchmarks/bench_inference.py [--backbone resnet10] [--size 64] [--batch 64]`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from shapepose.data.augment import cut_crops, normalize
from shapepose.decoding import Decoder, decode, nearest_shapes
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.runtime import autocast, select_device, set_threads


def best_of(fn, repeats: int = 5) -> float:
    """Minimum wall time of ``fn()`` over ``repeats`` runs (after one warm-up), waiting for CUDA."""
    fn()
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - tic)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbone", default="resnet10")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    set_threads(args.threads)
    torch.manual_seed(0)
    device = select_device()
    spec = RegressorSpec(args.backbone, "disentangled", n_shapes=79, n_bins=32, n_translation_bins=27)
    model = RegressionNet(spec).eval().to(device, memory_format=torch.channels_last)
    decoder = Decoder(RotationCodec(rotation_bins(32)), TranslationCodec([-0.5] * 3, [1.5] * 3, 3),
                      torch.randn(79, 1024), (0, 512)).to(device)
    cache = torch.randint(0, 255, (args.batch, 80, 80, 3), dtype=torch.uint8)
    cache_boxes = np.tile([40.0, 40.0, 80.0], (args.batch, 1))
    boxes = np.tile([40.0, 40.0, 70.0], (args.batch, 1))
    images = normalize(cut_crops(cache.to(device), cache_boxes, boxes, args.size)).contiguous(
        memory_format=torch.channels_last)

    print(f"{args.backbone} at {args.size}px, batch {args.batch}, {args.threads} threads, bf16 autocast, "
          f"on {device}")
    with torch.no_grad(), autocast(device, torch.bfloat16):
        bare = best_of(lambda: model.backbone(images))

        def crops() -> torch.Tensor:      # as `evaluate` runs it: uint8 crops to the device first
            return normalize(cut_crops(cache.to(device), cache_boxes, boxes, args.size)).contiguous(
                memory_format=torch.channels_last)

        def full() -> None:
            decode(model(crops()), decoder)

        whole = best_of(full)
        out = model(images)
        a, b = decoder.retrieval_slice
        steps = {"crop resampling": best_of(crops),
                 "forward": best_of(lambda: model(images)),
                 "decoding and retrieval": best_of(lambda: decode(out, decoder))}
        retrieval = best_of(lambda: nearest_shapes(out["embedding"].float()[:, a:b],
                                                   decoder.shape_db[:, a:b], 5))
    print(f"  bare backbone forward: {args.batch / bare:8.0f} images/s")
    print(f"  evaluation pipeline:   {args.batch / whole:8.0f} images/s  (overhead x{whole / bare:.2f})")
    print("  share of the pipeline's time per step (each timed alone):")
    for name, t in steps.items():
        print(f"    {name:<24} {t * 1e3:7.2f} ms  {t / whole:6.1%}")
    print(f"      of which retrieval   {retrieval * 1e3:7.2f} ms  {retrieval / whole:6.1%}")
    print(f"    (of the forward, the backbone {bare * 1e3:.2f} ms: {bare / whole:.1%})")

    print("retrieval (L2 nearest, top-5) of one batch of 512-d queries against the database:")
    query = torch.randn(args.batch, 512, device=device)
    base = None
    for m in (79, 1_000, 10_000, 100_000):
        db = torch.randn(m, 512, device=device)
        t = best_of(lambda: nearest_shapes(query, db, 5), repeats=3)
        base = base or t
        print(f"  {m:>7} vectors: {t * 1e3:8.2f} ms per batch ({t / base:6.1f}x the 79-model database)")


if __name__ == "__main__":
    main()
