"""Stage II batches: the training/validation split of the training images, and network inputs with
their targets for rows of the instance table (shared by the shared initialisation and the
regressors, so both see the same crops and augmentation).

The augmentation of a batch is drawn for the whole (global) batch and the inputs are built for the
part of it a rank trains on (``keep``), so that every image gets the same jitter and blur however
many ranks share the batch; the uint8 crops go to the device before they are resampled.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from shapepose.data.augment import (blur, blur_sigmas, cut_crops, jitter_boxes, normalize,
                                    object_boxes, translation_targets)
from shapepose.data.prepared import Prepared
from shapepose.data.targets import Targets
from shapepose.geometry.bins import RotationCodec, TranslationCodec

#: The instance-table columns that box jitter and the translation target read.
BATCH_COLUMNS = ("x1", "y1", "x2", "y2", "px", "py", "distance", "viewport", "focal")


def split_train_val(table: pd.DataFrame, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the training split, divided by image (no image on both sides)."""
    train_rows = np.flatnonzero((table["split"] == "train").to_numpy())
    images = np.array(sorted(table["image_path"].iloc[train_rows].unique()))
    rng = np.random.default_rng([seed, 7])
    val_images = set(images[rng.permutation(len(images))[: max(1, int(round(fraction * len(images))))]])
    is_val = table["image_path"].iloc[train_rows].isin(val_images).to_numpy()
    return train_rows[~is_val], train_rows[is_val]


class ImageMaker:
    """Network inputs for rows of the instance table: the crop's box jittered and the image blurred
    when an ``rng`` is given (training), as is otherwise (validation)."""

    def __init__(self, data: Prepared, image_size: int, jitter: float, blur_p: float,
                 device: torch.device) -> None:
        self.data, self.size, self.jitter, self.blur_p, self.device = data, image_size, jitter, blur_p, device
        self.boxes = object_boxes(data.table)
        # The numeric columns the augmentation and the targets read, apart from the wide table:
        # selecting a batch's rows of it costs a tenth as much.
        self.columns = data.table[list(BATCH_COLUMNS)].astype(np.float64)

    def __call__(self, rows: np.ndarray, rng: np.random.Generator | None, keep: slice = slice(None)
                 ) -> tuple[torch.Tensor, np.ndarray]:
        """Normalised images ``(B,3,S,S)`` (channels-last, on the device) of ``rows[keep]`` and the
        boxes used; with an ``rng`` the augmentation is drawn for all of ``rows``."""
        boxes = self.boxes[rows]
        sigmas = None
        if rng is not None:
            boxes = jitter_boxes(self.columns.iloc[rows], boxes, self.jitter, rng)
            sigmas = blur_sigmas(len(rows), self.blur_p, rng)[keep]
        rows, boxes = rows[keep], boxes[keep]
        images = cut_crops(self.data.crops[rows].to(self.device), self.data.cache_boxes[rows], boxes,
                           self.size)
        if sigmas is not None:
            images = blur(images, sigmas)
        return normalize(images).contiguous(memory_format=torch.channels_last), boxes

    def shape_ids(self, rows: np.ndarray) -> torch.Tensor:
        return torch.tensor(self.data.table["shape_id"].to_numpy(np.int64)[rows]).to(self.device)


class BatchMaker(ImageMaker):
    """Network inputs and all the Stage II targets for rows of the instance table."""

    def __init__(self, data: Prepared, rotation: RotationCodec, translation: TranslationCodec,
                 targets: Targets | None, image_size: int, jitter: float, blur_p: float,
                 device: torch.device) -> None:
        super().__init__(data, image_size, jitter, blur_p, device)
        self.rotation, self.translation, self.targets = rotation, translation, targets
        self.R = data.rotations()

    def __call__(self, rows: np.ndarray, rng: np.random.Generator | None,  # type: ignore[override]
                 keep: slice = slice(None)) -> dict[str, torch.Tensor]:
        images, boxes = super().__call__(rows, rng, keep)
        rows = rows[keep]
        R = torch.from_numpy(self.R[rows]).float().to(self.device)
        labels, deltas = self.rotation.encode(R)
        t = torch.from_numpy(translation_targets(self.columns.iloc[rows], boxes)).to(self.device)
        t_index, t_residual = self.translation.encode(t)
        batch = {"images": images, "R": R, "labels": labels, "deltas": deltas, "t_index": t_index,
                 "t_residual": t_residual, "t": t, "shape_id": self.shape_ids(rows)}
        if self.targets is not None:
            batch["target"] = torch.from_numpy(self.targets.vectors[rows]).to(self.device)
        return batch
