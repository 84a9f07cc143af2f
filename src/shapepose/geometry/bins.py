"""Bin-and-delta codecs: targets for, and decoding of, the pose heads of both networks.

Rotation (paper §3.1, Eq. 1): for bins R_i, the label of bin i is 1 for the bin nearest the ground
truth R, ``alpha`` for the other bins within ``beta`` of R, else 0; the delta target of bin i is
R_d,i = R_i @ R, so that R = R_i^T @ R_d,i. A prediction is decoded from its highest-scoring bin and
that bin's 6D delta (Gram-Schmidt, :func:`shapepose.geometry.rotations.sixd_to_matrix`).

Translation (paper §3.2): K = k^3 equal cubes over a box [low, high]; the target is the index of the
cube containing t (flat C order over (x, y, z)) and the offset of t inside that cube divided by the
cube's size, in [0, 1]^3 (0 at the cube's low corner, 0.5 at its centre t_bin).

Both codecs run in at least fp32 (autocast is disabled inside), batched, on the device of their
tensors (``.to(device)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from shapepose.errors import DataError
from shapepose.geometry.rotations import sixd_to_matrix
from shapepose.geometry.so3_grid import nearest_neighbour_spacing


def _working_dtype(x: torch.Tensor) -> torch.dtype:
    """fp64 stays fp64; anything lower (bf16, fp16, ints) is computed in fp32."""
    return torch.promote_types(x.dtype, torch.float32) if x.is_floating_point() else torch.float32


class RotationCodec:
    """Soft bin labels and delta targets for a set of rotation bins, and their decoding."""

    def __init__(self, bins: np.ndarray, alpha: float = 0.5, beta_deg: float | None = None) -> None:
        """``bins`` ``(N, 3, 3)`` rotations; ``alpha`` the label of the near bins; ``beta_deg`` the
        radius of the near bins (None: the grid's mean nearest-neighbour spacing; 0 for N = 1)."""
        bins = np.asarray(bins, dtype=np.float64)
        if bins.ndim != 3 or bins.shape[1:] != (3, 3) or len(bins) == 0:
            raise ValueError(f"rotation bins must have shape (N, 3, 3) with N >= 1, got {bins.shape}")
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
        if beta_deg is None:
            spacing = nearest_neighbour_spacing(bins)
            beta_deg = float(np.rad2deg(spacing.mean())) if spacing.size else 0.0
        if beta_deg < 0:
            raise ValueError(f"beta_deg must be >= 0, got {beta_deg}")
        self.n: int = len(bins)
        self.alpha = float(alpha)
        self.beta_deg = float(beta_deg)
        self.bins: torch.Tensor = torch.as_tensor(bins, dtype=torch.float32)

    def to(self, device: torch.device | str) -> "RotationCodec":
        """Move the bins to ``device`` (in place); returns self."""
        self.bins = self.bins.to(device)
        return self

    def nearest(self, R: torch.Tensor) -> torch.Tensor:
        """Index ``(B,)`` of the bin nearest each rotation ``(B, 3, 3)``."""
        with torch.autocast(R.device.type, enabled=False):
            return self._traces(R).argmax(dim=1)

    def _traces(self, R: torch.Tensor) -> torch.Tensor:
        """tr(R_i^T R) ``(B, N)``; the geodesic distance is arccos((tr - 1) / 2), decreasing in it."""
        dtype = _working_dtype(R)
        return torch.einsum("nij,bij->bn", self.bins.to(dtype), R.to(dtype))

    def encode(self, R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Targets for rotations ``(B, 3, 3)``: labels ``(B, N)`` (1 for the nearest bin, alpha for
        other bins with GD < beta, else 0) and deltas ``(B, N, 3, 3)`` with R_d,i = R_i @ R."""
        if R.ndim != 3 or R.shape[1:] != (3, 3):
            raise ValueError(f"rotations must have shape (B, 3, 3), got {tuple(R.shape)}")
        with torch.autocast(R.device.type, enabled=False):
            dtype = _working_dtype(R)
            R = R.to(dtype)
            bins = self.bins.to(dtype)
            traces = self._traces(R)
            # GD < beta  <=>  tr > 1 + 2 cos(beta): no arccos, exact at small distances.
            near = traces > 1.0 + 2.0 * float(np.cos(np.deg2rad(self.beta_deg)))
            labels = near.to(dtype) * self.alpha
            labels.scatter_(1, traces.argmax(dim=1, keepdim=True), 1.0)
            deltas = bins.unsqueeze(0) @ R.unsqueeze(1)
        return labels, deltas

    def decode(self, logits: torch.Tensor, sixd: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Prediction from bin logits ``(B, N)`` and 6D deltas ``(B, N, 6)``: the rotation
        R = R_i*^T @ f(6D_i*) ``(B, 3, 3)`` of the top bin i* ``(B,)`` and its score sigmoid(logit)."""
        if logits.ndim != 2 or logits.shape[1] != self.n or sixd.shape != (*logits.shape, 6):
            raise ValueError(f"expected logits (B, {self.n}) and 6D deltas (B, {self.n}, 6), got "
                             f"{tuple(logits.shape)} and {tuple(sixd.shape)}")
        with torch.autocast(logits.device.type, enabled=False):
            index = logits.argmax(dim=1)
            rows = torch.arange(len(index), device=index.device)
            score = torch.sigmoid(logits[rows, index].float())
            delta = sixd_to_matrix(sixd[rows, index].to(_working_dtype(sixd)))
            R = self.bins[index].to(delta.dtype).transpose(-1, -2) @ delta
        return R, index, score


class TranslationCodec:
    """Cube index and in-cube residual of up-to-scale translations, and their decoding."""

    def __init__(self, low: Sequence[float], high: Sequence[float], bins_per_axis: int) -> None:
        """Cubes over the box ``[low, high]`` (3 values each), ``bins_per_axis`` per axis."""
        low_t = torch.as_tensor(np.asarray(low, dtype=np.float64), dtype=torch.float32)
        high_t = torch.as_tensor(np.asarray(high, dtype=np.float64), dtype=torch.float32)
        if low_t.shape != (3,) or high_t.shape != (3,) or not bool((high_t > low_t).all()):
            raise ValueError(f"translation range: expected 3 values each with low < high, got "
                             f"low={list(np.asarray(low).ravel())} high={list(np.asarray(high).ravel())}")
        if int(bins_per_axis) != bins_per_axis or bins_per_axis < 1:
            raise ValueError(f"bins_per_axis must be a positive integer, got {bins_per_axis!r}")
        self.k = int(bins_per_axis)
        self.n: int = self.k**3
        self.low = low_t
        self.high = high_t

    @classmethod
    def fit(cls, t: np.ndarray, bins_per_axis: int, quantile: float = 0.005,
            margin: float = 0.05) -> "TranslationCodec":
        """Range per axis from the training translations ``(M, 3)``: the [q, 1 - q] quantiles,
        widened on each side by ``margin`` times their span (a zero span counts as 1e-3)."""
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0 or not np.isfinite(t).all():
            raise DataError(f"translation targets: expected a non-empty (M, 3) array of finite values, "
                            f"got shape {t.shape}")
        if not 0.0 <= quantile < 0.5 or margin < 0:
            raise ValueError(f"quantile must be in [0, 0.5) and margin >= 0, got {quantile}, {margin}")
        lo, hi = np.quantile(t, quantile, axis=0), np.quantile(t, 1.0 - quantile, axis=0)
        span = np.maximum(hi - lo, 1e-3)
        return cls(lo - margin * span, hi + margin * span, bins_per_axis)

    @property
    def size(self) -> torch.Tensor:
        """Edge lengths of one cube ``(3,)``."""
        return (self.high - self.low) / self.k

    @property
    def centres(self) -> torch.Tensor:
        """The cube centres t_bin ``(K, 3)``, in flat index order."""
        return self.low + (self._cells(torch.arange(self.n, device=self.low.device)) + 0.5) * self.size

    def _cells(self, index: torch.Tensor) -> torch.Tensor:
        """Flat cube index ``(B,)`` to per-axis cell indices ``(B, 3)`` as floats."""
        k = self.k
        return torch.stack([index // (k * k), (index // k) % k, index % k], dim=-1).to(self.low.dtype)

    def to(self, device: torch.device | str) -> "TranslationCodec":
        """Move the range to ``device`` (in place); returns self."""
        self.low, self.high = self.low.to(device), self.high.to(device)
        return self

    def encode(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Targets for translations ``(B, 3)`` (clamped into the range): cube index ``(B,)`` long and
        residual ``(B, 3)`` in [0, 1]."""
        if t.ndim != 2 or t.shape[1] != 3:
            raise ValueError(f"translations must have shape (B, 3), got {tuple(t.shape)}")
        with torch.autocast(t.device.type, enabled=False):
            dtype = _working_dtype(t)
            low, high = self.low.to(dtype), self.high.to(dtype)
            u = (torch.minimum(torch.maximum(t.to(dtype), low), high) - low) / (high - low) * self.k
            cell = u.floor().clamp(0, self.k - 1)
            residual = (u - cell).clamp(0.0, 1.0)
            cell = cell.long()
            index = (cell[:, 0] * self.k + cell[:, 1]) * self.k + cell[:, 2]
        return index, residual

    def decode(self, logits: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
        """Translation ``(B, 3)`` from cube logits ``(B, K)`` and residuals ``(B, K, 3)``: the top
        cube's low corner plus its residual times the cube size (residuals are not clamped)."""
        if logits.ndim != 2 or logits.shape[1] != self.n or residual.shape != (*logits.shape, 3):
            raise ValueError(f"expected logits (B, {self.n}) and residuals (B, {self.n}, 3), got "
                             f"{tuple(logits.shape)} and {tuple(residual.shape)}")
        with torch.autocast(logits.device.type, enabled=False):
            index = logits.argmax(dim=1)
            res = residual[torch.arange(len(index), device=index.device), index]
            dtype = _working_dtype(res)
            low, size = self.low.to(dtype), self.size.to(dtype)
            return low + (self._cells(index).to(dtype) + res.to(dtype)) * size

    def to_dict(self) -> dict:
        """Plain data for checkpoints and JSON: ``{"low", "high", "bins_per_axis"}``."""
        return {"low": [float(v) for v in self.low.cpu()], "high": [float(v) for v in self.high.cpu()],
                "bins_per_axis": self.k}

    @classmethod
    def from_dict(cls, d: dict) -> "TranslationCodec":
        """Inverse of :meth:`to_dict`; a missing or bad field is a :class:`DataError`."""
        missing = [key for key in ("low", "high", "bins_per_axis") if key not in d]
        if missing:
            raise DataError(f"translation codec: missing field(s) {missing}; expected "
                            f"'low', 'high' (3 numbers each) and 'bins_per_axis'")
        try:
            return cls(d["low"], d["high"], d["bins_per_axis"])
        except (ValueError, TypeError) as exc:
            raise DataError(f"translation codec: {exc}") from None
