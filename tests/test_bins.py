"""Bin-and-delta codecs: exact round trips for every paper bin count, soft labels, translation cubes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from shapepose.errors import DataError
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.rotations import geodesic, geodesic_torch, matrix_to_sixd, random_rotations
from shapepose.geometry.so3_grid import rotation_bins, spacing_stats


def _rotations(n: int, seed: int = 0) -> torch.Tensor:
    return torch.as_tensor(random_rotations(n, np.random.default_rng(seed)), dtype=torch.float32)


@pytest.mark.parametrize("n", [1, 8, 32, 72, 576])
def test_perfect_prediction_round_trip(n: int) -> None:
    codec = RotationCodec(rotation_bins(n))
    R = _rotations(64, seed=n)
    labels, deltas = codec.encode(R)
    assert labels.shape == (64, n) and deltas.shape == (64, n, 3, 3)
    # A perfect network: the nearest bin has the top logit and every 6D is the delta target.
    logits = torch.where(labels == 1, 5.0, -5.0)
    R_hat, index, score = codec.decode(logits, matrix_to_sixd(deltas))
    err = Rotation.from_matrix(R_hat.double().numpy()).inv() * Rotation.from_matrix(R.double().numpy())
    assert err.magnitude().max() < 1e-4
    assert torch.equal(index, codec.nearest(R))
    assert torch.allclose(score, torch.sigmoid(torch.tensor(5.0)))
    # Paper Eq. 1 holds for every bin, not only the decoded one.
    back = codec.bins.transpose(-1, -2).unsqueeze(0) @ deltas
    assert (back - R.unsqueeze(1)).abs().max() < 1e-5


@pytest.mark.parametrize("n", [8, 32, 72])
def test_labels_one_at_nearest_alpha_within_beta(n: int) -> None:
    bins = rotation_bins(n)
    codec = RotationCodec(bins, alpha=0.25)
    assert codec.beta_deg == pytest.approx(spacing_stats(bins, n_random=10)["nn_spacing_deg"]["mean"])
    R = _rotations(200, seed=1)
    labels, _ = codec.encode(R)
    dist = np.rad2deg(geodesic(bins[None], R.double().numpy()[:, None]))  # (B, N) in degrees
    nearest = dist.argmin(axis=1)
    assert ((labels == 1).sum(dim=1) == 1).all()
    assert (labels.argmax(dim=1).numpy() == nearest).all()
    expected = np.where(dist < codec.beta_deg, 0.25, 0.0)
    expected[np.arange(len(R)), nearest] = 1.0
    np.testing.assert_allclose(labels.numpy(), expected)
    assert set(np.unique(labels.numpy())) <= {0.0, 0.25, 1.0}
    assert (labels == 0.25).any()


def test_label_edge_cases() -> None:
    one = RotationCodec(rotation_bins(1))
    assert one.beta_deg == 0.0
    labels, deltas = one.encode(_rotations(5))
    assert torch.equal(labels, torch.ones(5, 1))
    assert torch.allclose(deltas[:, 0], _rotations(5))  # N = 1: the delta is R itself
    hard = RotationCodec(rotation_bins(32), beta_deg=0.0)
    assert torch.equal(hard.encode(_rotations(50))[0].sum(dim=1), torch.ones(50))
    # A rotation exactly on a bin: 1 there, and the bin's neighbours (58.3 deg away) within beta.
    codec = RotationCodec(rotation_bins(32), beta_deg=59.0)
    labels, _ = codec.encode(codec.bins[3:4])
    assert labels[0, 3] == 1.0 and (labels[0] == 0.5).sum() >= 1
    with pytest.raises(ValueError, match=r"\(N, 3, 3\)"):
        RotationCodec(np.eye(3))
    with pytest.raises(ValueError, match="alpha"):
        RotationCodec(rotation_bins(8), alpha=2.0)


def test_geodesic_matches_scipy_magnitude() -> None:
    rng = np.random.default_rng(2)
    R1, R2 = (torch.as_tensor(random_rotations(100, rng)) for _ in range(2))
    expected = (Rotation.from_matrix(R1.numpy()).inv() * Rotation.from_matrix(R2.numpy())).magnitude()
    np.testing.assert_allclose(geodesic_torch(R1, R2).numpy(), expected, atol=1e-9)
    np.testing.assert_allclose(geodesic(R1.numpy(), R2.numpy()), expected, atol=1e-7)


def test_codec_dtypes_devices_and_autocast() -> None:
    codec = RotationCodec(rotation_bins(32)).to("cpu")
    R = _rotations(8)
    labels64, deltas64 = codec.encode(R.double())
    assert deltas64.dtype == torch.float64
    with torch.autocast("cpu", dtype=torch.bfloat16):
        labels, deltas = codec.encode(R)
        R_hat, _, _ = codec.decode(torch.where(labels == 1, 1.0, 0.0).bfloat16(),
                                   matrix_to_sixd(deltas).bfloat16())
    assert deltas.dtype == torch.float32 and R_hat.dtype == torch.float32
    assert torch.equal(labels, labels64.float())
    assert geodesic_torch(R_hat, R).max() < 0.05  # bf16 6D inputs: ~1e-2 rad
    with pytest.raises(ValueError, match=r"\(B, 32, 6\)"):
        codec.decode(torch.zeros(2, 32), torch.zeros(2, 31, 6))


def test_translation_round_trip_and_clamping() -> None:
    codec = TranslationCodec([-0.25, -0.25, 0.5], [1.5, 1.5, 10.0], bins_per_axis=3)
    assert codec.n == 27
    rng = np.random.default_rng(0)
    t = torch.as_tensor(rng.uniform([-0.25, -0.25, 0.5], [1.5, 1.5, 10.0], size=(500, 3)))
    index, residual = codec.encode(t)
    assert index.dtype == torch.long and index.min() >= 0 and index.max() < 27
    assert residual.min() >= 0 and residual.max() <= 1
    # Flat C order over (x, y, z) and the residual is the offset from the cube's low corner.
    cells = np.floor((t.numpy() - [-0.25, -0.25, 0.5]) / (np.array([1.75, 1.75, 9.5]) / 3)).astype(int)
    np.testing.assert_array_equal(index.numpy(), np.ravel_multi_index(cells.T, (3, 3, 3)))
    logits = torch.nn.functional.one_hot(index, 27).double() * 10
    res_all = torch.rand(500, 27, 3, dtype=torch.float64)
    res_all[torch.arange(500), index] = residual
    assert torch.allclose(codec.decode(logits, res_all), t, atol=1e-6)
    # Centres decode from residual 0.5.
    centre_pred = codec.decode(torch.eye(27), torch.full((27, 27, 3), 0.5))
    assert torch.allclose(centre_pred, codec.centres, atol=1e-6)
    # Outside the range: clamped onto the box.
    out = torch.tensor([[-5.0, 0.6, 100.0], [2.0, -1.0, 0.0]])
    index, residual = codec.encode(out)
    decoded = codec.decode(torch.nn.functional.one_hot(index, 27).float(),
                           residual.unsqueeze(1).expand(2, 27, 3))
    expected = torch.tensor([[-0.25, 0.6, 10.0], [1.5, -0.25, 0.5]])
    assert torch.allclose(decoded, expected, atol=1e-6)
    assert residual.min() >= 0 and residual.max() <= 1


def test_translation_fit_and_serialisation() -> None:
    rng = np.random.default_rng(1)
    t = rng.normal([0.5, 0.5, 3.0], [0.1, 0.2, 1.0], size=(4000, 3))
    t[0] = [50.0, 50.0, 500.0]  # an outlier does not stretch the range
    codec = TranslationCodec.fit(t, bins_per_axis=4)
    lo, hi = np.quantile(t, 0.005, axis=0), np.quantile(t, 0.995, axis=0)
    np.testing.assert_allclose(codec.low.numpy(), lo - 0.05 * (hi - lo), rtol=1e-6)
    np.testing.assert_allclose(codec.high.numpy(), hi + 0.05 * (hi - lo), rtol=1e-6)
    index, _ = codec.encode(torch.as_tensor(t))
    assert len(torch.unique(index)) > 30  # the data spreads over the cubes
    again = TranslationCodec.from_dict(json.loads(json.dumps(codec.to_dict())))
    assert again.n == 64 and torch.equal(again.low, codec.low) and torch.equal(again.high, codec.high)
    with pytest.raises(DataError, match="bins_per_axis"):
        TranslationCodec.from_dict({"low": [0, 0, 0], "high": [1, 1, 1]})
    with pytest.raises(DataError, match="low < high"):
        TranslationCodec.from_dict({"low": [0, 0, 0], "high": [1, 0, 1], "bins_per_axis": 2})
    with pytest.raises(DataError, match=r"\(M, 3\)"):
        TranslationCodec.fit(np.zeros((10, 2)), 3)
    flat = TranslationCodec.fit(np.ones((5, 3)), 2)
    assert bool((flat.high > flat.low).all())
