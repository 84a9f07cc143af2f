"""``shapepose check retrieval``'s hedging table (:mod:`shapepose.checks.retrieval`): objects in
thirds by the classifier's confidence, the distance of each prediction to the database vector the
classifier expects, and how concentrated the answers are; and the searches it compares
(:mod:`shapepose.checks.workspace`)."""

from __future__ import annotations

import numpy as np
import torch

from shapepose.checks import retrieval as check
from shapepose.checks.workspace import top1
from shapepose.retrieval_metric import ResidualWhitening


def _cells(row: str) -> list[str]:
    return [cell.strip() for cell in row.strip("|").split("|")]


def test_a_hedged_prediction_lies_on_the_expected_vector_and_the_thirds_follow_confidence() -> None:
    """Nine objects over a database of four models: three confident and right, three torn between
    two models and predicted next to their average (the hedge), three leaning to the right model.
    The least sure third is the torn one: its predictions lie next to the expected database vector
    and retrieve none of their models, while the sure third retrieves every one."""
    database = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    truth = np.array([0, 1, 2, 0, 1, 2, 0, 0, 0])
    probs = torch.zeros(9, 4)
    probs[[0, 1, 2], [0, 1, 2]] = 1.0                    # sure and right
    probs[3:6, 0] = probs[3:6, 3] = 0.5                  # torn between models 0 and 3
    probs[6:, 0], probs[6:, 1] = 0.7, 0.3                # leaning to the right model
    query = database[truth].clone()
    query[3:6] = probs[3:6] @ database                   # the hedge: (5, 5), equally far from all four
    query[3:6] += 0.1                                    # nearest to model 3, never the truth
    target = database[truth]
    rows = check.hedging(query, target, probs, database, truth)
    low, middle, high, _ = rows
    assert _cells(low)[:3] == ["low", "3", "0.50"]
    assert _cells(low)[4] == "0.000" and float(_cells(low)[6]) < 0.2
    assert _cells(middle)[2] == "0.70" and _cells(high)[2] == "1.00"
    assert _cells(high)[3:5] == ["1.000", "1.000"] and _cells(high)[5] == "0.0"


def test_the_answers_concentration_is_the_8_most_chosen_models_share() -> None:
    """Ten objects of ten models: the classifier names each one's own, the embedding sends all to
    model 0. The 8 most-chosen models take all of the embedding's answers and 8 of 10 of the
    classifier's and of the true models."""
    database = torch.stack([torch.arange(10.0) * 10, torch.zeros(10)], 1)
    truth = np.arange(10)
    probs = torch.eye(10)
    query = database[[0] * 10]
    shares = check.hedging(query, database[truth], probs, database, truth)[-1]
    assert "embedding 1.00, classifier 0.80, true models 0.80" in shares


def test_the_search_under_a_fitted_metric_gets_its_own_column() -> None:
    """Under the identity whitening the Mahalanobis column repeats the L2 one; under a whitening
    whose mean undoes a shared offset of the predictions it retrieves what L2 misses; without a
    metric the column is empty."""
    database = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    truth = np.array([0, 1, 2, 3, 0, 1])
    probs = torch.eye(4)[truth] * 0.6 + 0.1
    query = database[truth] + 0.1
    plain = check.hedging(query, database[truth], probs, database, truth)
    assert all(_cells(row)[7] == "–" for row in plain[:3])
    identity = check.hedging(query, database[truth], probs, database, truth,
                             ResidualWhitening(torch.zeros(2), torch.eye(2)))
    assert all(_cells(row)[7] == _cells(row)[4] for row in identity[:3])
    assert "embedding (Mahalanobis) " in identity[-1]
    offset = database[truth] + torch.tensor([6.0, 0.0])        # every prediction 6 to the right
    assert top1(offset, database, truth) == 0.5                 # models 0 and 2 go to 1 and 3
    assert top1(offset, database, truth,
                whitening=ResidualWhitening(torch.tensor([6.0, 0.0]), torch.eye(2))) == 1.0
