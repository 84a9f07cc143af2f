"""Retrieval with a perfect Stage II, how far the trained Stage II is from it, and the error tails.

Three Markdown tables:

1. Oracle: for each embedding, the Stage I target of every default-set test object (its
   ground-truth CAD voxels at its ground-truth pose, `data/targets/<embedding>/targets.npy`) is
   matched to the shape database (`shape_db.npy`: canonical pose, or the mean over
   `embedding.database_rotations` poses) by L2 over the retrieval slice. This is the ceiling that
   Stage II's regression can reach, and it isolates what disentangling buys from how well the
   images are regressed; beside it, the median L1 (per entry) from a database model to its nearest
   neighbour.
2. Regression gap: for each variant with an embedding, the mean L1 (per entry) of its predicted
   retrieval slice to the targets and its nearest-embedding Top-1 (L2), on the training split
   (validation rows included) and on the default test set.
3. Error tails: the fraction of default-set test objects under 30 and over 150 degrees, per variant
   (`data/eval/<variant>/predictions.parquet`).

Run after `dvc repro`: `shapepose check oracle`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from shapepose.checks.workspace import committed_workspace, load_variant, read_embedding_targets, top1
from shapepose.data.instances import default_mask

PREDICTIONS = Path("data/eval")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The oracle takes no options: it reads every embedding and variant of ``params.yaml``."""


def nearest_neighbour_l1(database: np.ndarray) -> float:
    """The median over database models of the mean L1 (per entry) to the nearest other model."""
    pair = np.abs(database[:, None] - database[None]).mean(-1) + np.diag(np.full(len(database), np.inf))
    return float(np.median(pair.min(1)))


def run(args: argparse.Namespace) -> None:
    ws = committed_workspace()
    cfg, table = ws.cfg, ws.data.table
    truth = table["shape_id"].to_numpy(np.int64)
    splits = {"train": ws.split_rows("train"),
              "test": np.flatnonzero((table["split"] == "test").to_numpy() & default_mask(table))}
    oracle = ["| embedding | default-set test objects | oracle Top-1 | database model → nearest "
              "other, median L1 |", "|---|---|---|---|"]
    gap = ["| variant | embedding | split | objects | prediction → target, mean L1 | "
           "nearest-embedding Top-1 |", "|---|---|---|---|---|---|"]
    for embedding in cfg.embedding.kinds:
        targets = read_embedding_targets(ws, embedding)
        vectors = targets.vectors[:, targets.shape_slice]
        database = torch.from_numpy(targets.shape_db[:, targets.shape_slice])
        rows = splits["test"]
        oracle.append(f"| {embedding} | {len(rows)} | "
                      f"{top1(torch.from_numpy(vectors[rows]), database, truth[rows]):.3f} | "
                      f"{nearest_neighbour_l1(database.numpy()):.2f} |")
        for variant, row in cfg.variants.items():
            if row.embedding != embedding:
                continue
            loaded = load_variant(ws, variant, targets)
            for split, rows in splits.items():
                pred = loaded.predicted(ws, rows).vectors
                l1 = float((pred - torch.from_numpy(vectors[rows])).abs().mean())
                gap.append(f"| {variant} | {embedding} | {split} | {len(rows)} | {l1:.2f} | "
                           f"{top1(pred, database, truth[rows]):.3f} |")
    tails = ["| variant | default-set test objects | under 30° | over 150° |", "|---|---|---|---|"]
    for variant in cfg.variants:
        pred = pd.read_parquet(PREDICTIONS / variant / "predictions.parquet")
        err = pred.loc[pred["in_default"], "rot_err_deg"].to_numpy()
        tails.append(f"| {variant} | {len(err)} | {np.mean(err < 30):.1%} | {np.mean(err > 150):.1%} |")
    for title, lines in (("Oracle: Top-1 of the Stage I targets themselves", oracle),
                         ("Regression gap", gap), ("Error tails", tails)):
        print(f"{title}:\n\n" + "\n".join(lines) + "\n")
