"""Reading the ``prepare`` stage's products: the instance table, the crop cache, the CAD index."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.errors import DataError


@dataclass
class Prepared:
    """The instance table (row order = crop order), its crops and the CAD database identity."""

    table: pd.DataFrame
    crops: torch.Tensor          # (N, S, S, 3) uint8
    cache_boxes: np.ndarray      # (N, 3) crop_cx, crop_cy, crop_side
    n_shapes: int
    cad_fingerprint: str         # digest of the CAD index: a model is tied to its database

    def rotations(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Ground-truth rotations (CAD -> camera) of the given rows, ``Nx3x3``."""
        df = self.table if rows is None else self.table.iloc[rows]
        return np.array(df[ROTATION_COLUMNS].to_numpy(np.float64), copy=True).reshape(-1, 3, 3)


def cad_index(cad_dir: str | Path) -> tuple[int, str]:
    """Number of CAD models in a CAD store and a fingerprint of its ``models.json``."""
    path = Path(cad_dir) / "models.json"
    if not path.is_file():
        raise DataError(f"{path}: missing (run the `prepare` stage first)")
    raw = path.read_bytes()
    return len(json.loads(raw)), hashlib.sha256(raw).hexdigest()[:16]


def load_prepared(prepared_dir: str | Path = "data/prepared") -> Prepared:
    """Load the table and crop cache and check they agree."""
    prepared_dir = Path(prepared_dir)
    table_path, crops_path = prepared_dir / "instances.parquet", prepared_dir / "crops.npy"
    for path in (table_path, crops_path):
        if not path.is_file():
            raise DataError(f"{path}: missing (run the `prepare` stage first)")
    table = pd.read_parquet(table_path)
    crops = np.load(crops_path)
    if crops.ndim != 4 or crops.shape[0] != len(table) or crops.shape[3] != 3:
        raise DataError(f"{crops_path}: expected ({len(table)}, S, S, 3) crops aligned with "
                        f"{table_path}, got shape {crops.shape}")
    n_shapes, fingerprint = cad_index(prepared_dir / "cad")
    return Prepared(table=table.reset_index(drop=True), crops=torch.from_numpy(crops),
                    cache_boxes=table[["crop_cx", "crop_cy", "crop_side"]].to_numpy(np.float64),
                    n_shapes=n_shapes, cad_fingerprint=fingerprint)
