"""The ``prepare`` stage's products: the instance table, the crop cache, the CAD index.

``data/prepared/`` holds the main dataset (``instances.parquet``, ``crops.npy``, ``cad/``); an extra
test set in the same format (SynthPascal's appearance-shifted split) sits in a subfolder with its own
table and crops and shares ``cad/``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from shapepose.data.crops import build_crop_cache
from shapepose.data.meshes import CadModel
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.errors import DataError

if TYPE_CHECKING:
    import torch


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


def load_prepared(prepared_dir: str | Path = "data/prepared", subset: str | None = None) -> Prepared:
    """Load the table and crop cache (of ``subset``, a subfolder, when given; the CAD index is the
    main one) and check they agree. The crops stay memory-mapped: a batch reads only its rows."""
    import torch  # here, not at the top: `prepare` writes these files without torch

    prepared_dir = Path(prepared_dir)
    folder = prepared_dir if subset is None else prepared_dir / subset
    table_path, crops_path = folder / "instances.parquet", folder / "crops.npy"
    for path in (table_path, crops_path):
        if not path.is_file():
            raise DataError(f"{path}: missing (run the `prepare` stage first)")
    table = pd.read_parquet(table_path)
    crops = np.load(crops_path, mmap_mode="c")
    if crops.ndim != 4 or crops.shape[0] != len(table) or crops.shape[3] != 3:
        raise DataError(f"{crops_path}: expected ({len(table)}, S, S, 3) crops aligned with "
                        f"{table_path}, got shape {crops.shape}")
    n_shapes, fingerprint = cad_index(prepared_dir / "cad")
    return Prepared(table=table.reset_index(drop=True), crops=torch.from_numpy(crops),
                    cache_boxes=table[["crop_cx", "crop_cy", "crop_side"]].to_numpy(np.float64),
                    n_shapes=n_shapes, cad_fingerprint=fingerprint)


def write_split(root: str | Path, table: pd.DataFrame, crop_size: int, crop_margin: float,
                table_path: Path, crops_path: Path, workers: int = 1) -> pd.DataFrame:
    """Write a split's crop cache to ``crops_path`` (a ``.npy`` memory-mapped while it is filled, so
    a large cache never sits in memory; cropped on ``workers`` threads) and its instance table,
    with the crop boxes, to ``table_path``; returns that table. The caller makes both paths atomic."""
    crops = np.lib.format.open_memmap(crops_path, mode="w+", dtype=np.uint8,
                                      shape=(len(table), crop_size, crop_size, 3))
    _, boxes = build_crop_cache(root, table, crop_size, crop_margin, out=crops, workers=workers)
    crops.flush()
    del crops
    table = table.assign(crop_cx=boxes[:, 0], crop_cy=boxes[:, 1], crop_side=boxes[:, 2])
    table.to_parquet(table_path, index=False)
    return table


def check_same_cad(models: list[CadModel], reference: list[CadModel], root: str | Path) -> None:
    """An extra test root must hold the main root's CAD models (the same shape ids); DataError
    naming the root's CAD folder and the first model that differs."""
    if len(models) != len(reference):
        raise DataError(f"{Path(root) / 'CAD'}: {len(models)} CAD models, expected the {len(reference)} "
                        "of the main data root")
    for ours, theirs in zip(models, reference):
        same = (ours.category == theirs.category and ours.mesh.vertices.shape == theirs.mesh.vertices.shape
                and np.array_equal(ours.mesh.vertices, theirs.mesh.vertices)
                and np.array_equal(ours.mesh.faces, theirs.mesh.faces))
        if not same:
            raise DataError(f"{Path(root) / 'CAD' / ours.category}: model {ours.cad_index + 1} differs "
                            "from the main data root's (expected the same CAD database)")
