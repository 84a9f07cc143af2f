"""Losses: zero for perfect predictions, positive otherwise, finite gradients, fp32 under autocast."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.rotations import matrix_to_sixd, random_rotations
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.losses import (HUBER_DELTA, embedding_loss, rotation_bin_loss, rotation_delta_loss,
                              shape_loss, translation_losses)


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
