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

Run after `dvc repro`: `python scripts/retrieval_check.py [--variants full-b32]` (it shares
`scripts/fit_check.py`'s set-up).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from fit_check import committed_workspace
from shapepose.config import Config
from shapepose.data.prepared import Prepared
from shapepose.data.targets import Targets, read_targets
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.models.regression import RegressionNet
from shapepose.retrieval_index import nearest_shapes
from shapepose.retrieval_metric import FILE as METRIC_FILE, ResidualWhitening, load_metric
from shapepose.runtime import autocast
from shapepose.train.batches import ImageMaker


@dataclass
class Predictions:
    """What the network says about a set of rows: the retrieval slice of its predicted embedding,
    its classifier's probabilities (None without a classifier) and its backbone features."""

    vectors: torch.Tensor
    probs: torch.Tensor | None
    features: torch.Tensor


@torch.no_grad()
def predicted(model: RegressionNet, make: ImageMaker, rows: np.ndarray, part: slice,
              batch_size: int, dtype: torch.dtype | None) -> Predictions:
    """The :class:`Predictions` of ``rows`` (no augmentation), the features taken by a hook on the
    backbone so that the network runs once."""
    vectors, probs, features = [], [], []
    hook = model.backbone.register_forward_hook(lambda _m, _i, out: features.append(out.float().cpu()))
    try:
        for start in range(0, len(rows), batch_size):
            images, _ = make(rows[start:start + batch_size], None)
            with autocast(make.device, dtype):
                out = model(images)
            vectors.append(out["embedding"].float().cpu()[:, part])
            if "shape_logits" in out:
                probs.append(out["shape_logits"].float().softmax(1).cpu())
    finally:
        hook.remove()
    return Predictions(torch.cat(vectors), torch.cat(probs) if probs else None, torch.cat(features))


def nearest(queries: torch.Tensor, database: torch.Tensor, cosine: bool = False,
            whitening: ResidualWhitening | None = None) -> np.ndarray:
    """The nearest database row of each query by exact L2 search (:func:`nearest_shapes`), by cosine
    distance (the same search on unit vectors) or under a fitted ``whitening``."""
    if cosine:
        queries, database = F.normalize(queries, dim=1), F.normalize(database, dim=1)
    if whitening is not None:
        queries, database = whitening.queries(queries), whitening.database(database)
    return nearest_shapes(queries, database, k=1)[0][:, 0].numpy()


def top1(queries: torch.Tensor, database: torch.Tensor, truth: np.ndarray, cosine: bool = False,
         whitening: ResidualWhitening | None = None) -> float:
    """Fraction of queries whose nearest database row (:func:`nearest`) is their own model."""
    return float((nearest(queries, database, cosine, whitening) == truth).mean())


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


@dataclass
class EmbeddingVariant:
    """A committed variant with an embedding, loaded for these checks: its Stage I targets, model,
    un-augmented crop maker and the retrieval slice of its shape database."""

    embedding: str
    targets: Targets
    model_dir: Path
    trained: TrainedRegressor
    make: ImageMaker
    database: torch.Tensor

    @property
    def part(self) -> slice:
        """The retrieval slice of an embedding."""
        return self.targets.shape_slice


def load_variant(cfg: Config, data: Prepared, variant: str, device: torch.device) -> EmbeddingVariant:
    """``variant``'s committed model (``models/regressor/<variant>``) and targets (``data/targets``)."""
    embedding = cfg.variants[variant].embedding
    targets = read_targets(Path("data/targets") / embedding, len(data.table), data.n_shapes)
    model_dir = Path("models/regressor") / variant
    trained = load_regressor(model_dir, device)
    return EmbeddingVariant(embedding, targets, model_dir, trained,
                            ImageMaker(data, trained.image_size, 0.0, 0.0, device),
                            torch.from_numpy(targets.shape_db[:, targets.shape_slice]))


def split_rows(data: Prepared, split: str) -> np.ndarray:
    """The rows of ``split`` (every object, not only the default subset)."""
    return np.flatnonzero((data.table["split"] == split).to_numpy())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["full-b32", "entangled-b32"])
    args = parser.parse_args()
    cfg, device, dtype, data, train_rows, val_rows = committed_workspace()
    shape_id = data.table["shape_id"].to_numpy(np.int64)
    for variant in args.variants:
        loaded = load_variant(cfg, data, variant, device)
        embedding, targets, part, database = loaded.embedding, loaded.targets, loaded.part, loaded.database
        metric = (load_metric(loaded.model_dir, "mahalanobis")
                  if (loaded.model_dir / METRIC_FILE).is_file() else None)
        ids = torch.from_numpy(shape_id[train_rows])
        sums = torch.zeros_like(database).index_add_(0, ids, torch.from_numpy(targets.vectors[train_rows][:, part]))
        posed = sums / torch.bincount(ids, minlength=len(database)).clamp(min=1)[:, None].float()
        gaps = torch.cdist(database, database).fill_diagonal_(float("inf")).min(1).values
        print(f"## {variant} ({embedding}, retrieval slice {part.start}:{part.stop}; database "
              f"nearest-other-model distance, median {float(gaps.median()):.1f})\n")
        print("| split | n | prediction→target | target→database | Top-1 target | L2 database "
              "| cosine database | L2 training poses | cosine training poses | Mahalanobis database "
              "| classifier |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        hedged: dict[str, list[str]] = {}
        for name, rows in (("validation", val_rows), ("test", split_rows(data, "test"))):
            pred = predicted(loaded.trained.model, loaded.make, rows, part, cfg.regressor.batch_size, dtype)
            query, probs = pred.vectors, pred.probs
            target, truth = torch.from_numpy(targets.vectors[rows][:, part]), shape_id[rows]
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


if __name__ == "__main__":
    main()
