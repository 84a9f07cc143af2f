"""The distance retrieval by the regressed embedding ranks the shape database with.

``l2`` is the paper's: the nearest database vector (§3.1). ``mahalanobis`` is the nearest database
vector under the regression's own error model: the predicted retrieval vector of an object is taken
as its model's database vector plus a residual drawn from one Gaussian shared by all models, whose
mean and covariance are fitted after training on the training images' predictions (no
augmentation). Ranking by ``(q - d_m - mean)^T cov^+ (q - d_m - mean)`` is an L2 search after a
whitening (``q -> W (q - mean)``, ``d -> W d``), so every index of :mod:`shapepose.retrieval_index`
serves either metric. The covariance is singular: the predictions span the head's input width and
the database its own few directions, so directions whose residual variance is below ``RTOL`` times
the largest are left out (the pseudo-inverse); over them every training object's residual is the same.

Every profile retrieves by ``l2``, the paper's search; ``evaluate`` reports the fitted metric's
Top-1 beside it (``retrieval.by_embedding_mahalanobis``), as a diagnosis: the regression's
residuals are far from isotropic, and L2 weighs the directions the network regresses loosely as
much as those it regresses precisely. The metric serves a closed database only: a CAD model whose
training images were left out of the fit is never retrieved under it (`python scripts/metric_check.py`),
so it is not the paper's method and never its headline figure.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from shapepose.atomic import atomic_path
from shapepose.errors import DataError

METRICS = ("l2", "mahalanobis")   # config.py validates retrieval.metric against it
FILE = "retrieval_metric.npz"     # in the model directory `train_regressor` writes
RTOL = 1e-9                       # eigenvalues below RTOL x the largest are left out


@dataclass
class ResidualWhitening:
    """The Mahalanobis metric as a whitening: ``mean`` ``(d,)`` of the residuals, ``whiten``
    ``(k, d)`` with ``whiten.T @ whiten`` the pseudo-inverse of their covariance."""

    mean: torch.Tensor
    whiten: torch.Tensor

    def queries(self, vectors: torch.Tensor) -> torch.Tensor:
        """Predicted retrieval vectors ``(B, d)`` in the whitened space ``(B, k)``."""
        return (vectors.to(self.whiten.dtype) - self.mean) @ self.whiten.T

    def database(self, vectors: torch.Tensor) -> torch.Tensor:
        """Database vectors ``(M, d)`` in the whitened space ``(M, k)``."""
        return vectors.to(self.whiten.dtype) @ self.whiten.T

    def to(self, device: torch.device) -> "ResidualWhitening":
        """The same metric on ``device``."""
        return ResidualWhitening(self.mean.to(device), self.whiten.to(device))

    def save(self, path: Path) -> None:
        """Write ``path`` (an ``.npz`` of ``mean`` and ``whiten``) atomically."""
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, mean=self.mean.cpu().numpy(), whiten=self.whiten.cpu().numpy())

    @classmethod
    def load(cls, path: Path) -> "ResidualWhitening":
        """Read what :meth:`save` wrote; a missing file or array is a :class:`DataError` naming it."""
        if not path.is_file():
            raise DataError(f"{path}: no fitted retrieval metric (retrieval.metric=mahalanobis needs "
                            "a regressor trained by this version: retrain it, or use the l2 metric)")
        with np.load(path) as f:
            missing = {"mean", "whiten"} - set(f.files)
            if missing:
                raise DataError(f"{path}: missing arrays {sorted(missing)} (expected mean, whiten)")
            return cls(torch.from_numpy(f["mean"]), torch.from_numpy(f["whiten"]))


def fit_whitening(predicted: torch.Tensor, shape_ids: torch.Tensor, database: torch.Tensor
                  ) -> ResidualWhitening:
    """The metric of residuals ``predicted (N, d) - database[shape_ids]`` (in float64, stored in
    float32: the transform itself, not the search, so the rounding does not move a ranking)."""
    if len(predicted) < 2:
        raise DataError(f"fit_whitening: {len(predicted)} training predictions; at least 2 needed")
    residual = predicted.double() - database.double()[shape_ids]
    mean = residual.mean(0)
    values, vectors = torch.linalg.eigh(torch.cov(residual.T))
    keep = values > RTOL * values[-1]
    whiten = (vectors[:, keep] / values[keep].sqrt()).T
    return ResidualWhitening(mean.float(), whiten.float())


def load_metric(model_dir: Path, metric: str) -> ResidualWhitening | None:
    """The whitening of ``model_dir`` for ``metric`` (None for ``l2``)."""
    if metric not in METRICS:
        raise ValueError(f"retrieval metric {metric!r}: expected one of {METRICS}")
    return ResidualWhitening.load(model_dir / FILE) if metric == "mahalanobis" else None
