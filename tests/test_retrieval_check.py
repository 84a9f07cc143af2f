"""``scripts/retrieval_check.py``'s hedging table: objects in thirds by the classifier's
confidence, the distance of each prediction to the database vector the classifier expects, and
how concentrated the answers are."""

from __future__ import annotations

import numpy as np
import torch

from scripts_module import load_script


def _cells(row: str) -> list[str]:
    return [cell.strip() for cell in row.strip("|").split("|")]


def test_a_hedged_prediction_lies_on_the_expected_vector_and_the_thirds_follow_confidence() -> None:
    """Nine objects over a database of four models: three confident and right, three torn between
    two models and predicted next to their average (the hedge), three leaning to the right model.
    The least sure third is the torn one: its predictions lie next to the expected database vector
    and retrieve none of their models, while the sure third retrieves every one."""
    check = load_script("retrieval_check")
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
    check = load_script("retrieval_check")
    database = torch.stack([torch.arange(10.0) * 10, torch.zeros(10)], 1)
    truth = np.arange(10)
    probs = torch.eye(10)
    query = database[[0] * 10]
    shares = check.hedging(query, database[truth], probs, database, truth)[-1]
    assert "embedding 1.00, classifier 0.80, true models 0.80" in shares
