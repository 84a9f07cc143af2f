"""Stage ``embed_targets@EMBEDDING``: the Stage II regression targets from the Stage I network.

Reads ``models/embedding/EMBEDDING/model.pt``, ``data/voxels/samples.npz`` and
``data/prepared/instances.parquet`` (``shape_id``, ``r00``..``r22``). Writes
``data/targets/EMBEDDING/``:
``targets.npy`` (N_inst, dim) float32 row-aligned with the table (the GT CAD model rotated by the GT
rotation), ``shape_db.npy`` (n_shapes, dim) float32 (the canonical pose, or the mean over
``embedding.database_rotations`` random rotations) and ``meta.json``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from shapepose.config import embedding_from_argv, load_params
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.data.targets import write_targets
from shapepose.data.voxels import VolumeRotator
from shapepose.errors import DataError, stage_main
from shapepose.runtime import select_device, set_threads
from shapepose.train.embedding import embed_targets, load_embedding_net

TABLE = Path("data/prepared/instances.parquet")


def read_instances(path: Path, n_shapes: int) -> tuple[np.ndarray, np.ndarray]:
    """Shape ids (N,) and GT rotations (N,3,3) of the instance table, checked."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (run the prepare stage)")
    table = pd.read_parquet(path, columns=None)
    missing = [c for c in ["shape_id", *ROTATION_COLUMNS] if c not in table.columns]
    if missing:
        raise DataError(f"{path}: columns {missing} missing; expected shape_id and r00..r22")
    ids = table["shape_id"].to_numpy()
    if len(ids) and (ids.min() < 0 or ids.max() >= n_shapes):
        raise DataError(f"{path}: column 'shape_id' spans {ids.min()}..{ids.max()}; expected "
                        f"0..{n_shapes - 1} (the voxelized CAD models)")
    R = table[ROTATION_COLUMNS].to_numpy(np.float64).reshape(-1, 3, 3)
    if not np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-4):
        raise DataError(f"{path}: columns r00..r22: expected rotation matrices (R R^T = I)")
    return ids.astype(np.int64), R


def main() -> None:
    embedding = embedding_from_argv(sys.argv, "embed_targets.py")
    cfg = load_params()
    device = select_device()
    set_threads(cfg.device.workers)
    model = load_embedding_net(f"models/embedding/{embedding}/model.pt", device)
    rotator = VolumeRotator.load("data/voxels/samples.npz", device)
    if rotator.n_shapes != model.n_shapes:
        raise DataError(f"data/voxels/samples.npz: {rotator.n_shapes} models; expected "
                        f"{model.n_shapes} as in models/embedding/{embedding}/model.pt "
                        "(re-run training)")
    ids, R = read_instances(TABLE, rotator.n_shapes)
    targets, shape_db = embed_targets(model, rotator, ids, R, device,
                                      cfg.embedding.database_rotations, cfg.seed)
    half = model.dim // 2 if embedding == "disentangled" else model.dim
    write_targets(f"data/targets/{embedding}", embedding, targets, shape_db, (0, half))
    print(f"embed_targets: {len(targets)} instances and {len(shape_db)} models embedded "
          f"({model.dim}-d, retrieval slice [0, {half}]); wrote data/targets/{embedding}")


if __name__ == "__main__":
    stage_main(main)
