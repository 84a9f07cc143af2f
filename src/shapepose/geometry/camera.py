"""The PASCAL3D+ camera: projection of CAD points and the up-to-scale crop translation.

Pixel coordinates here are 0-based (the centre of the top-left pixel is (0, 0)); the annotation's
``px, py`` are MATLAB 1-based and are converted by the reader, once.
"""

from __future__ import annotations

import numpy as np

from shapepose.geometry.rotations import euler_to_matrix, matmul, rot_x, rot_z

CV_FROM_PASCAL = np.diag([1.0, -1.0, -1.0])


def intrinsics(focal: float, viewport: float, px: float, py: float) -> np.ndarray:
    """K = [[M f, 0, px], [0, M f, py], [0, 0, 1]]."""
    m = viewport * focal
    return np.array([[m, 0.0, px], [0.0, m, py], [0.0, 0.0, 1.0]])


def extrinsics_cv(R: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV-style (R_cv, t_cv) from the PASCAL3D+ rotation: R_cv = diag(1,-1,-1) R, t = (0,0,d)."""
    return matmul(CV_FROM_PASCAL, R), np.array([0.0, 0.0, float(distance)])


def project_cv(X: np.ndarray, R: np.ndarray, distance: float, focal: float, viewport: float,
               px: float, py: float) -> np.ndarray:
    """Project ``Nx3`` CAD points to ``Nx2`` pixels with K (R_cv X + t_cv) (the same bits on every
    CPU: :func:`~shapepose.geometry.rotations.matmul`)."""
    R_cv, t_cv = extrinsics_cv(R, distance)
    cam = matmul(X, R_cv.T) + t_cv
    uvw = matmul(cam, intrinsics(focal, viewport, px, py).T)
    return uvw[:, :2] / uvw[:, 2:3]


def project_3d(X: np.ndarray, azimuth: float, elevation: float, theta: float, distance: float,
               focal: float, viewport: float, px: float, py: float) -> np.ndarray:
    """The dataset toolbox's ``project_3d`` steps (angles in degrees), ``Nx3`` -> ``Nx2``.

    Kept as an independent implementation of the convention: tests check it against
    :func:`project_cv`. Returns NaN for every point when ``distance == 0`` (no projection).
    """
    X = np.asarray(X, np.float64)
    if distance == 0:
        return np.full((len(X), 2), np.nan)
    a, e, t = np.deg2rad([azimuth, elevation, theta])
    C = distance * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
    q = (rot_x(e - np.pi / 2) @ rot_z(-a) @ (X - C).T).T
    m = viewport * focal
    u0 = m * q[:, 0] / -q[:, 2]
    v0 = m * q[:, 1] / -q[:, 2]
    x = px + (np.cos(t) * u0 - np.sin(t) * v0)
    y = py - (np.sin(t) * u0 + np.cos(t) * v0)
    return np.stack([x, y], axis=1)


def crop_translation(px: np.ndarray, py: np.ndarray, distance: np.ndarray, x1: np.ndarray,
                     y1: np.ndarray, w: np.ndarray, h: np.ndarray,
                     focal_length_px: np.ndarray) -> np.ndarray:
    """Up-to-scale translation relative to a crop box (x1, y1, w, h), shape ``...x3``.

    t = ((px - x1) / w, (py - y1) / h, d * max(w, h) / (M f)): the origin's position in the crop in
    crop units, and the depth in units of the crop's size (invariant to image scaling).
    """
    s = np.maximum(w, h)
    return np.stack([(px - x1) / w, (py - y1) / h, distance * s / focal_length_px], axis=-1)


def translation_to_camera(t: np.ndarray, x1: np.ndarray, y1: np.ndarray, w: np.ndarray,
                          h: np.ndarray, focal_length_px: np.ndarray) -> tuple[np.ndarray, ...]:
    """Inverse of :func:`crop_translation`: (px, py, distance) from a crop translation."""
    t = np.asarray(t, np.float64)
    s = np.maximum(w, h)
    return t[..., 0] * w + x1, t[..., 1] * h + y1, t[..., 2] * focal_length_px / s


__all__ = ["intrinsics", "extrinsics_cv", "project_cv", "project_3d", "crop_translation",
           "translation_to_camera", "euler_to_matrix"]
