"""The PASCAL3D+ camera convention, checked on the reader's table and against the toolbox steps."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from fixtures_pascal3d import Fixture

from shapepose.data.pascal3d import ROTATION_COLUMNS, load_cad_models, load_instances
from shapepose.geometry.camera import project_3d, project_cv
from shapepose.geometry.rotations import euler_to_matrix


@pytest.fixture(scope="module")
def table(pascal_fixture: Fixture) -> pd.DataFrame:
    return load_instances(pascal_fixture.root, pascal_fixture.categories)


def _toolbox(X: np.ndarray, row) -> np.ndarray:
    return project_3d(X, row.azimuth, row.elevation, row.theta, row.distance, row.focal,
                      row.viewport, row.px, row.py)


def _opencv(X: np.ndarray, R: np.ndarray, row) -> np.ndarray:
    return project_cv(X, R, row.distance, row.focal, row.viewport, row.px, row.py)


def test_table_rotation_projects_like_the_toolbox(table: pd.DataFrame,
                                                  pascal_fixture: Fixture) -> None:
    models = {m.shape_id: m for m in load_cad_models(pascal_fixture.root,
                                                     pascal_fixture.categories)}
    for row in table.itertuples():
        R = np.array([getattr(row, c) for c in ROTATION_COLUMNS]).reshape(3, 3)
        X = np.asarray(models[row.shape_id].mesh.vertices)
        np.testing.assert_allclose(_opencv(X, R, row), _toolbox(X, row), atol=1e-8)
        # the CAD origin lands on the (0-based) principal point
        np.testing.assert_allclose(_opencv(np.zeros((1, 3)), R, row), [[row.px, row.py]],
                                   atol=1e-9)


def test_random_poses_agree() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.5, 0.5, size=(50, 3))
    for _ in range(200):
        a, e, t = rng.uniform(0, 360), rng.uniform(-90, 90), rng.uniform(-180, 180)
        d, px, py = rng.uniform(2, 40), rng.uniform(0, 500), rng.uniform(0, 400)
        row = pd.Series(dict(azimuth=a, elevation=e, theta=t, distance=d, focal=1.0,
                             viewport=3000.0, px=px, py=py))
        np.testing.assert_allclose(_opencv(X, euler_to_matrix(a, e, t), row), _toolbox(X, row),
                                   atol=1e-6)


def _pixel(point, azimuth, elevation, theta, distance=5.0):
    row = pd.Series(dict(azimuth=azimuth, elevation=elevation, theta=theta, distance=distance,
                         focal=1.0, viewport=3000.0, px=100.0, py=80.0))
    return _opencv(np.array([point], float), euler_to_matrix(azimuth, elevation, theta), row)[0]


def test_model_frame_orientation() -> None:
    # azimuth 0, elevation 0: camera on the -y axis, z up, +x to the right of the image
    assert _pixel((0.1, 0, 0), 0, 0, 0)[0] > 100 and _pixel((0, 0, 0.1), 0, 0, 0)[1] < 80
    # azimuth 90 (counter-clockwise seen from above): camera on +x, so +y is to the right
    assert _pixel((0, 0.1, 0), 90, 0, 0)[0] > 100
    # elevation 90: camera above, looking down; +y is up in the image
    assert _pixel((0, 0.1, 0), 0, 90, 0)[1] < 80
    # theta 90: the image turns so that +x (right at theta 0) points up
    u, v = _pixel((0.1, 0, 0), 0, 0, 90)
    assert abs(u - 100) < 1e-9 and v < 80
    # the point nearer the camera (-y) projects larger than the same offset farther away
    near = _pixel((0.1, -1.0, 0), 0, 0, 0)[0] - 100
    far = _pixel((0.1, 1.0, 0), 0, 0, 0)[0] - 100
    assert near > far > 0


def test_horizontal_flip_rule() -> None:
    """Mirroring the image (u -> c - u) = mirroring the model (x -> -x) under azimuth -> 360 - a,
    theta -> -theta, px -> c - px, elevation kept (specs/pascal3d.md §4)."""
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.5, 0.5, size=(20, 3))
    mirrored = X * np.array([-1.0, 1.0, 1.0])
    c = 319.0
    for a, e, t in rng.uniform([0, -80, -180], [360, 80, 180], size=(20, 3)):
        row = pd.Series(dict(azimuth=a, elevation=e, theta=t, distance=6.0, focal=1.0,
                             viewport=3000.0, px=140.0, py=90.0))
        flipped = row.copy()
        flipped["azimuth"], flipped["theta"], flipped["px"] = (360 - a) % 360, -t, c - 140.0
        uv = _toolbox(X, row)
        uv_flip = _toolbox(mirrored, flipped)
        np.testing.assert_allclose(uv_flip[:, 0], c - uv[:, 0], atol=1e-8)
        np.testing.assert_allclose(uv_flip[:, 1], uv[:, 1], atol=1e-8)


def test_zero_distance_has_no_projection() -> None:
    assert np.isnan(project_3d(np.zeros((2, 3)), 10, 10, 0, 0.0, 1, 3000, 5, 5)).all()
