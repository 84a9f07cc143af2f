"""Network inputs for Stage II: square crops resampled in memory from the crop cache.

The cache (``shapepose.data.crops``) holds, for every instance, a uint8 square crop of side
``crop_side`` (original pixels) centred on ``(crop_cx, crop_cy)`` and resampled to ``S x S``: cache
coordinate ``c`` in ``[0, S)`` is image coordinate ``crop_c - crop_side / 2 + c * crop_side / S``.
The network sees a square box around the object (side ``max(w, h)`` times ``1 + 2 * INPUT_MARGIN``),
jittered during training, cut out of the cached crop by bilinear resampling (``grid_sample``: the
network box is about as many cache pixels wide as the network input, so one sample per output pixel
loses nothing and costs a tenth of ``roi_align``'s 2x2 supersampling on CPU); blur is applied with
probability ``blur_p``. The translation target is computed against the box actually used.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

from shapepose.geometry.camera import crop_translation

INPUT_MARGIN = 0.05
IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)


def object_boxes(df: pd.DataFrame) -> np.ndarray:
    """The un-jittered network box of every row: (cx, cy, side) in image pixels, shape ``Nx3``."""
    w = (df["x2"] - df["x1"]).to_numpy(np.float64)
    h = (df["y2"] - df["y1"]).to_numpy(np.float64)
    cx = (df["x1"].to_numpy(np.float64) + df["x2"].to_numpy(np.float64)) / 2
    cy = (df["y1"].to_numpy(np.float64) + df["y2"].to_numpy(np.float64)) / 2
    return np.stack([cx, cy, np.maximum(w, h) * (1 + 2 * INPUT_MARGIN)], axis=1)


def jitter_boxes(df: pd.DataFrame, boxes: np.ndarray, amount: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Shift the centre by up to ``amount`` of the object's width/height and scale the side by up
    to ``1 +- amount`` (the paper's 5% jitter of the object's dimension)."""
    w = (df["x2"] - df["x1"]).to_numpy(np.float64)
    h = (df["y2"] - df["y1"]).to_numpy(np.float64)
    u = rng.uniform(-amount, amount, size=(len(boxes), 3))
    out = boxes.copy()
    out[:, 0] += u[:, 0] * w
    out[:, 1] += u[:, 1] * h
    out[:, 2] *= 1 + u[:, 2]
    return out


def translation_targets(df: pd.DataFrame, boxes: np.ndarray) -> np.ndarray:
    """Up-to-scale translation of each object relative to its network box, ``Nx3`` float32."""
    side = boxes[:, 2]
    t = crop_translation(df["px"].to_numpy(np.float64), df["py"].to_numpy(np.float64),
                         df["distance"].to_numpy(np.float64), boxes[:, 0] - side / 2,
                         boxes[:, 1] - side / 2, side, side,
                         (df["viewport"] * df["focal"]).to_numpy(np.float64))
    return t.astype(np.float32)


def cut_crops(cache: torch.Tensor, cache_boxes: np.ndarray, boxes: np.ndarray,
              size: int) -> torch.Tensor:
    """Resample the network boxes out of cached crops: ``(B,S,S,3) uint8 -> (B,3,size,size)`` float in
    [0, 1], on the device of ``cache`` (move the uint8 crops there first: a quarter of the bytes of
    the float images, and the resampling runs on the GPU). ``cache_boxes``/``boxes`` are
    (cx, cy, side) in image pixels."""
    s_cache = cache.shape[1]
    scale = s_cache / cache_boxes[:, 2]
    cx = (boxes[:, 0] - (cache_boxes[:, 0] - cache_boxes[:, 2] / 2)) * scale
    cy = (boxes[:, 1] - (cache_boxes[:, 1] - cache_boxes[:, 2] / 2)) * scale
    side = boxes[:, 2] * scale
    # The map from output to cache coordinates, both normalised to [-1, 1] at pixel edges
    # (align_corners=False): output pixel j samples cache pixel x0 + (j + 0.5) * side / size. It is
    # a scale and a shift per axis, so the sampling grid is an outer sum of two rows per image
    # (``F.affine_grid``'s grid without its batched matrix product, a fifth of a batch's cost).
    centres = (2 * np.arange(size) + 1) / size - 1
    grid_x = (side / s_cache)[:, None] * centres + (2 * cx / s_cache - 1)[:, None]
    grid_y = (side / s_cache)[:, None] * centres + (2 * cy / s_cache - 1)[:, None]
    grid_x, grid_y = (torch.from_numpy(g).float().to(cache.device) for g in (grid_x, grid_y))
    grid = torch.stack((grid_x[:, None, :].expand(-1, size, -1),
                        grid_y[:, :, None].expand(-1, -1, size)), dim=-1)
    images = cache.permute(0, 3, 1, 2).float().div_(255.0)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def blur_sigmas(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """The blur of ``n`` images: sigma (0.5-1.5 px) for each image chosen with probability ``p``,
    0 for the others. Drawn for a whole batch, so that a rank blurring its shard blurs what one
    process would."""
    chosen = rng.random(n) < p
    sigmas = np.zeros(n)
    sigmas[chosen] = rng.uniform(0.5, 1.5, size=int(chosen.sum()))
    return sigmas


def blur(images: torch.Tensor, sigmas: np.ndarray) -> torch.Tensor:
    """Gaussian-blur (5 px kernel, reflected borders) each image whose sigma is > 0, in one grouped
    convolution over the chosen images; returns a copy when any is chosen."""
    chosen = np.flatnonzero(sigmas > 0)
    if len(chosen) == 0:
        return images
    n, (c, h, w) = len(chosen), images.shape[1:]
    x = torch.arange(5, dtype=torch.float32, device=images.device) - 2
    sigma = torch.from_numpy(sigmas[chosen]).float().to(images.device)
    # softmax of -x^2 / (2 sigma^2) over the 5 taps: each image's 1-D Gaussian, normalised to sum 1
    k1 = torch.softmax(-0.5 * (x[None] / sigma[:, None]) ** 2, dim=1)
    kernels = (k1[:, :, None] * k1[:, None, :]).repeat_interleave(c, dim=0)[:, None]
    index = torch.from_numpy(chosen).to(images.device)
    padded = F.pad(images[index].reshape(1, n * c, h, w), (2, 2, 2, 2), mode="reflect")
    out = images.clone()
    out[index] = F.conv2d(padded, kernels.to(images.dtype), groups=n * c).reshape(n, c, h, w)
    return out


def normalize(images: torch.Tensor) -> torch.Tensor:
    """ImageNet normalisation (the pretrained backbones expect it; harmless from scratch)."""
    return (images - IMAGENET_MEAN.to(images.device)) / IMAGENET_STD.to(images.device)
