"""Rotation conventions of PASCAL3D+, geodesic distance and the 6D representation.

Conventions (pinned by tests):
- rotations act on column vectors; ``R`` maps CAD (object) coordinates into the PASCAL3D+ camera
  frame (x right, y up, camera looking down -z);
- ``R(azimuth, elevation, theta) = Rz(theta) @ Rx(elevation - pi/2) @ Rz(-azimuth)``, angles given in
  **degrees** at this API (as annotated) and converted here;
- the geodesic distance is ``arccos(clip((tr(R1^T R2) - 1) / 2, -1, 1))``, in radians unless named
  ``*_deg``;
- the 6D representation is the first two columns of ``R``, shaped ``...x3x2`` (roma's convention).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:
    import torch


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` in float64 (``...xNxK`` by ``...xKxM``), summed over K in a fixed order with one
    rounding per multiply and per add, so that it gives the same bits on every CPU. NumPy's ``@``
    calls BLAS, whose kernel (OpenBLAS picks one per CPU: SkylakeX, Haswell, Zen...) orders and
    fuses the products its own way: the annotations ``synthesize`` writes and the rotations
    ``prepare`` tabulates then differed in their last bits between an Intel and an AMD host.
    For the small products of the camera and the viewpoint (K = 3), not for bulk work."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    out = a[..., :, :1] * b[..., :1, :]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k:k + 1] * b[..., k:k + 1, :]
    return out


def rot_z(phi: np.ndarray | float) -> np.ndarray:
    """Active rotation about z by ``phi`` radians, shape ``...x3x3``."""
    phi = np.asarray(phi, dtype=np.float64)
    c, s = np.cos(phi), np.sin(phi)
    z, o = np.zeros_like(phi), np.ones_like(phi)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rot_x(phi: np.ndarray | float) -> np.ndarray:
    """Active rotation about x by ``phi`` radians, shape ``...x3x3``."""
    phi = np.asarray(phi, dtype=np.float64)
    c, s = np.cos(phi), np.sin(phi)
    z, o = np.zeros_like(phi), np.ones_like(phi)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def euler_to_matrix(azimuth: np.ndarray | float, elevation: np.ndarray | float,
                    theta: np.ndarray | float) -> np.ndarray:
    """PASCAL3D+ viewpoint (degrees) to the rotation CAD -> camera, shape ``...x3x3``."""
    a, e, t = (np.deg2rad(np.asarray(v, dtype=np.float64)) for v in (azimuth, elevation, theta))
    return matmul(matmul(rot_z(t), rot_x(e - np.pi / 2)), rot_z(-a))


def matrix_to_euler(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`euler_to_matrix`: (azimuth in [0, 360), elevation in [-90, 90], theta in
    (-180, 180]) in degrees, for ``...x3x3`` input."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    a, b, c = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler("ZXZ").T
    # scipy returns the middle angle in [0, pi]; ours, elevation - pi/2, lies in [-pi, 0].
    theta = a + np.pi
    elevation = np.pi / 2 - b
    azimuth = -(c + np.pi)
    theta = (theta + np.pi) % (2 * np.pi) - np.pi
    azimuth = np.mod(azimuth, 2 * np.pi)
    out = (np.rad2deg(azimuth), np.rad2deg(elevation), np.rad2deg(theta))
    return tuple(v.reshape(shape) for v in out)  # type: ignore[return-value]


def geodesic(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic distance in radians between ``...x3x3`` rotation arrays."""
    tr = np.einsum("...ij,...ij->...", np.asarray(R1, np.float64), np.asarray(R2, np.float64))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic distance in degrees."""
    return np.rad2deg(geodesic(R1, R2))


def geodesic_torch(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Differentiable geodesic distance (radians) between ``...x3x3`` tensors.

    roma's implementation avoids the infinite gradient of arccos at zero distance.
    """
    import roma  # here, not at the top: importing roma loads torch._dynamo (seconds per stage)

    return roma.rotmat_geodesic_distance(R1, R2)


def sixd_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """6D representation ``...x3x2`` (or flat ``...x6``, column-major pairs) to ``...x3x3``."""
    if x.shape[-1] == 6:
        x = x.reshape(*x.shape[:-1], 2, 3).transpose(-1, -2)
    import roma  # see geodesic_torch

    return roma.special_gramschmidt(x)


def matrix_to_sixd(R: torch.Tensor) -> torch.Tensor:
    """``...x3x3`` rotation to its flat 6D representation ``...x6`` (first column, then second)."""
    return R[..., :, :2].transpose(-1, -2).reshape(*R.shape[:-2], 6)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rotations drawn uniformly on SO(3) (Haar measure), shape ``nx3x3``."""
    return Rotation.random(n, random_state=rng).as_matrix()
