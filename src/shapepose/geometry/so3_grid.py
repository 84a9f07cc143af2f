"""Discretisations of SO(3) into rotation bins, and how well they cover it.

Two constructions (see ``specs/so3_bins.md``):

- ``"hopf"``: Yershova et al.'s grid on the Hopf fibration, the paper's choice. HEALPix pixel centres on
  S^2 (nested numbering) times equally spaced points on the S^1 fibre. For N <= 72 the result is the
  prefix of length N of the authors' incremental sequence of the 72 base points (so 8 bins are a
  prefix of 32, of 72); for larger N a whole level, N = 72 * 8^l (576, 4608, ...), ordered pixel-major
  in nested pixel order with the fibre angle ascending.
- ``"super_fibonacci"``: Alexa's super-Fibonacci spiral (CVPR 2022), any N, not nested.

N = 1 is the identity for both (one bin: direct regression). Quaternions are unit ``(w, x, y, z)``;
a quaternion and its negative are the same rotation.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from shapepose.atomic import atomic_path
from shapepose.errors import DataError
from shapepose.geometry.rotations import random_rotations

METHODS = ("hopf", "super_fibonacci")

# The authors' incremental order of the 72 base points: HEALPix (N_side = 1, nested) pixels, and
# within each pixel the fibre indices k of psi = (2k + 1) * pi / 6.
HOPF_BASE_PIXELS = (6, 4, 1, 11, 9, 3, 5, 7, 10, 0, 2, 8)
HOPF_BASE_PSI = (0, 3, 1, 4, 2, 5)
HOPF_BASE_SIZE = 72

# The real root of psi^4 = psi + 4 (Alexa 2022, Eq. 6).
SUPER_FIBONACCI_PSI = 1.533751168755204288118041

# Face numbering of the HEALPix base resolution: ring of the face's southern corner (in units of
# N_side) and its longitude index (in units of pi / 4).
_FACE_RING = np.array([2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4])
_FACE_LON = np.array([1, 3, 5, 7, 0, 2, 4, 6, 1, 3, 5, 7])


def _compress_bits(v: np.ndarray) -> np.ndarray:
    """Every other bit of ``v`` (bits 0, 2, 4, ...) packed together: undoes the Morton interleave."""
    out = np.zeros_like(v)
    bit = 0
    while np.any(v >> (2 * bit)):
        out |= ((v >> (2 * bit)) & 1) << bit
        bit += 1
    return out


def healpix_pix2ang_nested(nside: int, ipix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres of HEALPix pixels in the nested scheme: ``(theta, phi)`` in radians, theta the
    colatitude in [0, pi] and phi the longitude in [0, 2 pi). Same as ``healpy.pix2ang(nside, ipix,
    nest=True)`` (Gorski et al. 2005); ``nside`` must be a power of two."""
    if nside < 1 or nside & (nside - 1):
        raise ValueError(f"HEALPix nside must be a power of two, got {nside}")
    ipix = np.asarray(ipix, dtype=np.int64)
    npface = nside * nside
    if ipix.size and (ipix.min() < 0 or ipix.max() >= 12 * npface):
        raise ValueError(f"HEALPix pixel indices must lie in [0, {12 * npface}) for nside {nside}")
    face, p = np.divmod(ipix, npface)
    ix, iy = _compress_bits(p), _compress_bits(p >> 1)
    jr = _FACE_RING[face] * nside - ix - iy - 1  # ring index, 1 (north) .. 4 nside - 1 (south)
    north, south = jr < nside, jr > 3 * nside
    nr = np.where(north, jr, np.where(south, 4 * nside - jr, nside))
    cap_z = 1.0 - nr.astype(np.float64) ** 2 / (3.0 * npface)
    z = np.where(north, cap_z, np.where(south, -cap_z, (2 * nside - jr) * 2.0 / (3.0 * nside)))
    kshift = np.where(north | south, 0, (jr - nside) & 1)
    jp = (_FACE_LON[face] * nr + ix - iy + 1 + kshift) // 2
    jp = np.where(jp > 4 * nside, jp - 4 * nside, np.where(jp < 1, jp + 4 * nside, jp))
    phi = (jp - (kshift + 1) * 0.5) * (np.pi / 2.0 / nr)
    return np.arccos(np.clip(z, -1.0, 1.0)), phi


def hopf_to_quaternion(theta: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Hopf coordinates (theta, phi on S^2; psi on the S^1 fibre) to unit quaternions ``(..., 4)``."""
    theta, phi, psi = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (theta, phi, psi)))
    c, s = np.cos(theta / 2), np.sin(theta / 2)
    return np.stack([c * np.cos(psi / 2), c * np.sin(psi / 2),
                     s * np.cos(phi + psi / 2), s * np.sin(phi + psi / 2)], axis=-1)


def _hopf_level(level: int, pixels: Sequence[int], psi_index: Sequence[int]) -> np.ndarray:
    """Quaternions ``(len(pixels) * len(psi_index), 4)`` of the level-``level`` Hopf grid, pixel-major:
    HEALPix pixels (N_side = 2^l, nested) times fibre angles psi = (2k + 1) pi / (6 * 2^l)."""
    theta, phi = healpix_pix2ang_nested(2**level, np.asarray(pixels))
    psi = (2 * np.asarray(psi_index, dtype=np.float64) + 1) * np.pi / (6 * 2**level)
    return hopf_to_quaternion(theta[:, None], phi[:, None], psi[None, :]).reshape(-1, 4)


def _supported_text(method: str) -> str:
    if method == "hopf":
        return "1 to 72 (a prefix of the base grid) or 72 * 8^l for l >= 1 (576, 4608, 36864, ...)"
    return "any N >= 1"


def _hopf_level_of(n: int) -> int | None:
    """The level l with n = 72 * 8^l (l >= 1), or None."""
    level, size = 1, HOPF_BASE_SIZE * 8
    while size < n:
        level, size = level + 1, size * 8
    return level if size == n else None


def is_supported(n: int, method: str = "hopf") -> bool:
    """Whether :func:`rotation_bins` can build ``n`` bins with ``method``."""
    if method not in METHODS or n < 1:
        return False
    return method == "super_fibonacci" or n <= HOPF_BASE_SIZE or _hopf_level_of(n) is not None


def bin_quaternions(n: int, method: str = "hopf") -> np.ndarray:
    """The ``n`` bin rotations as unit quaternions ``(n, 4)``, ``(w, x, y, z)``, float64.

    Raises ValueError for an unknown method or a count the method does not offer; the message names
    the supported values.
    """
    if method not in METHODS:
        raise ValueError(f"unknown rotation bin method {method!r}: expected one of {METHODS}")
    if not isinstance(n, (int, np.integer)) or not is_supported(int(n), method):
        raise ValueError(f"{method} rotation bins: unsupported count {n!r}; supported: "
                         f"{_supported_text(method)}")
    n = int(n)
    if n == 1:
        return np.array([[1.0, 0.0, 0.0, 0.0]])
    if method == "super_fibonacci":
        s = np.arange(n, dtype=np.float64) + 0.5
        r, big_r = np.sqrt(s / n), np.sqrt(1.0 - s / n)
        alpha, beta = 2.0 * np.pi * s / np.sqrt(2.0), 2.0 * np.pi * s / SUPER_FIBONACCI_PSI
        return np.stack([r * np.sin(alpha), r * np.cos(alpha),
                         big_r * np.sin(beta), big_r * np.cos(beta)], axis=-1)
    if n <= HOPF_BASE_SIZE:
        return _hopf_level(0, HOPF_BASE_PIXELS, HOPF_BASE_PSI)[:n]
    level = _hopf_level_of(n)
    assert level is not None
    return _hopf_level(level, range(12 * 4**level), range(6 * 2**level))


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in ``(w, x, y, z)`` order to rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    R = Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix()
    return R.reshape(*q.shape[:-1], 3, 3)


def rotation_bins(n: int, method: str = "hopf") -> np.ndarray:
    """The ``n`` bin rotations as matrices ``(n, 3, 3)``, float64, det +1 (see :func:`bin_quaternions`)."""
    return quaternions_to_matrices(bin_quaternions(n, method))


def _nearest(queries: Rotation, bins: Rotation, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distance (radians) and index of the k nearest bins of each query, nearest first.

    Nearest in quaternion chordal distance over {q, -q} is nearest in geodesic distance, so a k-d tree
    in R^4 over both signs finds them; the distance itself is scipy's exact relative-rotation angle.
    """
    qb = bins.as_quat()
    tree = cKDTree(np.concatenate([qb, -qb]))
    _, idx = tree.query(queries.as_quat(), k=k)
    idx = np.asarray(idx).reshape(len(queries), k) % len(bins)
    dist = np.stack([(bins[idx[:, j]].inv() * queries).magnitude() for j in range(k)], axis=1)
    return dist, idx


def nearest_neighbour_spacing(bins: np.ndarray) -> np.ndarray:
    """For each bin ``(n, 3, 3)``, the geodesic distance in radians to its nearest other bin ``(n,)``;
    empty for a single bin."""
    bins = np.asarray(bins, dtype=np.float64)
    if len(bins) < 2:
        return np.zeros(0)
    rot = Rotation.from_matrix(bins)
    dist, idx = _nearest(rot, rot, k=2)
    # The nearest point found is the bin itself (distance 0) unless two bins coincide.
    self_first = idx[:, 0] == np.arange(len(bins))
    return np.where(self_first, dist[:, 1], dist[:, 0])


def spacing_stats(bins: np.ndarray, n_random: int = 20000, seed: int = 0) -> dict:
    """How a bin set ``(n, 3, 3)`` covers SO(3), in degrees.

    ``nn_spacing_deg``: min / mean / max over bins of the distance to the nearest other bin (None for
    a single bin); ``random_to_nearest_deg``: mean / max over ``n_random`` uniform rotations (seeded)
    of the distance to the nearest bin.
    """
    bins = np.asarray(bins, dtype=np.float64)
    if bins.ndim != 3 or bins.shape[1:] != (3, 3) or len(bins) == 0:
        raise ValueError(f"rotation bins must have shape (n, 3, 3) with n >= 1, got {bins.shape}")
    nn = np.rad2deg(nearest_neighbour_spacing(bins))
    queries = Rotation.from_matrix(random_rotations(n_random, np.random.default_rng(seed)))
    to_nearest = np.rad2deg(_nearest(queries, Rotation.from_matrix(bins), k=1)[0][:, 0])
    nn_stats = ({"min": float(nn.min()), "mean": float(nn.mean()), "max": float(nn.max())}
                if nn.size else {"min": None, "mean": None, "max": None})
    return {"n": int(len(bins)), "nn_spacing_deg": nn_stats,
            "random_to_nearest_deg": {"mean": float(to_nearest.mean()), "max": float(to_nearest.max())}}


def bins_file(directory: str | Path, n: int) -> Path:
    """Where the ``rotation_bins@N`` stage keeps the N bins: ``<directory>/so3_<N>.npy``."""
    return Path(directory) / f"so3_{n}.npy"


def write_bins(directory: str | Path, bins: np.ndarray) -> Path:
    """Write bins ``(N, 3, 3)`` float64 to :func:`bins_file`, atomically; returns the path."""
    path = bins_file(directory, len(bins))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, np.asarray(bins, dtype=np.float64))
    return path


def read_bins(directory: str | Path, n: int) -> np.ndarray:
    """The N bins written by :func:`write_bins`, checked to be ``(N, 3, 3)`` rotations."""
    path = bins_file(directory, n)
    if not path.is_file():
        raise DataError(f"{path}: missing (run the rotation_bins@{n} stage; every bin count a "
                        "network uses must be listed in bins.sizes)")
    try:
        bins = np.load(path)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable .npy file ({exc})") from None
    if bins.ndim != 3 or bins.shape != (n, 3, 3):
        raise DataError(f"{path}: shape {bins.shape}; expected ({n}, 3, 3) rotations")
    if not np.allclose(bins @ bins.transpose(0, 2, 1), np.eye(3), atol=1e-6):
        raise DataError(f"{path}: expected rotation matrices (R R^T = I)")
    return bins
