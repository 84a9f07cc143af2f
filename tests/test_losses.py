"""Losses: zero for perfect predictions, positive otherwise, finite gradients, fp32 under autocast;
the triplet losses' hard-negative mining."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.rotations import matrix_to_sixd, random_rotations
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.losses import (HUBER_DELTA, batch_triplet_loss, database_triplet_loss, embedding_loss,
                              hardest_negatives, pairwise_distances, rotation_bin_loss,
                              rotation_delta_loss, shape_loss, translation_losses)


def _rotation_targets(n: int, batch: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    codec = RotationCodec(rotation_bins(n))
    R = torch.as_tensor(random_rotations(batch, np.random.default_rng(n)), dtype=torch.float32)
    return codec.encode(R)


def test_rotation_bin_loss_is_bce_and_minimal_at_the_labels() -> None:
    labels, _ = _rotation_targets(32)
    hard = (labels == 1).float()
    perfect = torch.where(hard == 1, 30.0, -30.0)
    assert rotation_bin_loss(perfect, hard) < 1e-10
    logits = torch.randn_like(labels)
    expected = -(labels * F.logsigmoid(logits) + (1 - labels) * F.logsigmoid(-logits)).mean()
    assert torch.allclose(rotation_bin_loss(logits, labels), expected, atol=1e-6)
    # With soft labels the minimum is at logit(y), i.e. sigmoid(logit) = y.
    soft_opt = torch.logit(labels.clamp(1e-6, 1 - 1e-6))
    assert rotation_bin_loss(soft_opt, labels) < rotation_bin_loss(soft_opt + 0.1, labels)


@pytest.mark.parametrize("n", [1, 32, 576])
def test_rotation_delta_loss_zero_at_targets_and_gradient_finite(n: int) -> None:
    labels, deltas = _rotation_targets(n)
    sixd = matrix_to_sixd(deltas).clone().requires_grad_(True)
    loss = rotation_delta_loss(sixd, deltas, labels)
    assert loss.item() < 1e-3  # fp32 asin at (almost) zero distance
    loss.backward()
    assert torch.isfinite(sixd.grad).all()
    # Only bins with label > 0 contribute, and a wrong delta there costs its geodesic distance.
    inactive = labels == 0
    if inactive.any():
        moved = matrix_to_sixd(deltas).clone()
        moved[inactive] = torch.randn(int(inactive.sum()), 6)
        assert rotation_delta_loss(moved, deltas, labels).item() < 1e-3
    rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    wrong = matrix_to_sixd(rz @ deltas)  # 90 deg off everywhere
    assert rotation_delta_loss(wrong, deltas, labels).item() == pytest.approx(np.pi / 2, abs=1e-4)


def test_rotation_delta_loss_exact_identity_gradient() -> None:
    eye = torch.eye(3).expand(4, 2, 3, 3)
    sixd = matrix_to_sixd(eye).clone().requires_grad_(True)
    labels = torch.tensor([[1.0, 0.5]] * 4)
    loss = rotation_delta_loss(sixd, eye, labels)
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(sixd.grad).all()


def test_rotation_delta_loss_is_mean_geodesic_in_radians() -> None:
    # A 90 deg error on one active bin and 0 on the other: mean pi / 4.
    target = torch.eye(3).expand(1, 2, 3, 3)
    rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    pred = matrix_to_sixd(torch.stack([rz, torch.eye(3)]).unsqueeze(0))
    loss = rotation_delta_loss(pred, target, torch.tensor([[1.0, 0.5]]))
    assert loss.item() == pytest.approx(np.pi / 4, abs=1e-5)


def test_translation_losses() -> None:
    codec = TranslationCodec([0, 0, 0], [1, 1, 1], 2)
    t = torch.rand(32, 3, generator=torch.Generator().manual_seed(0))
    index, residual = codec.encode(t)
    residual_pred = torch.rand(32, 8, 3)
    residual_pred[torch.arange(32), index] = residual
    perfect = F.one_hot(index, 8).float() * 40 - 20
    bin_loss, delta_loss = translation_losses(perfect, residual_pred, index, residual)
    assert bin_loss.item() < 1e-6 and delta_loss.item() == 0.0
    off = residual_pred.clone()
    off[torch.arange(32), index] += 0.2
    bin_loss, delta_loss = translation_losses(torch.zeros(32, 8), off, index, residual)
    assert bin_loss.item() == pytest.approx(np.log(8), abs=1e-5)
    assert delta_loss.item() == pytest.approx(0.5 * 0.2**2, abs=1e-6)  # quadratic zone, delta 1
    far = residual_pred.clone()
    far[torch.arange(32), index] += 3.0
    assert translation_losses(perfect, far, index, residual)[1].item() == pytest.approx(
        HUBER_DELTA * (3.0 - 0.5 * HUBER_DELTA), abs=1e-5)  # linear zone


def test_embedding_and_shape_losses() -> None:
    target = torch.randn(8, 1024)
    assert embedding_loss(target.clone(), target).item() == 0.0
    assert embedding_loss(target + 0.5, target).item() == pytest.approx(0.5, abs=1e-6)
    shape_id = torch.arange(8)
    assert shape_loss(F.one_hot(shape_id, 10).float() * 50, shape_id).item() < 1e-6
    assert shape_loss(torch.zeros(8, 10), shape_id).item() == pytest.approx(np.log(10), abs=1e-6)


def test_losses_are_fp32_under_bf16_autocast() -> None:
    labels, deltas = _rotation_targets(32)
    logits = torch.randn(16, 32)
    sixd = matrix_to_sixd(deltas) + 0.05 * torch.randn(16, 32, 6)
    reference = (rotation_bin_loss(logits, labels), rotation_delta_loss(sixd, deltas, labels))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        layer = torch.nn.Linear(6, 6)
        sixd_bf16 = layer(sixd)  # a bf16 network output
        assert sixd_bf16.dtype == torch.bfloat16
        got = (rotation_bin_loss(logits.bfloat16(), labels), rotation_delta_loss(sixd, deltas, labels),
               rotation_delta_loss(sixd_bf16, deltas, labels), embedding_loss(sixd_bf16, sixd),
               shape_loss(logits.bfloat16(), torch.zeros(16, dtype=torch.long)))
    assert all(x.dtype == torch.float32 for x in got)
    assert torch.allclose(got[0], reference[0], atol=1e-2)
    assert torch.equal(got[1], reference[1])  # fp32 inputs: bit-identical to outside autocast


def test_hardest_negative_is_the_closest_vector_of_another_model() -> None:
    queries = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    candidates = torch.tensor([[0.1, 0.0], [1.0, 0.0], [3.0, 0.0], [9.0, 0.0]])
    dist = pairwise_distances(queries, candidates)
    # query 0 is model 0: its own candidate (0.1 away) is skipped, the next other model is row 1
    picked = hardest_negatives(dist, torch.tensor([0, 2]), torch.tensor([0, 1, 2, 3]))
    assert picked.tolist() == [1, 3]


def _pairs(offset: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Two models, two samples each: the samples of a model 0.1 apart, the models ``offset`` apart."""
    vectors = torch.tensor([[0.0, 0.0], [0.1, 0.0], [offset, 0.0], [offset + 0.1, 0.0]])
    return vectors, torch.tensor([0, 0, 1, 1])


def test_batch_triplet_loss_is_zero_when_positives_win_by_the_margin() -> None:
    vectors, ids = _pairs(2.0)      # positive 0.1, nearest negative >= 1.9: margin 1 is met
    assert float(batch_triplet_loss(vectors, ids, margin=1.0)) == 0.0
    vectors, ids = _pairs(0.5)      # nearest negative 0.4 (anchor 1 -> sample 2): violated
    loss = batch_triplet_loss(vectors.requires_grad_(True), ids, margin=1.0)
    # per anchor: 0.1 - d(a, nearest other) + 1 with d = 0.5, 0.4, 0.4, 0.5
    assert float(loss.detach()) == pytest.approx(np.mean([0.6, 0.7, 0.7, 0.6]), abs=1e-5)
    loss.backward()
    assert torch.isfinite(vectors.grad).all() and vectors.grad.abs().sum() > 0


def test_batch_triplet_loss_uses_the_farthest_positive_and_skips_anchors_without_one() -> None:
    vectors = torch.tensor([[0.0, 0.0], [0.2, 0.0], [0.5, 0.0], [5.0, 0.0]])
    ids = torch.tensor([0, 0, 0, 1])          # model 1 has no positive: not an anchor
    # anchor 0: farthest positive 0.5, negative 5.0 -> 0; anchor 2: positive 0.5, negative 4.5 -> 0
    assert float(batch_triplet_loss(vectors, ids, margin=1.0)) == 0.0
    assert float(batch_triplet_loss(vectors, ids, margin=4.8)) == pytest.approx((0.3 + 0.8 + 0.3) / 3, abs=1e-5)
    assert float(batch_triplet_loss(vectors, torch.tensor([0, 1, 2, 3]), margin=1.0)) == 0.0


def test_batch_triplet_loss_takes_the_nearest_negative_in_the_batch() -> None:
    # models 0 and 2 lie 0.5 apart, model 1 far away: every violation comes from the nearest model
    vectors = torch.tensor([[0.0], [0.1], [3.0], [3.1], [0.6], [0.7]])
    ids = torch.tensor([0, 0, 1, 1, 2, 2])
    # anchors 0, 1 (model 0) and 4, 5 (model 2): 0.1 - 0.6, 0.5, 0.5, 0.6 + 1; model 1's anchors: 0
    expected = (0.5 + 0.6 + 0.6 + 0.5) / 6
    assert float(batch_triplet_loss(vectors, ids, margin=1.0)) == pytest.approx(expected, abs=1e-5)
    far = batch_triplet_loss(vectors[:4], ids[:4], margin=1.0)    # without model 2: satisfied
    assert float(far) == 0.0


def test_database_triplet_loss_ranks_the_prediction_against_every_other_model() -> None:
    database = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 5.0]])
    near_own = torch.tensor([[0.05, 0.0]])
    assert float(database_triplet_loss(near_own, database, torch.tensor([0]), margin=0.5)) == 0.0
    between = torch.tensor([[0.6, 0.0]], requires_grad=True)    # closer to model 1 than to its own
    loss = database_triplet_loss(between, database, torch.tensor([0]), margin=0.5)
    assert float(loss.detach()) == pytest.approx(0.6 - 0.4 + 0.5, abs=1e-5)
    loss.backward()
    assert between.grad[0, 0] > 0    # a descent step (minus the gradient) moves it towards model 0


def test_triplet_losses_stay_fp32_under_autocast() -> None:
    vectors, ids = _pairs(0.5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = batch_triplet_loss(vectors.bfloat16(), ids, margin=1.0)
        ranked = database_triplet_loss(vectors[:2].bfloat16(), vectors.bfloat16(), torch.tensor([0, 1]), 1.0)
    assert loss.dtype == torch.float32 and ranked.dtype == torch.float32
