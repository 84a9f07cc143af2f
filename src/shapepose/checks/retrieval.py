"""Why does retrieval by the regressed embedding trail the classifier? The regression error against
the spacing of the shape database, and Top-1 under other searches of the same predictions.

For each variant with an embedding (default: full-b32 and entangled-b32) the committed model embeds
the validation rows held out of the training split and the test rows, without augmentation. Printed
per split (all objects, not class means):

- the mean L2 distance of the predicted retrieval vector to its target (the Stage I embedding of
  the object's own model in its own pose), of the target to its model's database vector, and the
  median distance from a database vector to the nearest other model's;
- Top-1 of the target itself (what a perfect regression would reach), and of the prediction by L2
  (the paper's search) and by cosine distance, each against the committed database
  (`embedding.database_rotations` random poses averaged) and against the mean of the targets over
  the training objects (the training split's poses averaged); by the Mahalanobis metric the model
  was fitted with (`shapepose.retrieval_metric`, against the committed database); Top-1 by the
  classifier head.

Then, for a variant with a classifier, per split: the objects in thirds by the classifier's
confidence, with Top-1 by the classifier and by the embedding, the distance of each prediction to
its target and to the database vector the classifier expects (its probabilities times the
database: a prediction that hedges between models lies near it), and the share of the answers
that go to the 8 most-chosen models.

Run after `dvc repro`: `shapepose check retrieval [--variants full-b32]`.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from shapepose.checks.workspace import (EmbeddingVariant, checked_variants, committed_workspace,
                                        load_variant, nearest, top1)
from shapepose.retrieval_metric import FILE as METRIC_FILE, ResidualWhitening, load_metric

DEFAULT_VARIANTS = ["full-b32", "entangled-b32"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS,
                        help="variants with an embedding")


def hedging(query: torch.Tensor, target: torch.Tensor, probs: torch.Tensor, database: torch.Tensor,
            truth: np.ndarray, whitening: ResidualWhitening | None = None) -> list[str]:
    """Table rows: the objects in thirds by the classifier's confidence, then the concentration of
    the answers (see the module docstring); with a ``whitening``, a last column and share for the
    search under it."""
    confidence, choice = probs.max(1)
    by_embedding = nearest(query, database)
    by_metric = None if whitening is None else nearest(query, database, whitening=whitening)
    expected = probs @ database
    rows = []
    for third, members in enumerate(np.array_split(np.argsort(confidence.numpy()), 3)):
        m = torch.from_numpy(members)
        cells = [f"{float(confidence[m].mean()):.2f}",
                 f"{float((choice[m].numpy() == truth[members]).mean()):.3f}",
                 f"{float((by_embedding[members] == truth[members]).mean()):.3f}",
                 f"{float((query[m] - target[m]).norm(dim=1).mean()):.1f}",
                 f"{float((query[m] - expected[m]).norm(dim=1).mean()):.1f}",
                 "–" if by_metric is None else f"{float((by_metric[members] == truth[members]).mean()):.3f}"]
        rows.append(f"| {('low', 'middle', 'high')[third]} | {len(members)} | " + " | ".join(cells) + " |")

    def top_share(answers: np.ndarray) -> str:
        counts = np.bincount(answers, minlength=len(database))
        return f"{np.sort(counts)[-8:].sum() / len(answers):.2f}"

    rows.append(f"| the 8 most-chosen models' share: embedding {top_share(by_embedding)}, "
                + ("" if by_metric is None else f"embedding (Mahalanobis) {top_share(by_metric)}, ")
                + f"classifier {top_share(choice.numpy())}, true models {top_share(truth)} | | | | | | | |")
    return rows


def training_poses(loaded: EmbeddingVariant, shape_id: np.ndarray, train_rows: np.ndarray
                   ) -> torch.Tensor:
    """Each model's mean target over its training objects (the training split's poses averaged; a
    model without training objects at zero)."""
    ids = torch.from_numpy(shape_id[train_rows])
    vectors = torch.from_numpy(loaded.targets.vectors[train_rows][:, loaded.part])
    sums = torch.zeros_like(loaded.database).index_add_(0, ids, vectors)
    return sums / torch.bincount(ids, minlength=len(loaded.database)).clamp(min=1)[:, None].float()


def run(args: argparse.Namespace) -> None:
    ws = committed_workspace()
    variants = checked_variants(ws.cfg, args.variants, embedding=True)
    shape_id = ws.data.table["shape_id"].to_numpy(np.int64)
    for variant in variants:
        loaded = load_variant(ws, variant)
        part, database = loaded.part, loaded.database
        metric = (load_metric(loaded.model_dir, "mahalanobis")
                  if (loaded.model_dir / METRIC_FILE).is_file() else None)
        posed = training_poses(loaded, shape_id, ws.train_rows)
        gaps = torch.cdist(database, database).fill_diagonal_(float("inf")).min(1).values
        print(f"## {variant} ({loaded.embedding}, retrieval slice {part.start}:{part.stop}; database "
              f"nearest-other-model distance, median {float(gaps.median()):.1f})\n")
        print("| split | n | prediction→target | target→database | Top-1 target | L2 database "
              "| cosine database | L2 training poses | cosine training poses | Mahalanobis database "
              "| classifier |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        hedged: dict[str, list[str]] = {}
        for name, rows in (("validation", ws.val_rows), ("test", ws.split_rows("test"))):
            pred = loaded.predicted(ws, rows)
            query, probs = pred.vectors, pred.probs
            target, truth = torch.from_numpy(loaded.targets.vectors[rows][:, part]), shape_id[rows]
            cells = [f"{float((query - target).norm(dim=1).mean()):.1f}",
                     f"{float((target - database[truth]).norm(dim=1).mean()):.1f}",
                     f"{top1(target, database, truth):.3f}",
                     *(f"{top1(query, db, truth, cosine):.3f}" for db in (database, posed)
                       for cosine in (False, True)),
                     "–" if metric is None else f"{top1(query, database, truth, whitening=metric):.3f}",
                     "–" if probs is None else f"{float((probs.argmax(1).numpy() == truth).mean()):.3f}"]
            print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")
            if probs is not None:
                hedged[name] = hedging(query, target, probs, database, truth, metric)
        print()
        for name, lines in hedged.items():
            print(f"{name}, by the classifier's confidence:\n\n| third | n | confidence | Top-1 "
                  "classifier | Top-1 embedding (L2) | prediction→target | prediction→expected "
                  "database vector | Top-1 embedding (Mahalanobis) |\n|---|---|---|---|---|---|---|---|")
            print("\n".join(lines) + "\n")
