"""``shapepose check metric`` (:mod:`shapepose.checks.metric`): the alternatives to the fitted metric
it prints, and its split of the CAD models into fitted and held-out ones."""

from __future__ import annotations

import numpy as np
import torch

from shapepose.checks import metric as check
from shapepose.retrieval_metric import fit_whitening


def _distances(whitening, query: torch.Tensor, database: torch.Tensor) -> torch.Tensor:
    return torch.cdist(whitening.queries(query).double(), whitening.database(database).double())


def test_the_held_out_models_come_from_every_category_and_leave_each_one_fitted_models() -> None:
    """A fifth of each category's models is held out: at least one, never all of them; a category
    of one model keeps it in the fit; the same seed draws the same models."""
    category = np.array(["car"] * 10 + ["boat"] * 3 + ["sofa"] * 2 + ["train"])
    held = check.holdout_split(category, 0.2, np.random.default_rng(0))
    counts = {c: int((category[held] == c).sum()) for c in ("car", "boat", "sofa", "train")}
    assert counts == {"car": 2, "boat": 1, "sofa": 1, "train": 0}
    assert np.array_equal(held, check.holdout_split(category, 0.2, np.random.default_rng(0)))
    assert len(np.unique(held)) == len(held)


def test_the_in_span_metric_ignores_the_directions_the_predictions_never_vary_in() -> None:
    """Predictions vary in the first two of four coordinates only; the database also differs in the
    third. The in-span metric is blind to the third coordinate (two models differing only there are
    equally near), while the pseudo-inverse of the whole residual covariance keeps it."""
    rng = np.random.default_rng(1)
    database = torch.tensor([[0.0, 0.0, 0.0, 0.0], [4.0, 0.0, 0.0, 0.0], [0.0, 4.0, 0.0, 0.0],
                             [0.0, 0.0, 3.0, 0.0]])
    ids = rng.integers(0, 4, 400)
    query = torch.zeros(400, 4)
    query[:, :2] = database[ids, :2] + torch.from_numpy(rng.normal(0, [1.0, 0.3], (400, 2))).float()
    span = check.in_prediction_span(query, ids, database)
    assert span.whiten.shape[0] == 2
    assert torch.allclose(span.whiten[:, 2:], torch.zeros(2, 2), atol=1e-5)
    dist = _distances(span, query[:5], database)
    assert torch.allclose(dist[:, 0], dist[:, 3], atol=1e-4)
    full = fit_whitening(query, torch.from_numpy(ids), database)
    assert full.whiten.shape[0] == 3


def test_a_floor_below_every_eigenvalue_is_the_plain_metric_and_a_high_one_is_l2() -> None:
    """On a full-rank residual covariance a negligible floor changes no distance; a floor far above
    every eigenvalue makes the metric a scaled L2 around the residuals' mean."""
    rng = np.random.default_rng(2)
    database = torch.from_numpy(rng.normal(0, 5, (6, 3))).float()
    ids = rng.integers(0, 6, 500)
    query = database[ids] + torch.from_numpy(rng.normal(0, [2.0, 0.5, 0.1], (500, 3))).float()
    plain = fit_whitening(query, torch.from_numpy(ids), database)
    low = check.floored(query, ids, database, 1e-9)
    assert torch.allclose(_distances(low, query[:8], database), _distances(plain, query[:8], database),
                          rtol=1e-4)
    high = check.floored(query, ids, database, 1e6)
    shifted = query[:8] - high.mean
    ratio = _distances(high, query[:8], database) / torch.cdist(shifted.double(), database.double())
    assert torch.allclose(ratio, ratio[0, 0].expand_as(ratio), rtol=1e-4)


def test_the_head_refit_recovers_a_linear_map_with_its_bias() -> None:
    """Targets made by an exact affine map of the features are reproduced by the refitted head."""
    rng = np.random.default_rng(3)
    features = torch.from_numpy(rng.normal(size=(200, 5))).float()
    weights, bias = torch.from_numpy(rng.normal(size=(5, 4))), torch.tensor([1.0, -2.0, 0.5, 3.0])
    targets = (features.double() @ weights + bias).float()
    head = check.refit_head(features, targets)
    assert torch.allclose(check.apply_head(features[:10], head), targets[:10], atol=1e-4)
