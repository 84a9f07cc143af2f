"""The ObjectNet3D reader, its CAD sources, the camera both ways, and `prepare` on an ObjectNet3D root."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from instance_checks import assert_parallel_reading_is_serial_reading, assert_row_is_the_annotation
from fixtures_objectnet3d import (SIZE, Cell, Fixture, cad_struct_array, make_object,
                                  viewpoint, write_mat73, write_record)
from omegaconf import OmegaConf

from shapepose.compose import compose_params
from shapepose.data.instances import ROTATION_COLUMNS, hold_out_categories
from shapepose.data.meshes import read_cad_models
from shapepose.data.objectnet3d import (DROP_REASONS, load_cad_models, load_instances,
                                        load_instances_with_report, validate_instances)
from shapepose.errors import DataError
from shapepose.geometry.camera import project_3d, project_cv

REPO = Path(__file__).resolve().parents[1]
FULL = dict(focal=1.0, viewport=2000.0)


@pytest.fixture(scope="module")
def table(objectnet3d_fixture: Fixture) -> pd.DataFrame:
    return load_instances(objectnet3d_fixture.root, objectnet3d_fixture.categories)


def _load(fx: Fixture) -> pd.DataFrame:
    return load_instances(fx.root, fx.categories)


def test_rows_carry_the_annotations_with_the_toolbox_fills(table: pd.DataFrame,
                                                           objectnet3d_fixture: Fixture) -> None:
    fx = objectnet3d_fixture
    assert sorted(table["instance_id"]) == sorted(fx.expected)
    offsets = {"aeroplane": 0, "bed": 3, "car": 5}
    for row in table.itertuples():
        exp = fx.expected[row.instance_id]
        assert_row_is_the_annotation(row, exp, offsets)
        assert (row.img_w, row.img_h) == SIZE and row.source == "objectnet3d"
        for name in ("category", "split", "image_path", "azimuth", "elevation", "theta",
                     "distance", "focal", "viewport", "truncated", "occluded", "difficult"):
            assert getattr(row, name) == exp[name], (row.instance_id, name)
        assert (fx.root / row.image_path).is_file()
    assert table["split"].value_counts().to_dict() == {"test": 7, "train": 4}
    keys = list(zip(table["category"].map(offsets), table["image_id"], table["object_index"]))
    assert keys == sorted(keys)


def test_drops_fills_and_skips_are_counted(objectnet3d_fixture: Fixture) -> None:
    fx = objectnet3d_fixture
    table, report = load_instances_with_report(fx.root, fx.categories)
    assert report.drop_totals() == {r: fx.drops.get(r, 0) for r in DROP_REASONS}
    assert dict(report.fills) == fx.fills
    assert report.fills["viewport"] == 3 and report.fills["azimuth"] == 2
    assert (report.other_class, report.images_missing, report.images_not_in_split) == (
        fx.other_class, fx.images_missing, fx.images_not_in_split) == (1, 1, 1)
    assert report.annotation_files == 8
    assert load_instances(fx.root, fx.categories).attrs["report"]["fills"] == fx.fills


def test_rotation_columns_follow_the_pascal3d_convention(table: pd.DataFrame) -> None:
    from scipy.spatial.transform import Rotation

    R = table[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    angles = np.stack([table["theta"], table["elevation"] - 90.0, -table["azimuth"]], axis=1)
    np.testing.assert_allclose(R, Rotation.from_euler("ZXZ", angles, degrees=True).as_matrix(),
                               atol=1e-12)


def _project_3d_msid(X: np.ndarray, a: float, e: float, d: float, f: float, theta: float,
                     principal: np.ndarray, viewport: float) -> np.ndarray:
    """The toolbox's project_3d_msid.m, step by step (its OpenCV-form camera)."""
    a, e, theta = np.deg2rad([a, e, theta])
    C = d * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
    a, e, theta = -a, np.pi / 2 + e, -theta
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    Rz2 = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0],
                    [0, 0, 1]])
    R = Rz2 @ Rx @ Rz
    P = np.diag([viewport * f, viewport * f, 1.0]) @ np.hstack([R, -R @ C[:, None]])
    x = P @ np.vstack([X.T, np.ones(len(X))])
    return (x[:2] / x[2]).T + principal


def test_cad_vertices_project_the_same_both_ways(table: pd.DataFrame,
                                                 objectnet3d_fixture: Fixture) -> None:
    """The table's R and 0-based principal point, through K (R_cv X + t), land where the
    toolbox's project_3d and project_3d_msid put the CAD vertices (in 1-based pixels)."""
    models = {m.shape_id: m for m in load_cad_models(objectnet3d_fixture.root,
                                                     objectnet3d_fixture.categories)}
    for row in table.itertuples():
        R = np.array([getattr(row, c) for c in ROTATION_COLUMNS]).reshape(3, 3)
        X = np.asarray(models[row.shape_id].mesh.vertices)
        ours = project_cv(X, R, row.distance, row.focal, row.viewport, row.px, row.py) + 1.0
        principal = np.array([row.px + 1.0, row.py + 1.0])
        pascal_form = project_3d(X, row.azimuth, row.elevation, row.theta, row.distance,
                                 row.focal, row.viewport, *principal)
        opencv_form = _project_3d_msid(X, row.azimuth, row.elevation, row.distance, row.focal,
                                       row.theta, principal, row.viewport)
        np.testing.assert_allclose(ours, pascal_form, atol=1e-8)
        np.testing.assert_allclose(ours, opencv_form, atol=1e-8)


def test_cad_models_from_off_per_class_mat_and_cads_mat(objectnet3d_fixture: Fixture,
                                                        fresh_objectnet3d: Fixture) -> None:
    models = load_cad_models(objectnet3d_fixture.root, objectnet3d_fixture.categories)
    assert [(m.shape_id, m.category, m.cad_index) for m in models] == [
        (0, "aeroplane", 0), (1, "aeroplane", 1), (2, "aeroplane", 2), (3, "bed", 0),
        (4, "bed", 1), (5, "car", 0), (6, "car", 1)]
    for m in models:  # aeroplane: OFF (6 decimals, keypoint file ignored); car: CAD/mat; bed: cads.mat
        source = objectnet3d_fixture.cad_meshes[m.category][m.cad_index]
        tol = 1e-6 if m.category == "aeroplane" else 0.0
        np.testing.assert_allclose(m.mesh.vertices, source.vertices, atol=tol, rtol=0)
        np.testing.assert_array_equal(m.mesh.faces, source.faces)
    fx = fresh_objectnet3d
    shutil.rmtree(fx.root / "CAD" / "off")
    shutil.rmtree(fx.root / "CAD" / "mat")
    cads = fx.root / "CAD" / "cads.mat"
    from_cads = load_cad_models(fx.root, fx.categories)
    # cads.mat as MATLAB v7.3 (it is large in the release) reads the same
    write_mat73(cads, {"cads": Cell(_struct_list(fx.cad_meshes[c]) for c in ("bed", "car",
                                                                             "aeroplane")),
                       "class_names": Cell(["bed", "car", "aeroplane"])})
    with pytest.raises(NotImplementedError):
        scipy.io.loadmat(cads)
    for a, b in zip(from_cads, load_cad_models(fx.root, fx.categories), strict=True):
        assert (a.category, a.cad_index) == (b.category, b.cad_index)
        np.testing.assert_array_equal(a.mesh.vertices, fx.cad_meshes[a.category][a.cad_index].vertices)
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
        np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    assert len(_load(fx)) == len(fx.expected)


def _struct_list(meshes) -> list[dict]:
    return [{"vertices": np.asarray(m.vertices, np.float64),
             "faces": np.asarray(m.faces, np.float64) + 1.0, "pnames": Cell(["top"])}
            for m in meshes]


def test_a_category_subset_numbers_its_own_shapes(objectnet3d_fixture: Fixture) -> None:
    beds = load_instances(objectnet3d_fixture.root, ["bed"])
    assert set(beds["category"]) == {"bed"} and sorted(beds["shape_id"]) == sorted(beds["cad_index"])
    assert [m.shape_id for m in load_cad_models(objectnet3d_fixture.root, ["bed"])] == [0, 1]
    with pytest.raises(ValueError, match="unknown ObjectNet3D categories"):
        load_instances(objectnet3d_fixture.root, ["person"])


def test_novel_categories_leave_the_training_split_only(table: pd.DataFrame) -> None:
    kept, removed = hold_out_categories(table, ["bed"])
    assert removed == {"bed": 2}
    assert set(kept.loc[kept["category"] == "bed", "split"]) == {"test"}
    assert len(kept) == len(table) - 2
    pd.testing.assert_frame_equal(kept[kept["category"] != "bed"].reset_index(drop=True),
                                  table[table["category"] != "bed"].reset_index(drop=True))


def test_validation_of_the_table(table: pd.DataFrame, objectnet3d_fixture: Fixture) -> None:
    fx = objectnet3d_fixture
    validate_instances(table, fx.cad_counts, fx.categories, fx.root)
    with pytest.raises(DataError, match=r"val\.txt: no test instance of 'bed'"):
        validate_instances(table[~((table["category"] == "bed") & (table["split"] == "test"))],
                           fx.cad_counts, fx.categories, fx.root)


# --- bad input ---------------------------------------------------------------------------------

def _one_line_error(fx: Fixture, pattern: str) -> None:
    with pytest.raises(DataError, match=pattern) as info:
        _load(fx)
    assert "\n" not in str(info.value)


def _rewrite(fx: Fixture, image_id: str, *objects: dict) -> None:
    write_record(fx.root / "Annotations" / f"{image_id}.mat", image_id, list(objects))


def test_truncated_annotation_names_the_file(fresh_objectnet3d: Fixture) -> None:
    path = fresh_objectnet3d.root / "Annotations" / "n0101.mat"
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    _one_line_error(fresh_objectnet3d, r"n0101\.mat: variable 'record': not a readable MATLAB v5 \.mat file, truncated")


def test_nan_viewpoint_names_the_field(fresh_objectnet3d: Fixture) -> None:
    _rewrite(fresh_objectnet3d, "n0103",
             make_object("car", (6, 6, 60, 50), viewpoint(np.nan, 25, -6, 4, 30, 25, **FULL), 1))
    _one_line_error(fresh_objectnet3d, r"n0103\.mat: field 'record\.objects\(1\)\.viewpoint\."
                                       r"azimuth': expected a finite number, got nan")


def test_box_outside_the_image_names_the_field(fresh_objectnet3d: Fixture) -> None:
    _rewrite(fresh_objectnet3d, "n0103",
             make_object("car", (120, 6, 160, 50), viewpoint(150, 25, -6, 4, 30, 25, **FULL), 1))
    _one_line_error(fresh_objectnet3d, r"n0103\.mat: field 'record\.objects\(1\)\.bbox': expected "
                                       r"a box .* inside the 96x72 image")


def test_cad_index_past_the_class_models(fresh_objectnet3d: Fixture) -> None:
    _rewrite(fresh_objectnet3d, "n0103",
             make_object("car", (6, 6, 60, 50), viewpoint(150, 25, -6, 4, 30, 25, **FULL), 3))
    _one_line_error(fresh_objectnet3d, r"n0103\.mat: field 'record\.objects\(1\)\.cad_index': "
                                       r"expected an integer in 1\.\.2 \(the 2 CAD models of 'car'")


@pytest.mark.parametrize("source", ["mat", "cads"])
def test_face_indices_out_of_range(fresh_objectnet3d: Fixture, source: str) -> None:
    fx = fresh_objectnet3d
    structs = cad_struct_array(fx.cad_meshes["car"])
    structs[0, 1]["faces"] = structs[0, 1]["faces"] + 1.0  # indices 2..9 of 8 vertices
    if source == "mat":
        scipy.io.savemat(fx.root / "CAD" / "mat" / "car.mat", {"car": structs})
        pattern = r"CAD/mat/car\.mat: car\(2\): field 'faces' must hold integer vertex indices in 1\.\.8"
    else:
        shutil.rmtree(fx.root / "CAD" / "mat")
        cads = np.empty((1, 1), dtype=object)
        cads[0, 0] = structs
        scipy.io.savemat(fx.root / "CAD" / "cads.mat",
                         {"cads": cads, "class_names": np.array([["car"]], dtype=object)})
        pattern = r"CAD/cads\.mat: car\(2\): field 'faces' must hold integer vertex indices in 1\.\.8"
    with pytest.raises(DataError, match=pattern) as info:
        load_cad_models(fx.root, ["car"])
    assert "\n" not in str(info.value)


def test_missing_root_list_annotation_or_cad(fresh_objectnet3d: Fixture, tmp_path: Path) -> None:
    fx = fresh_objectnet3d
    with pytest.raises(DataError, match="nowhere: ObjectNet3D root not found"):
        load_instances(tmp_path / "nowhere", ["car"])
    (fx.root / "Annotations" / "n0102.mat").unlink()
    _one_line_error(fx, r"n0102\.mat: missing \(image n0102 is listed in .*val\.txt\)")
    (fx.root / "Image_sets" / "val.txt").unlink()
    _one_line_error(fx, r"val\.txt: missing")
    (fx.root / "CAD" / "cads.mat").unlink()
    _one_line_error(fx, r"CAD/off/bed: CAD models of 'bed' missing")


# --- the prepare stage ---------------------------------------------------------------------------

def _run_prepare(project: Path, root: Path, *overrides: str) -> subprocess.CompletedProcess:
    params = compose_params(["profile=smoke", "data=objectnet3d", f"data.root={root}",
                             "data.categories=[aeroplane,bed,car]", *overrides],
                            conf_dir=REPO / "conf")
    OmegaConf.save(OmegaConf.create(params), project / "params.yaml")
    return subprocess.run([sys.executable, str(REPO / "stages" / "prepare.py")], cwd=project,
                          capture_output=True, text=True, timeout=120)


def test_prepare_stage_on_objectnet3d(objectnet3d_fixture: Fixture, tmp_path: Path) -> None:
    fx = objectnet3d_fixture
    done = _run_prepare(tmp_path, fx.root)
    assert done.returncode == 0, done.stderr
    table = pd.read_parquet(tmp_path / "data/prepared/instances.parquet")
    crops = np.load(tmp_path / "data/prepared/crops.npy")
    assert len(table) == len(fx.expected) == 11 and crops.shape == (11, 48, 48, 3)
    assert crops.reshape(11, -1).std(axis=1).min() > 0
    assert [m.category for m in read_cad_models(tmp_path / "data/prepared/cad")] == (
        ["aeroplane"] * 3 + ["bed"] * 2 + ["car"] * 2)
    metrics = json.loads((tmp_path / "metrics/prepare.json").read_text())
    assert metrics["n_shapes"] == 7 and metrics["fills"] == fx.fills
    assert metrics["drops"] == {r: fx.drops.get(r, 0) for r in DROP_REASONS}
    assert metrics["images_missing"] == 1
    assert metrics["instances"]["bed"] == {"train": 2, "test": 2, "test_default": 1}
    assert metrics["novel_categories"]["train_removed"] == 0


def test_prepare_stage_holds_novel_categories_out(objectnet3d_fixture: Fixture,
                                                  tmp_path: Path) -> None:
    done = _run_prepare(tmp_path, objectnet3d_fixture.root, "data.novel_categories=[bed]")
    assert done.returncode == 0, done.stderr
    table = pd.read_parquet(tmp_path / "data/prepared/instances.parquet")
    assert set(table.loc[table["category"] == "bed", "split"]) == {"test"} and len(table) == 9
    metrics = json.loads((tmp_path / "metrics/prepare.json").read_text())
    assert metrics["novel_categories"] == {"categories": ["bed"], "train_removed": 2,
                                           "train_removed_by_category": {"bed": 2}}
    assert metrics["instances"]["bed"] == {"train": 0, "test": 2, "test_default": 1}
    assert len(read_cad_models(tmp_path / "data/prepared/cad")) == 7  # bed models stay retrievable


def test_reading_in_parallel_gives_the_same_table_and_report(objectnet3d_fixture: Fixture, monkeypatch) -> None:
    assert_parallel_reading_is_serial_reading(load_instances_with_report, objectnet3d_fixture.root,
                                              objectnet3d_fixture.categories, monkeypatch)
