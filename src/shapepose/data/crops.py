"""The crop cache: one square uint8 crop per instance, so that Stage II never decodes a JPEG.

Coordinates. Image points are in the project's pixel coordinates (0-based, the centre of the
top-left pixel at (0, 0): the frame of ``px, py`` and of the table's boxes), which is also OpenCV's.
Instance ``i`` has the square box ``(cx, cy, side)`` of :func:`square_boxes`, and its cached crop of
``size x size`` pixels maps cache pixel ``(u, v)`` (0-based indices, at their centres) to the image
point

    x = cx - side / 2 + (u + 0.5) * side / size,    y = cy - side / 2 + (v + 0.5) * side / size,

i.e. the crop tiles the square ``[cx - side/2, cx + side/2] x [cy - side/2, cy + side/2]`` with
``size`` equal cells per side. A box ``(cx', cy', side')`` in the image is therefore the box
``((cx' - cx + side/2) * size/side - 0.5, (cy' - cy + side/2) * size/side - 0.5, side' * size/side)``
in the crop's own pixel coordinates (:func:`boxes_in_crop`), and :func:`crop_square` applied to the
cached crop with it reproduces, up to resampling, a crop of the original image. Pixels outside the
image are 0.

Resampling. Bilinear sampling at an integer multiple ``k = ceil(side / size)`` of the output size,
then a ``k x k`` block mean (``cv2.INTER_AREA`` at an integer factor): area-averaging quality when
shrinking, no aliasing of fine texture, and the mapping above holds exactly.
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from shapepose.errors import DataError

log = logging.getLogger(__name__)


def square_boxes(df: pd.DataFrame, margin: float) -> np.ndarray:
    """``(cx, cy, side)`` of every row: centred on the box centre ``((x1+x2)/2, (y1+y2)/2)``, side
    ``max(w, h) * (1 + 2 margin)``; shape ``Nx3`` float64."""
    x1, y1, x2, y2 = (df[c].to_numpy(np.float64) for c in ("x1", "y1", "x2", "y2"))
    side = np.maximum(x2 - x1, y2 - y1) * (1.0 + 2.0 * margin)
    return np.stack([(x1 + x2) / 2.0, (y1 + y2) / 2.0, side], axis=1)


def boxes_in_crop(boxes: np.ndarray, crop_boxes: np.ndarray, size: int) -> np.ndarray:
    """Image boxes ``(cx, cy, side)`` expressed in the pixel coordinates of the ``size x size``
    crops taken at ``crop_boxes`` (both ``Nx3``), for :func:`crop_square` on cached crops."""
    boxes, crop_boxes = np.asarray(boxes, np.float64), np.asarray(crop_boxes, np.float64)
    scale = size / crop_boxes[:, 2]
    origin = crop_boxes[:, :2] - crop_boxes[:, 2:3] / 2.0
    centre = (boxes[:, :2] - origin) * scale[:, None] - 0.5
    return np.column_stack([centre, boxes[:, 2] * scale])


def crop_square(image: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """The square ``box = (cx, cy, side)`` of ``image`` (HxWxC uint8) resampled to ``size x size``
    with the mapping of the module doc; pixels outside the image are 0."""
    cx, cy, side = (float(v) for v in box)
    if not side > 0:
        raise ValueError(f"crop side must be > 0, got {side}")
    k = max(1, math.ceil(side / size))
    fine = k * size
    step = side / fine
    # Inverse map: fine pixel j (centre) -> image point origin + (j + 0.5) * step.
    matrix = np.array([[step, 0.0, cx - side / 2.0 + 0.5 * step],
                       [0.0, step, cy - side / 2.0 + 0.5 * step]])
    out = cv2.warpAffine(image, matrix, (fine, fine), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if k > 1:
        out = cv2.resize(out, (size, size), interpolation=cv2.INTER_AREA)
    return out[..., None] if out.ndim == 2 else out  # OpenCV drops a single channel axis


def read_rgb(path: Path) -> np.ndarray:
    """An image as HxWx3 uint8 RGB, pixels as stored (EXIF orientation ignored, as the annotation
    tools did); DataError when the file cannot be decoded."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if image is None:
        raise DataError(f"{path}: cannot decode the image (missing, truncated or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def build_crop_cache(root: str | Path, df: pd.DataFrame, size: int, margin: float,
                     out: np.ndarray | None = None, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Crops ``(N, size, size, 3)`` uint8 RGB in table row order and their boxes ``(N, 3)``.

    Row ``i``'s box is ``(cx, cy, side)`` from :func:`square_boxes`; its cache pixel ``(u, v)``
    (0-based, at its centre) shows the image point ``(cx - side/2 + (u + 0.5) * side/size,
    cy - side/2 + (v + 0.5) * side/size)`` in 0-based pixel-centre coordinates; 0 outside the image.

    ``df`` needs ``image_path`` (relative to ``root``), ``img_w``, ``img_h`` and the box columns.
    Each image is decoded once, however many objects it holds; an image whose decoded size differs
    from the annotated ``img_w x img_h`` is an error naming the file. ``out`` (e.g. a memory-mapped
    ``.npy`` of that shape) receives the crops instead of a new in-memory array, so that a large
    cache is written to disk as it is made. Images are decoded and cropped on ``workers`` threads
    (OpenCV releases the GIL); every crop has its own row, so the result is the same for any number.
    """
    root = Path(root)
    boxes = square_boxes(df, margin)
    shape = (len(df), size, size, 3)
    if out is not None and (out.shape != shape or out.dtype != np.uint8):
        raise ValueError(f"crop cache: expected a uint8 array of shape {shape}, got {out.dtype} {out.shape}")
    crops = np.zeros(shape, dtype=np.uint8) if out is None else out
    groups = df.groupby("image_path", sort=True).indices
    sizes = df[["img_h", "img_w"]].to_numpy()

    def crop_image(item: tuple[str, np.ndarray]) -> None:
        image_path, rows = item
        image = read_rgb(root / image_path)
        height, width = (int(v) for v in sizes[rows[0]])
        if image.shape[:2] != (height, width):
            raise DataError(f"{root / image_path}: decoded size {image.shape[1]}x{image.shape[0]} "
                            f"differs from the annotated size (fields 'img_w' x 'img_h', from "
                            f"'record.imgsize') {width}x{height}")
        for row in rows:
            crops[row] = crop_square(image, boxes[row], size)

    pool = ThreadPoolExecutor(max(1, workers))
    try:
        for _ in tqdm(pool.map(crop_image, groups.items()), total=len(groups), desc="crops", unit="image",
                      disable=None):
            pass
    finally:  # on a bad image, the images not yet begun are not decoded before the error shows
        pool.shutdown(cancel_futures=True)
    log.info("cached %d crops of %dx%d from %d images", len(df), size, size, len(groups))
    return crops, boxes
