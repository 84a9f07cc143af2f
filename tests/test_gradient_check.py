"""The measurement of ``shapepose check gradients`` (:class:`BatchGradients`): each batch's
shares of the six terms' gradient norms and cosines between terms, as mean ± SE over batches."""

from __future__ import annotations

import numpy as np
import torch

from shapepose.checks.gradients import BatchGradients, cell, summary
from shapepose.train.regressor import LOSS_NAMES


def _grads(scale: dict[str, float], direction: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: scale.get(name, 0.0) * direction.get(name, torch.ones(2, 3)) for name in LOSS_NAMES}


X, Y = torch.tensor([[1.0, 0, 0], [0, 0, 0]]), torch.tensor([[0.0, 1, 0], [0, 0, 0]])
TERMS = {name: torch.tensor(1.0) for name in LOSS_NAMES}


def test_shares_follow_the_norms_and_cosines_the_directions() -> None:
    batches = BatchGradients()
    # embed along x, the rotation terms along -x and y (their sum at 135 degrees), cls along y
    for _ in range(2):
        batches.add(TERMS, _grads({"embed": 3.0, "bin_r": 1.0, "delta_r": 1.0, "cls": 2.0},
                                  {"embed": X, "bin_r": -X, "delta_r": Y, "cls": Y}))
    record = summary(batches)
    shares = {name: record["shares"][name][0] for name in LOSS_NAMES}
    assert np.isclose(sum(shares.values()), 1.0)
    assert np.isclose(shares["embed"], 3 / 7) and np.isclose(shares["cls"], 2 / 7)
    assert shares["bin_t"] == 0.0
    value, se = record["cosines"]["embed|rotation"]
    assert np.isclose(value, -1 / np.sqrt(2)) and np.isclose(se, 0.0)
    assert np.isclose(record["cosines"]["embed|cls"][0], 0.0)
    assert np.isclose(record["cosines"]["cls|rotation"][0], 1 / np.sqrt(2))
    assert record["values"]["embed"] == [1.0, 0.0]


def test_the_cosine_is_a_mean_over_batches_whatever_their_norms() -> None:
    """A batch with a large gradient weighs as much as one with a small one: the mean over batches
    is what one optimiser step sees on average."""
    batches = BatchGradients()
    batches.add(TERMS, _grads({"embed": 100.0, "cls": 100.0}, {"embed": X, "cls": X}))
    batches.add(TERMS, _grads({"embed": 0.01, "cls": 0.01}, {"embed": X, "cls": -X}))
    value, se = summary(batches)["cosines"]["embed|cls"]
    assert np.isclose(value, 0.0) and np.isclose(se, 1.0)
    assert cell([0.25, se]) == "+0.250 ± 1.000"


def test_an_absent_term_has_no_cosine_and_one_batch_no_spread() -> None:
    batches = BatchGradients()
    batches.add(TERMS, _grads({"cls": 1.0, "bin_r": 1.0}, {}))
    record = summary(batches)
    assert record["cosines"]["embed|rotation"] is None and cell(record["cosines"]["embed|cls"]) == "—"
    value, se = record["cosines"]["cls|rotation"]
    assert np.isclose(value, 1.0) and se is None and cell([value, se]) == "+1.000"
