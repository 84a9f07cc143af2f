"""The fitted retrieval metric against the alternatives it was chosen over, and on CAD models it was
not fitted on.

For each variant with an embedding (default: full-b32 and entangled-b32) the committed model
predicts the retrieval vectors of its training, validation and test rows, without augmentation
(all objects, not class means). Printed:

1. Top-1 of the validation and test objects under each search (`shapepose.retrieval_metric`):
   L2 (the paper's); the Mahalanobis metric `train_regressor` fitted (the committed one); the same
   metric refitted here on the training rows (it must equal the committed one); the metric
   restricted to the span of the predictions (the directions the head's output varies in, without
   the database's own); the metric with every eigenvalue of the residual covariance floored at
   1e-2 and 1e-4 of their mean instead of the pseudo-inverse; L2 after a least-squares refit of the
   head's retrieval rows from the backbone features to the Stage I targets of the training rows.
2. Models outside the fit: a seeded fraction (`--holdout`) of each category's CAD models is held
   out of the fit, the metric is refitted on the training rows of the other models only, and the
   validation and test objects of both parts are retrieved (against the whole database) by L2, by
   the metric fitted on all models and by the metric fitted without the held-out ones (the
   pseudo-inverse, and the eigenvalue floors); mean ± std over `--splits` random splits. The
   network was trained on images of every model, so this measures how the metric carries to
   models whose residuals it never saw, not how the network regresses models it never saw.

Run after `dvc repro`: `shapepose check metric [--variants full-b32] [--holdout 0.2]
[--splits 5]`.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from shapepose.checks.workspace import (EmbeddingVariant, Predictions, checked_variants,
                                        committed_workspace, load_variant, top1)
from shapepose.retrieval_metric import RTOL, ResidualWhitening, fit_whitening, load_metric

DEFAULT_VARIANTS = ["full-b32", "entangled-b32"]
FLOORS = (1e-2, 1e-4)   # eigenvalue floors, as fractions of the mean eigenvalue
EVALUATED = ("validation", "test")
HOLDOUT_SEARCHES = ("L2", "metric fitted on all models", "metric fitted without the held-out models",
                    *(f"the same, eigenvalues floored at {f:g} of their mean" for f in FLOORS))


def holdout_fraction(text: str) -> float:
    """``--holdout``: a fraction strictly between 0 and 1."""
    value = float(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return value


def positive(text: str) -> int:
    """``--splits``: a count of at least 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS,
                        help="variants with an embedding (and its fitted metric)")
    parser.add_argument("--holdout", type=holdout_fraction, default=0.2,
                        help="fraction of each category's models held out of the fit")
    parser.add_argument("--splits", type=positive, default=5, help="random held-out splits")


def residuals(query: torch.Tensor, ids: np.ndarray, database: torch.Tensor) -> torch.Tensor:
    """Predicted retrieval vectors minus their models' database vectors, in float64."""
    return query.double() - database.double()[torch.from_numpy(ids)]


def floored(query: torch.Tensor, ids: np.ndarray, database: torch.Tensor, floor: float
            ) -> ResidualWhitening:
    """The metric with every covariance eigenvalue raised to at least ``floor`` x their mean (no
    direction left out)."""
    residual = residuals(query, ids, database)
    values, vectors = torch.linalg.eigh(torch.cov(residual.T))
    values = values.clamp(min=floor * float(values.mean()))
    return ResidualWhitening(residual.mean(0).float(), (vectors / values.sqrt()).T.float())


def in_prediction_span(query: torch.Tensor, ids: np.ndarray, database: torch.Tensor
                       ) -> ResidualWhitening:
    """The metric of the residuals projected on the span of the centred predictions (the
    directions the head's output varies in; the database's own directions left out)."""
    centred = query.double() - query.double().mean(0)
    _, singular, right = torch.linalg.svd(centred, full_matrices=False)
    span = right[singular > singular[0] * RTOL ** 0.5].T          # (d, k), orthonormal columns
    inner = fit_whitening(query.double() @ span, torch.from_numpy(ids), database.double() @ span)
    return ResidualWhitening((inner.mean.double() @ span.T).float(),
                             (inner.whiten.double() @ span.T).float())


def _with_bias(features: torch.Tensor) -> torch.Tensor:
    """``features`` in float64 with a column of ones (the affine head's design matrix)."""
    return torch.cat([features.double(), torch.ones(len(features), 1, dtype=torch.float64)], 1)


def refit_head(features: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Least-squares weights (features + bias -> targets), in float64."""
    return torch.linalg.lstsq(_with_bias(features), targets.double()).solution


def apply_head(features: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The refitted head's predictions."""
    return (_with_bias(features) @ weights).float()


def holdout_split(shape_category: np.ndarray, fraction: float, rng: np.random.Generator
                  ) -> np.ndarray:
    """Held-out model ids: ``fraction`` of each category's models (at least one, and at least one
    left in the fit)."""
    held = []
    for category in np.unique(shape_category):
        models = np.flatnonzero(shape_category == category)
        if len(models) < 2:
            continue
        count = min(max(1, round(fraction * len(models))), len(models) - 1)
        held.extend(rng.choice(models, count, replace=False))
    return np.sort(np.asarray(held, np.int64))


def search_table(loaded: EmbeddingVariant, out: dict[str, Predictions], truth: dict[str, np.ndarray],
                 train_rows: np.ndarray, refitted: ResidualWhitening) -> list[str]:
    """Part 1: validation and test Top-1 under each search (see the module docstring); the head is
    refitted on the Stage I targets of ``train_rows``."""
    fit_query, fit_ids, database = out["train"].vectors, truth["train"], loaded.database
    head = refit_head(out["train"].features,
                      torch.from_numpy(loaded.targets.vectors[train_rows][:, loaded.part]))
    searches = {
        "L2 (the paper)": None,
        "Mahalanobis, pseudo-inverse (committed)": load_metric(loaded.model_dir, "mahalanobis"),
        "the same, refitted here": refitted,
        "Mahalanobis inside the span of the predictions": in_prediction_span(fit_query, fit_ids, database),
        **{f"Mahalanobis, eigenvalues floored at {f:g} of their mean": floored(fit_query, fit_ids, database, f)
           for f in FLOORS},
    }
    lines = ["| search | directions | validation Top-1 | test Top-1 |", "|---|---|---|---|"]
    for name, whitening in searches.items():
        cells = [f"{top1(out[s].vectors, database, truth[s], whitening=whitening):.3f}" for s in EVALUATED]
        directions = database.shape[1] if whitening is None else whitening.whiten.shape[0]
        lines.append(f"| {name} | {directions} | " + " | ".join(cells) + " |")
    cells = [f"{top1(apply_head(out[s].features, head), database, truth[s]):.3f}" for s in EVALUATED]
    lines.append(f"| L2 after a least-squares refit of the head | {database.shape[1]} | "
                 + " | ".join(cells) + " |")
    return lines


def holdout_table(out: dict[str, Predictions], truth: dict[str, np.ndarray], database: torch.Tensor,
                  refitted: ResidualWhitening, shape_category: np.ndarray, fraction: float, splits: int,
                  rng: np.random.Generator) -> list[str]:
    """Part 2: Top-1 of the held-out and the fitted models' objects, mean ± std over ``splits``
    random held-out splits (see the module docstring); a split whose part has no objects of a
    split of the rows adds nothing to that cell (– where no split has any)."""
    fit_query, fit_ids = out["train"].vectors, truth["train"]
    scores: dict[tuple[str, str, str], list[float]] = {}
    dims = []
    for _ in range(splits):
        held = holdout_split(shape_category, fraction, rng)
        fitted = torch.from_numpy(~np.isin(fit_ids, held))
        without = fit_whitening(fit_query[fitted], torch.from_numpy(fit_ids)[fitted], database)
        dims.append(without.whiten.shape[0])
        floors = [floored(fit_query[fitted], fit_ids[fitted.numpy()], database, f) for f in FLOORS]
        for split in EVALUATED:
            is_held = np.isin(truth[split], held)
            for models, mask in (("held out", is_held), ("fitted", ~is_held)):
                query = out[split].vectors[torch.from_numpy(mask)]
                for search, whitening in zip(HOLDOUT_SEARCHES, (None, refitted, without, *floors)):
                    values = scores.setdefault((split, models, search), [])
                    if mask.any():
                        values.append(top1(query, database, truth[split][mask], whitening=whitening))
    lines = [f"Models outside the fit ({fraction:g} of each category's models held out, {splits} "
             f"splits; the metric fitted without them keeps {min(dims)}–{max(dims)} directions, "
             f"against {refitted.whiten.shape[0]}):", "",
             "| split | objects of the models | " + " | ".join(HOLDOUT_SEARCHES) + " |",
             "|---|---|" + "---|" * len(HOLDOUT_SEARCHES)]
    for split in EVALUATED:
        for models in ("held out", "fitted"):
            cells = []
            for search in HOLDOUT_SEARCHES:
                values = scores[(split, models, search)]
                spread = np.std(values, ddof=1) if len(values) > 1 else 0.0
                cells.append(f"{np.mean(values):.3f} ± {spread:.3f}" if values else "–")
            lines.append(f"| {split} | {models} | " + " | ".join(cells) + " |")
    return lines


def run(args: argparse.Namespace) -> None:
    ws = committed_workspace()
    variants = checked_variants(ws.cfg, args.variants, embedding=True)
    data = ws.data
    rows = {"train": ws.train_rows, "validation": ws.val_rows, "test": ws.split_rows("test")}
    shape_id = data.table["shape_id"].to_numpy(np.int64)
    truth = {split: shape_id[r] for split, r in rows.items()}
    shape_category = (data.table.groupby("shape_id")["category"].first()
                      .reindex(range(data.n_shapes)).to_numpy())
    for variant in variants:
        loaded = load_variant(ws, variant)
        out = {split: loaded.predicted(ws, r) for split, r in rows.items()}
        refitted = fit_whitening(out["train"].vectors, torch.from_numpy(truth["train"]), loaded.database)
        committed = load_metric(loaded.model_dir, "mahalanobis")
        print(f"## {variant} ({loaded.embedding}; {len(ws.train_rows)} training objects fitted; the "
              f"committed metric keeps {committed.whiten.shape[0]} of {loaded.database.shape[1]} "
              "directions)\n")
        print("\n".join(search_table(loaded, out, truth, ws.train_rows, refitted)) + "\n")
        print("\n".join(holdout_table(out, truth, loaded.database, refitted, shape_category,
                                      args.holdout, args.splits,
                                      np.random.default_rng([ws.cfg.seed, 23]))) + "\n")
