"""The Mahalanobis retrieval metric: it is the Mahalanobis distance, it separates models that L2
confuses under anisotropic regression noise, it survives a singular covariance, it round-trips
through its file, and the decoder searches under it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from shapepose import config
from shapepose.decoding import Decoder, decode
from shapepose.errors import DataError
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.retrieval_index import nearest_shapes
from shapepose.retrieval_metric import FILE, METRICS, ResidualWhitening, fit_whitening, load_metric


def _noisy_predictions(n: int, models: int = 40, draw: int = 0
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A database of ``models`` unit-spread 6-d vectors and ``n`` predictions of them whose error
    is large (sigma 3) along three directions and small (0.05) along the other three, plus a bias:
    what an L1 regression that hedges along some directions leaves. The database and the noise's
    directions are fixed; ``draw`` seeds the objects."""
    rng = np.random.default_rng(0)
    database = torch.tensor(rng.standard_normal((models, 6)))
    basis = torch.tensor(np.linalg.qr(rng.standard_normal((6, 6)))[0])
    rng = np.random.default_rng([1, draw])
    ids = torch.tensor(rng.integers(0, models, n))
    noise = torch.tensor(rng.standard_normal((n, 6))) * torch.tensor([3, 3, 3, 0.05, 0.05, 0.05])
    return database[ids] + noise @ basis.T + 0.7, ids, database


def _top1(queries: torch.Tensor, database: torch.Tensor, ids: torch.Tensor) -> float:
    return float((nearest_shapes(queries.float(), database.float(), 1)[0][:, 0] == ids).float().mean())


def test_the_whitened_l2_distance_is_the_mahalanobis_distance() -> None:
    predicted, ids, database = _noisy_predictions(5000)
    metric = fit_whitening(predicted, ids, database)
    residual = predicted.double() - database[ids]
    mean, precision = residual.mean(0), torch.linalg.inv(torch.cov(residual.T))
    q, d = predicted[:7].double(), database[:5]
    diff = q[:, None, :] - d[None, :, :] - mean
    expected = torch.einsum("qmi,ij,qmj->qm", diff, precision, diff).sqrt()
    got = torch.cdist(metric.queries(q).double(), metric.database(d).double())
    assert torch.allclose(got, expected, rtol=1e-4)


def test_it_separates_the_models_that_l2_confuses() -> None:
    fit, fit_ids, database = _noisy_predictions(5000)
    metric = fit_whitening(fit, fit_ids, database)
    held_out, ids, _ = _noisy_predictions(1000, draw=1)
    l2 = _top1(held_out, database, ids)
    mahalanobis = _top1(metric.queries(held_out), metric.database(database), ids)
    assert l2 < 0.5 and mahalanobis > 0.95


def test_a_singular_covariance_keeps_only_the_directions_the_residuals_vary_in() -> None:
    """Predictions confined to a 3-d subspace of 8 dimensions and a database in 4 others: the
    residuals vary in 7 directions, and the fitted metric has exactly those, all finite."""
    rng = np.random.default_rng(1)
    database = torch.zeros(30, 8, dtype=torch.float64)
    database[:, 3:7] = torch.tensor(rng.standard_normal((30, 4)))
    ids = torch.tensor(rng.integers(0, 30, 3000))
    predicted = torch.zeros(3000, 8, dtype=torch.float64)
    predicted[:, :3] = torch.tensor(rng.standard_normal((3000, 3)))
    metric = fit_whitening(predicted, ids, database)
    assert metric.whiten.shape == (7, 8) and torch.isfinite(metric.whiten).all()
    assert torch.allclose(metric.whiten[:, 7], torch.zeros(7), atol=1e-6)


def test_fitting_needs_two_predictions() -> None:
    with pytest.raises(DataError, match="at least 2"):
        fit_whitening(torch.zeros(1, 4), torch.zeros(1, dtype=torch.long), torch.zeros(3, 4))


def test_the_metric_round_trips_through_its_file(tmp_path: Path) -> None:
    predicted, ids, database = _noisy_predictions(500)
    metric = fit_whitening(predicted, ids, database)
    metric.save(tmp_path / FILE)
    loaded = load_metric(tmp_path, "mahalanobis")
    assert loaded is not None
    assert torch.equal(loaded.mean, metric.mean) and torch.equal(loaded.whiten, metric.whiten)
    assert load_metric(tmp_path, "l2") is None


def test_the_config_accepts_exactly_the_metrics_there_are() -> None:
    assert METRICS == config.RETRIEVAL_METRICS


def test_a_missing_or_malformed_metric_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=f"{tmp_path / FILE}: no fitted retrieval metric"):
        load_metric(tmp_path, "mahalanobis")
    with open(tmp_path / FILE, "wb") as f:
        np.savez(f, mean=np.zeros(3, np.float32))
    with pytest.raises(DataError, match=r"missing arrays \['whiten'\]"):
        load_metric(tmp_path, "mahalanobis")
    with pytest.raises(ValueError, match="expected one of"):
        load_metric(tmp_path, "cosine")


def _decoder(database: torch.Tensor, whitening: ResidualWhitening | None) -> Decoder:
    codec = RotationCodec(rotation_bins(8))
    translation = TranslationCodec([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 3)
    return Decoder(codec, translation, database, (0, database.shape[1]), whitening=whitening)


def _outputs(embedding: torch.Tensor) -> dict[str, torch.Tensor]:
    b = len(embedding)
    return {"bin_logits": torch.zeros(b, 8), "sixd": torch.zeros(b, 8, 6) + torch.tensor(
        [1.0, 0, 0, 0, 1.0, 0]), "t_logits": torch.zeros(b, 27), "t_residual": torch.zeros(b, 27, 3),
        "embedding": embedding}


def test_the_decoder_retrieves_under_its_metric() -> None:
    predicted, ids, database = _noisy_predictions(3000)
    metric = fit_whitening(predicted, ids, database)
    queries, truth = predicted[:500].float(), ids[:500]
    plain = decode(_outputs(queries), _decoder(database.float(), None))["shape"]
    identity = ResidualWhitening(torch.zeros(6), torch.eye(6))
    assert torch.equal(decode(_outputs(queries), _decoder(database.float(), identity))["shape"], plain)
    fitted = decode(_outputs(queries), _decoder(database.float(), metric))["shape"]
    assert float((fitted == truth).float().mean()) > float((plain == truth).float().mean()) + 0.3
