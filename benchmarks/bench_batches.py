"""Stage II batch making (what `pretrain` and `train_regressor` do before every step), side by side
with the implementation it replaced, on this machine.

1. Crop resampling of a 64-image batch from 80 px cached crops to 64 px: torchvision's `roi_align`
   with 2x2 samples per output pixel (the earlier `cut_crops`) against `grid_sample` with one
   bilinear sample (`shapepose.data.augment.cut_crops`), and the mean absolute difference of the two
   on smooth (low-pass) images. Then ``cut_crops``' sampling grid (an outer sum of two rows per
   image) against the ``F.affine_grid`` it replaced, with the same ``grid_sample`` after it.
2. Blur of the ~20% of a batch chosen for it: torchvision's `gaussian_blur` image by image against
   one grouped convolution (`shapepose.data.augment.blur`; the same values).
3. Selecting a batch's rows for the box jitter and the translation target: `iloc` on the whole
   instance table against `iloc` on the numeric columns alone (`ImageMaker.columns`).
4. The three together against one training step of the profile's regressor (ResNet-10s, 64 px,
   `bench_backbones.network_step`): the share of a step that making its batch took before and after.

Run: `python benchmarks/bench_batches.py [--batch 64] [--threads 2]`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torchvision.ops import roi_align
from torchvision.transforms.functional import gaussian_blur

from bench_backbones import network_step
from shapepose.data.augment import blur, cut_crops
from shapepose.runtime import set_threads
from shapepose.train.batches import BATCH_COLUMNS


def ms_per_call(fn, repeats: int = 30) -> float:
    """Mean milliseconds of ``fn()`` over ``repeats`` calls after two warm-up calls."""
    for _ in range(2):
        fn()
    tic = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - tic) / repeats * 1e3


def roi_align_crops(cache: torch.Tensor, cache_boxes: np.ndarray, boxes: np.ndarray,
                    size: int) -> torch.Tensor:
    """The earlier ``cut_crops``: ``roi_align``, 2x2 samples per output pixel."""
    scale = cache.shape[1] / cache_boxes[:, 2]
    x0 = (boxes[:, 0] - boxes[:, 2] / 2 - (cache_boxes[:, 0] - cache_boxes[:, 2] / 2)) * scale
    y0 = (boxes[:, 1] - boxes[:, 2] / 2 - (cache_boxes[:, 1] - cache_boxes[:, 2] / 2)) * scale
    side = boxes[:, 2] * scale
    rois = np.stack([np.arange(len(boxes)), x0, y0, x0 + side, y0 + side], axis=1)
    images = cache.permute(0, 3, 1, 2).float().div_(255.0)
    return roi_align(images, torch.from_numpy(rois).float(), output_size=size, spatial_scale=1.0,
                     sampling_ratio=2, aligned=True)


def affine_grid_crops(cache: torch.Tensor, cache_boxes: np.ndarray, boxes: np.ndarray,
                      size: int) -> torch.Tensor:
    """The earlier ``cut_crops`` grid: ``F.affine_grid`` of each image's scale and shift."""
    s_cache = cache.shape[1]
    scale = s_cache / cache_boxes[:, 2]
    cx = (boxes[:, 0] - (cache_boxes[:, 0] - cache_boxes[:, 2] / 2)) * scale
    cy = (boxes[:, 1] - (cache_boxes[:, 1] - cache_boxes[:, 2] / 2)) * scale
    theta = np.zeros((len(boxes), 2, 3))
    theta[:, 0, 0] = theta[:, 1, 1] = boxes[:, 2] * scale / s_cache
    theta[:, 0, 2] = 2 * cx / s_cache - 1
    theta[:, 1, 2] = 2 * cy / s_cache - 1
    grid = F.affine_grid(torch.from_numpy(theta).float(), [len(boxes), 3, size, size],
                         align_corners=False)
    images = cache.permute(0, 3, 1, 2).float().div_(255.0)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def blur_per_image(images: torch.Tensor, sigmas: np.ndarray) -> torch.Tensor:
    """The earlier ``blur``: torchvision's ``gaussian_blur`` on each chosen image."""
    out = images.clone()
    for i in np.flatnonzero(sigmas > 0):
        out[i] = gaussian_blur(images[i], kernel_size=5, sigma=float(sigmas[i]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    set_threads(args.threads)
    rng = np.random.default_rng(0)
    n, cache_px, size = args.batch, 80, 64
    smooth = F.interpolate(torch.rand(n, 3, 10, 10), size=(cache_px, cache_px), mode="bicubic")
    cache = (smooth.clamp(0, 1) * 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous()
    cache_boxes = np.tile([100.0, 100.0, 130.0], (n, 1))        # crop margin 0.15 around a 100 px box
    boxes = np.stack([100 + rng.uniform(-5, 5, n), 100 + rng.uniform(-5, 5, n),
                      110 * (1 + rng.uniform(-0.05, 0.05, n))], axis=1)  # input margin 0.05, jitter
    before = ms_per_call(lambda: roi_align_crops(cache, cache_boxes, boxes, size))
    after = ms_per_call(lambda: cut_crops(cache, cache_boxes, boxes, size))
    parts = [(before, after)]
    diff = float((roi_align_crops(cache, cache_boxes, boxes, size)
                  - cut_crops(cache, cache_boxes, boxes, size)).abs().mean())
    print(f"crop resampling ({n} images, {cache_px} -> {size} px): roi_align 2x2 {before:.1f} ms, "
          f"grid_sample {after:.1f} ms (x{before / after:.1f}); mean |difference| {diff:.4f} "
          "of the [0, 1] range")
    grid_before = ms_per_call(lambda: affine_grid_crops(cache, cache_boxes, boxes, size))
    grid_diff = float((affine_grid_crops(cache, cache_boxes, boxes, size)
                       - cut_crops(cache, cache_boxes, boxes, size)).abs().max())
    print(f"  the same resampling with F.affine_grid's grid {grid_before:.2f} ms, with the outer sum's "
          f"{after:.2f} ms (x{grid_before / after:.2f}); max |difference| {grid_diff:.1e}")

    images = cut_crops(cache, cache_boxes, boxes, size)
    sigmas = np.where(rng.random(n) < 0.2, rng.uniform(0.5, 1.5, n), 0.0)
    before = ms_per_call(lambda: blur_per_image(images, sigmas))
    after = ms_per_call(lambda: blur(images, sigmas))
    parts.append((before, after))
    same = torch.allclose(blur_per_image(images, sigmas), blur(images, sigmas), atol=1e-6)
    print(f"blur ({int((sigmas > 0).sum())} of {n} images): per image {before:.2f} ms, grouped "
          f"convolution {after:.2f} ms (x{before / after:.1f}); same values: {same}")

    rows = 32_000
    table = pd.DataFrame({c: rng.normal(size=rows) for c in BATCH_COLUMNS})
    for k in range(9):
        table[f"r{k // 3}{k % 3}"] = rng.normal(size=rows)
    for c in ("instance_id", "image_path", "category", "split"):
        table[c] = pd.array([f"{c}/{i:06d}" for i in range(rows)], dtype="string[pyarrow]")
    for c in ("truncated", "occluded", "difficult"):
        table[c] = rng.random(rows) < 0.1
    columns = table[list(BATCH_COLUMNS)].astype(np.float64)
    batch = rng.permutation(rows)[:n]
    before = ms_per_call(lambda: (table.iloc[batch], table.iloc[batch]), repeats=100)
    after = ms_per_call(lambda: (columns.iloc[batch], columns.iloc[batch]), repeats=100)
    parts.append((before, after))
    print(f"row selection (twice per batch, {rows} rows): whole table {before:.2f} ms, numeric "
          f"columns {after:.2f} ms (x{before / after:.1f})")

    step = ms_per_call(network_step("resnet10s", size, n, torch.bfloat16), repeats=10)
    made_before, made_after = (sum(p[i] for p in parts) for i in (0, 1))
    print(f"batch making against a resnet10s training step ({step:.0f} ms): before {made_before:.1f} ms "
          f"({made_before / (made_before + step):.0%} of step + batch), after {made_after:.1f} ms "
          f"({made_after / (made_after + step):.0%})")


if __name__ == "__main__":
    main()
