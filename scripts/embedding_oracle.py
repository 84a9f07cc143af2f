"""Retrieval with a perfect Stage II, how far the trained Stage II is from it, and the error tails.

1. Oracle: for each embedding, the Stage I target of every default-set test object (its
   ground-truth CAD voxels at its ground-truth pose, `data/targets/<embedding>/targets.npy`) is matched
   to the shape database (`shape_db.npy`: canonical pose, or the mean over
   `embedding.database_rotations` poses) by L2 over the retrieval slice. This is the ceiling that
   Stage II's regression can reach, and it isolates what disentangling buys from how well the
   images are regressed.
2. Regression gap: for each trained embedding variant, the mean L1 (per entry) of its predicted
   retrieval slice to the targets and its nearest-embedding Top-1, on the training split and on the
   default test set, beside the median L1 between a database model and its nearest neighbour.
3. Error tails: the fraction of default-set test objects under 30 and over 150 degrees, per variant.

Run after `dvc repro`: `python scripts/embedding_oracle.py`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from shapepose.config import load_params
from shapepose.data.augment import cut_crops, normalize, object_boxes
from shapepose.data.instances import default_mask
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.decoding import nearest_shapes
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.runtime import autocast, resolve_dtype, select_device, set_threads


def default_test(table: pd.DataFrame) -> np.ndarray:
    """Mask of the default test set: test split, not truncated, occluded or difficult."""
    return (table["split"] == "test").to_numpy() & default_mask(table)


@torch.no_grad()
def predicted_embeddings(trained: TrainedRegressor, data: Prepared, rows: np.ndarray,
                         dtype: torch.dtype | None, device: torch.device) -> np.ndarray:
    """The regression network's embedding of each row's ground-truth box crop."""
    boxes = object_boxes(data.table)[rows]
    parts = []
    for start in range(0, len(rows), 256):
        sl = slice(start, start + 256)
        images = cut_crops(data.crops[rows[sl]], data.cache_boxes[rows[sl]], boxes[sl],
                           trained.image_size)
        with autocast(device, dtype):
            out = trained.model(normalize(images).to(device).contiguous(
                memory_format=torch.channels_last))
        parts.append(out["embedding"].float().cpu().numpy())
    return np.concatenate(parts)


def main() -> None:
    cfg = load_params()
    set_threads(cfg.device.workers)
    device = select_device()
    dtype = resolve_dtype(cfg.device.precision, device)
    data = load_prepared("data/prepared")
    truth = data.table["shape_id"].to_numpy()
    splits = {"train": np.flatnonzero((data.table["split"] == "train").to_numpy()),
              "test": np.flatnonzero(default_test(data.table))}
    for embedding_dir in sorted(Path("data/targets").iterdir()):
        meta = json.loads((embedding_dir / "meta.json").read_text())
        a, b = meta["retrieval_slice"]
        targets = np.load(embedding_dir / "targets.npy")[:, a:b]
        db = np.load(embedding_dir / "shape_db.npy")[:, a:b]
        rows = splits["test"]
        idx, _ = nearest_shapes(torch.from_numpy(targets[rows]), torch.from_numpy(db), 1)
        top1 = float((idx[:, 0].numpy() == truth[rows]).mean())
        pair = np.abs(db[:, None] - db[None]).mean(-1) + np.diag(np.full(len(db), np.inf))
        print(f"{meta['embedding']}: oracle Top-1 {top1:.3f} over {len(rows)} default-set test objects; "
              f"median L1 from a database model to its nearest neighbour {np.median(pair.min(1)):.2f}")
        for variant, row in cfg.variants.items():
            if row.embedding != meta["embedding"]:
                continue
            trained = load_regressor(Path("models/regressor") / variant, device)
            for split, rows in splits.items():
                pred = predicted_embeddings(trained, data, rows, dtype, device)[:, a:b]
                idx, _ = nearest_shapes(torch.from_numpy(pred), torch.from_numpy(db), 1)
                print(f"  {variant} {split}: L1 to the targets {np.abs(pred - targets[rows]).mean():.2f}"
                      f", nearest-embedding Top-1 {(idx[:, 0].numpy() == truth[rows]).mean():.3f}"
                      f" ({len(rows)} objects)")
    for variant in cfg.variants:
        pred = pd.read_parquet(Path("data/eval") / variant / "predictions.parquet")
        err = pred.loc[pred["in_default"], "rot_err_deg"].to_numpy()
        print(f"{variant}: {np.mean(err < 30):.1%} of default-set objects under 30°, "
              f"{np.mean(err > 150):.1%} over 150°")


if __name__ == "__main__":
    main()
