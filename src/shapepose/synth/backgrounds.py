"""SynthPascal surfaces: natural-photo crops and procedural textures for backgrounds, clutter and
occluders, drawn from named families so that a test split can use a family no training image saw.

Families. ``training`` photos are scikit-image's bundled photographs (today's SynthPascal set);
``held_out`` photos are other offline images (scikit-image's retina and document scans, matplotlib's
sample photographs, two colourised elevation maps), used only by the appearance-shifted split.
Procedural kinds: ``stripes``, ``checks``, ``noise``, ``gradient`` (the default look), ``plasma``,
``mosaic``, ``dots`` (added by the randomised training look) and ``voronoi`` (held out).
"""

from __future__ import annotations

import colorsys
import functools
from dataclasses import dataclass

import cv2
import matplotlib
import matplotlib.cbook
import numpy as np
import skimage.data

TRAINING_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field", "immunohistochemistry",
                   "camera", "brick", "grass", "gravel", "coins", "moon", "clock", "cell")
STEREO = "stereo_motorcycle"
HELD_OUT_SKIMAGE = ("retina", "page", "text")
HELD_OUT_MATPLOTLIB = ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png")
HELD_OUT_ELEVATION = (("jacksboro_fault_dem.npz", "elevation", "gist_earth"), ("topobathy.npz", "topo", "terrain"))
DEFAULT_KINDS = ("stripes", "checks", "noise", "gradient")
RANDOMIZED_KINDS = DEFAULT_KINDS + ("plasma", "mosaic", "dots")
HELD_OUT_KINDS = ("voronoi",)
PHOTO_LONG_SIDE = 640   # photos are stored at most this large: crops never need more detail


@dataclass(frozen=True)
class Surfaces:
    """Where a look's backgrounds and occluder textures come from."""

    photos: str                      # "training" | "held_out"
    kinds: tuple[str, ...]           # procedural texture kinds
    photo_share: float = 0.8         # backgrounds that are photo crops (the rest procedural)


def _rgb(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    img = np.ascontiguousarray(img[..., :3])
    scale = PHOTO_LONG_SIDE / max(img.shape[:2])
    if scale < 1.0:
        img = cv2.resize(img, (round(img.shape[1] * scale), round(img.shape[0] * scale)),
                         interpolation=cv2.INTER_AREA)
    return img


def _elevation(name: str, key: str, cmap: str) -> np.ndarray:
    z = np.load(matplotlib.cbook.get_sample_data(name, asfileobj=False))[key].astype(np.float64)
    z = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
    return (matplotlib.colormaps[cmap](z)[..., :3] * 255).astype(np.uint8)


@functools.lru_cache(maxsize=2)
def photos(family: str = "training") -> tuple[np.ndarray, ...]:
    """The photographs of a family (read offline from installed packages), RGB uint8."""
    if family == "training":
        images = [getattr(skimage.data, name)() for name in TRAINING_PHOTOS]
        left, right, _ = getattr(skimage.data, STEREO)()
        images += [left, right]
    elif family == "held_out":
        images = [getattr(skimage.data, name)() for name in HELD_OUT_SKIMAGE]
        for name in HELD_OUT_MATPLOTLIB:
            bgr = cv2.imread(str(matplotlib.cbook.get_sample_data(name, asfileobj=False)))
            images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        images += [_elevation(*spec) for spec in HELD_OUT_ELEVATION]
    else:
        raise ValueError(f"unknown photo family {family!r}: expected 'training' or 'held_out'")
    return tuple(_rgb(img) for img in images)


def random_colour(rng: np.random.Generator) -> np.ndarray:
    """A random saturated-ish RGB colour in [0, 1]."""
    hue, sat, val = rng.uniform(0, 1), min(rng.uniform(0, 255) ** 0.9 * 1.3, 255.0) / 255.0, rng.uniform(60, 250) / 255.0
    return np.array(colorsys.hsv_to_rgb(hue, sat, val))


def _channel_lut(table: np.ndarray) -> np.ndarray:
    """A (256, 3) table as the (256, 1, 3) uint8 lookup table cv2.LUT applies per channel."""
    return np.clip(np.rint(table), 0, 255).astype(np.uint8).reshape(256, 1, 3)


def photo_crop(rng: np.random.Generator, width: int, height: int, family: str = "training") -> np.ndarray:
    """A random crop of a random photo of ``family``, rescaled, maybe flipped, colour-cast,
    ``(H,W,3)`` uint8."""
    pool = photos(family)
    img = pool[rng.integers(len(pool))]
    h, w = img.shape[:2]
    scale = rng.uniform(0.35, 1.0)
    ch, cw = max(8, int(h * scale)), max(8, int(min(w, h * scale * width / height)))
    y0, x0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    crop = cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (width, height), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        crop = cv2.flip(crop, 1)
    cast = rng.uniform(0.7, 1.25, 3) * rng.uniform(0.7, 1.15)
    return cv2.LUT(crop, _channel_lut(np.arange(256)[:, None] * cast))


def _blend(t: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """``c1 (1 - t) + c2 t`` per pixel for a weight map ``t`` in [0, 1] (quantised to 256 levels),
    uint8 RGB, through a lookup table (numpy broadcasting over a trailing axis of 3 is slow)."""
    level = cv2.convertScaleAbs(np.asarray(t, np.float32), alpha=255.0)
    ramp = np.linspace(0.0, 1.0, 256)[:, None]
    return cv2.LUT(cv2.merge([level, level, level]), _channel_lut(c1 + ramp * (c2 - c1)))


def _flat(width: int, height: int, colour: np.ndarray) -> np.ndarray:
    """An ``(H,W,3)`` uint8 image of one colour (0-255 floats)."""
    return cv2.merge([np.full((height, width), int(round(v)), np.uint8) for v in colour])


def _noise(rng: np.random.Generator, width: int, height: int, cell: int) -> np.ndarray:
    small = rng.random((max(2, height // cell), max(2, width // cell))).astype(np.float32)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)


def procedural_texture(rng: np.random.Generator, width: int, height: int,
                       kinds: tuple[str, ...] = DEFAULT_KINDS) -> np.ndarray:
    """A procedural texture of one of ``kinds`` in random colours, ``(H,W,3)`` uint8."""
    c1, c2 = (random_colour(rng) * 255 for _ in range(2))
    xx = np.arange(width, dtype=np.float32)[None, :]
    yy = np.arange(height, dtype=np.float32)[:, None]
    kind = kinds[rng.integers(len(kinds))]
    if kind == "stripes":
        angle, period = rng.uniform(0, np.pi), rng.uniform(4, 30)
        t = (np.sin((xx * np.cos(angle) + yy * np.sin(angle)) * 2 * np.pi / period) > 0)
    elif kind == "checks":
        cell = rng.uniform(4, 25)
        t = (np.floor(xx / cell) + np.floor(yy / cell)) % 2
    elif kind == "noise":
        t = _noise(rng, width, height, 12)
    elif kind == "gradient":
        angle = rng.uniform(0, 2 * np.pi)
        t = xx * np.cos(angle) + yy * np.sin(angle)
        t = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    elif kind == "plasma":
        t = sum(_noise(rng, width, height, cell) * w for cell, w in ((48, 0.5), (16, 0.3), (5, 0.2)))
        t = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    elif kind == "mosaic":
        out = _flat(width, height, c1)
        for _ in range(int(rng.integers(6, 20))):
            pts = np.stack([rng.integers(-width // 4, width + width // 4, 3),
                            rng.integers(-height // 4, height + height // 4, 3)], 1).astype(np.int32)
            cv2.fillPoly(out, [pts], tuple(int(v) for v in random_colour(rng) * 255))
        return out
    elif kind == "dots":
        out = _flat(width, height, c1)
        radius = max(1, int(rng.uniform(1, 8)))
        for _ in range(int(rng.integers(10, 60))):
            centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
            cv2.circle(out, centre, radius, tuple(int(v) for v in c2), -1)
        return out
    elif kind == "voronoi":
        n = int(rng.integers(8, 40))
        sites = np.stack([rng.uniform(0, width, n), rng.uniform(0, height, n)], 1).astype(np.float32)
        colours = (np.stack([random_colour(rng) for _ in range(n)]) * 255).astype(np.uint8)
        coarse = 4     # cells are large: find the nearest site on a 4x coarser grid
        cx, cy = xx[:, ::coarse], yy[::coarse]
        nearest = np.argmin((cx[..., None] - sites[:, 0]) ** 2 + (cy[..., None] - sites[:, 1]) ** 2, axis=2)
        cells = cv2.resize(nearest.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST)
        return colours[cells]
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    return _blend(np.broadcast_to(t, (height, width)), c1, c2)


def texture(rng: np.random.Generator, width: int, height: int, surfaces: Surfaces) -> np.ndarray:
    """A photo crop or a procedural texture of the look's families."""
    if rng.random() < 0.5:
        return photo_crop(rng, width, height, surfaces.photos)
    return procedural_texture(rng, width, height, surfaces.kinds)


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) of the set pixels (x1/y1 exclusive), None when the mask is empty."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def fill_mask(rng: np.random.Generator, image: np.ndarray, mask: np.ndarray, surfaces: Surfaces,
              alpha: float = 1.0, photo: bool = True) -> None:
    """Paint a texture (photo crop or procedural; only procedural when ``photo`` is False) into
    ``image`` where ``mask`` is set, blended with weight ``alpha``; the texture is made only over the
    mask's bounding box."""
    box = mask_box(mask)
    if box is None:
        return
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    patch = texture(rng, w, h, surfaces) if photo else procedural_texture(rng, w, h, surfaces.kinds)
    region = image[y0:y1, x0:x1]
    if alpha < 1.0:
        patch = cv2.addWeighted(region, 1.0 - alpha, patch, alpha, 0.0)
    cv2.copyTo(patch, mask[y0:y1, x0:x1].astype(np.uint8), region)


def background(rng: np.random.Generator, width: int, height: int, surfaces: Surfaces) -> np.ndarray:
    """A photo crop or procedural texture with procedural clutter (textured rectangles, ellipses,
    lines); never flat."""
    if rng.random() < surfaces.photo_share:
        img = photo_crop(rng, width, height, surfaces.photos)
    else:
        img = procedural_texture(rng, width, height, surfaces.kinds)
    for _ in range(rng.integers(0, 6)):
        mask = np.zeros((height, width), np.uint8)
        cx, cy = rng.integers(0, width), rng.integers(0, height)
        sx, sy = rng.integers(width // 20 + 2, width // 3 + 3), rng.integers(height // 20 + 2, height // 3 + 3)
        shape = rng.integers(3)
        if shape == 0:
            cv2.rectangle(mask, (int(cx - sx), int(cy - sy)), (int(cx + sx), int(cy + sy)), 1, -1)
        elif shape == 1:
            cv2.ellipse(mask, (int(cx), int(cy)), (int(sx), int(sy)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        else:
            cv2.line(mask, (int(cx - sx), int(cy - sy)), (int(cx + sx), int(cy + sy)), 1, int(rng.integers(1, 6)))
        fill_mask(rng, img, mask.astype(bool), surfaces, float(rng.uniform(0.4, 1.0)), photo=False)
    return img
