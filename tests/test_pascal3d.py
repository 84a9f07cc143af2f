"""The PASCAL3D+ reader and the CAD store, on a fixture written in the release's real format."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from instance_checks import assert_parallel_reading_is_serial_reading, assert_row_is_the_annotation
from fixtures_pascal3d import (PASCAL_SIZE, VOC_MAIN, Fixture, make_object, viewpoint,
                               write_record)
from scipy.spatial.transform import Rotation

from shapepose.data.meshes import read_cad_models, write_cad_models
from shapepose.data.pascal3d import (DROP_REASONS, ROTATION_COLUMNS, load_cad_models,
                                     load_instances, load_instances_with_report,
                                     validate_instances)
from shapepose.errors import DataError

REQUIRED = (["instance_id", "image_path", "category", "source", "split", "cad_index", "shape_id",
             "x1", "y1", "x2", "y2", "img_w", "img_h", "azimuth", "elevation", "theta",
             "distance", "focal", "viewport", "px", "py"] + ROTATION_COLUMNS
            + ["truncated", "occluded", "difficult"])


@pytest.fixture(scope="module")
def table(pascal_fixture: Fixture) -> pd.DataFrame:
    return load_instances(pascal_fixture.root, pascal_fixture.categories)


def test_rows_carry_the_annotations_converted_once(table: pd.DataFrame,
                                                    pascal_fixture: Fixture) -> None:
    assert set(REQUIRED) <= set(table.columns)
    assert sorted(table["instance_id"]) == sorted(pascal_fixture.expected)
    assert table["instance_id"].is_unique
    offsets = {"aeroplane": 0, "car": 3}
    for row in table.itertuples():
        exp = pascal_fixture.expected[row.instance_id]
        assert_row_is_the_annotation(row, exp, offsets)
        assert (row.img_w, row.img_h) == (exp["img_w"], exp["img_h"])
        for name in ("category", "source", "split", "image_path", "azimuth", "elevation",
                     "theta", "distance", "focal", "viewport", "truncated", "occluded",
                     "difficult"):
            assert getattr(row, name) == exp[name], name
        assert (pascal_fixture.root / row.image_path).is_file()
    for flag in ("truncated", "occluded", "difficult"):
        assert table[flag].dtype == bool
    # protocol: VOC val -> test, VOC train and both ImageNet lists -> train
    assert set(table.loc[table["source"] == "imagenet", "split"]) == {"train"}
    assert table["split"].value_counts().to_dict() == {"train": 5, "test": 3}


def test_rotation_columns_follow_the_pascal3d_convention(table: pd.DataFrame) -> None:
    R = table[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    # Independent construction: intrinsic Z-X-Z with angles (theta, elevation - 90, -azimuth)
    # is the product Rz(theta) Rx(elevation - 90) Rz(-azimuth).
    angles = np.stack([table["theta"], table["elevation"] - 90.0, -table["azimuth"]], axis=1)
    expected = Rotation.from_euler("ZXZ", angles, degrees=True).as_matrix()
    np.testing.assert_allclose(R, expected, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_drops_are_counted_by_reason(pascal_fixture: Fixture) -> None:
    table, report = load_instances_with_report(pascal_fixture.root, pascal_fixture.categories)
    expected = {reason: pascal_fixture.drops.get(reason, 0) for reason in DROP_REASONS}
    assert report.drop_totals() == expected
    assert sum(expected.values()) == 5
    assert report.other_class == pascal_fixture.other_class == 5
    assert report.images_not_in_split == pascal_fixture.images_not_in_split == 1
    assert load_instances(pascal_fixture.root, pascal_fixture.categories).attrs["drops"] == expected
    assert report.as_dict()["drops_by_category"]["aeroplane"]["coarse_only"] == 1


def test_row_order_is_sorted_and_deterministic(table: pd.DataFrame,
                                               pascal_fixture: Fixture) -> None:
    again = load_instances(pascal_fixture.root, pascal_fixture.categories)
    pd.testing.assert_frame_equal(table, again)
    keys = list(zip(table["category"].map({"aeroplane": 0, "car": 1}), table["source"],
                    table["image_id"], table["object_index"]))
    assert keys == sorted(keys)


def test_a_category_subset_numbers_its_own_shapes(pascal_fixture: Fixture) -> None:
    cars = load_instances(pascal_fixture.root, ["car"])
    assert set(cars["category"]) == {"car"}
    assert sorted(cars["shape_id"]) == sorted(cars["cad_index"])
    models = load_cad_models(pascal_fixture.root, ["car"])
    assert [m.shape_id for m in models] == [0, 1]


def test_cad_models_from_off_and_from_mat(pascal_fixture: Fixture, fresh_pascal: Fixture) -> None:
    models = load_cad_models(pascal_fixture.root, pascal_fixture.categories)
    assert [(m.shape_id, m.category, m.cad_index) for m in models] == [
        (0, "aeroplane", 0), (1, "aeroplane", 1), (2, "aeroplane", 2), (3, "car", 0),
        (4, "car", 1)]
    for m in models:
        source = pascal_fixture.cad_meshes[m.category][m.cad_index]
        # aeroplane comes from the OFF files (6 decimals), car from the .mat (exact, 1-based faces)
        tol = 1e-6 if m.category == "aeroplane" else 0.0
        np.testing.assert_allclose(m.mesh.vertices, source.vertices, atol=tol, rtol=0)
        np.testing.assert_array_equal(m.mesh.faces, source.faces)
    # without the OFF folder the reader falls back to CAD/{cat}.mat: same models, exact values
    shutil.rmtree(fresh_pascal.root / "CAD" / "aeroplane")
    from_mat = load_cad_models(fresh_pascal.root, ["aeroplane"])
    for m in from_mat:
        np.testing.assert_array_equal(m.mesh.vertices, fresh_pascal.cad_meshes["aeroplane"][
            m.cad_index].vertices)


def test_cad_store_round_trip(pascal_fixture: Fixture, tmp_path: Path) -> None:
    models = load_cad_models(pascal_fixture.root, pascal_fixture.categories)
    write_cad_models(models, tmp_path / "cad")
    index = json.loads((tmp_path / "cad" / "models.json").read_text())
    assert index[4] == {"shape_id": 4, "category": "car", "cad_index": 1,
                        "file": "004_car_02.off", "n_vertices": 8, "n_faces": 12}
    back = read_cad_models(tmp_path / "cad")
    assert [(m.shape_id, m.category, m.cad_index) for m in back] == [
        (m.shape_id, m.category, m.cad_index) for m in models]
    for a, b in zip(models, back):
        np.testing.assert_allclose(b.mesh.vertices, a.mesh.vertices, atol=1e-15, rtol=0)
        np.testing.assert_array_equal(b.mesh.faces, a.mesh.faces)
        assert b.mesh.vertices.dtype == np.float64
    index[1]["n_faces"] = 11
    (tmp_path / "cad" / "models.json").write_text(json.dumps(index))
    with pytest.raises(DataError, match=r"001_aeroplane_02\.off: expected 8 vertices and 11 faces"):
        read_cad_models(tmp_path / "cad")


# --- bad input ---------------------------------------------------------------------------------

def _load(fx: Fixture) -> pd.DataFrame:
    return load_instances(fx.root, fx.categories)


def test_missing_root_or_category_folder(fresh_pascal: Fixture, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="nowhere: PASCAL3D\\+ root not found"):
        load_instances(tmp_path / "nowhere")
    shutil.rmtree(fresh_pascal.root / "Annotations" / "car_pascal")
    with pytest.raises(DataError, match=r"car_pascal: category folder missing"):
        _load(fresh_pascal)


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_damaged_mat_names_the_file(fresh_pascal: Fixture, damage: str) -> None:
    path = fresh_pascal.root / "Annotations" / "aeroplane_pascal" / "2008_000003.mat"
    data = path.read_bytes()
    path.write_bytes(b"not a mat file at all" * 20 if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(DataError,
                       match=r"2008_000003\.mat: variable 'record': not a readable MATLAB v5"):
        _load(fresh_pascal)


def test_record_without_objects(fresh_pascal: Fixture) -> None:
    path = fresh_pascal.root / "Annotations" / "car_pascal" / "2008_000006.mat"
    write_record(path, "2008_000006.jpg", *PASCAL_SIZE, [])
    table, report = load_instances_with_report(fresh_pascal.root, fresh_pascal.categories)
    assert report.images_without_objects == 1
    assert "car_pascal/2008_000006/0" not in set(table["instance_id"])
    scipy.io.savemat(path, {"record": {"filename": "2008_000006.jpg"}})
    with pytest.raises(DataError, match=r"2008_000006\.mat: field 'record\.objects' missing"):
        _load(fresh_pascal)


def test_box_outside_the_image(fresh_pascal: Fixture) -> None:
    path = fresh_pascal.root / "Annotations" / "car_pascal" / "2008_000006.mat"
    view = viewpoint(10, 5, 0, 4, 30, 22)
    write_record(path, "2008_000006.jpg", *PASCAL_SIZE,
                 [make_object("car", (50, 10, 70, 30), view, cad_index=1)])
    table, report = load_instances_with_report(fresh_pascal.root, fresh_pascal.categories)
    row = table.set_index("instance_id").loc["car_pascal/2008_000006/0"]
    assert (row.x1, row.x2) == (49, PASCAL_SIZE[0]) and report.boxes_clipped == 1
    write_record(path, "2008_000006.jpg", *PASCAL_SIZE,
                 [make_object("car", (100, 10, 120, 30), view, cad_index=1)])
    with pytest.raises(DataError, match=r"2008_000006\.mat: field 'record\.objects\(1\)\.bbox'"):
        _load(fresh_pascal)


def test_cad_index_past_the_cad_list(fresh_pascal: Fixture) -> None:
    path = fresh_pascal.root / "Annotations" / "car_pascal" / "2008_000006.mat"
    write_record(path, "2008_000006.jpg", *PASCAL_SIZE,
                 [make_object("car", (4, 6, 58, 44), viewpoint(10, 5, 0, 4, 30, 22), cad_index=3)])
    with pytest.raises(DataError, match=r"2008_000006\.mat: field 'record\.objects\(1\)\.cad_index'"
                                        r": expected an integer in 1\.\.2"):
        _load(fresh_pascal)


def test_listed_image_or_annotation_missing(fresh_pascal: Fixture, tmp_path: Path) -> None:
    (fresh_pascal.root / "Images" / "aeroplane_pascal" / "2008_000001.jpg").unlink()
    with pytest.raises(DataError, match=r"2008_000001\.jpg: image file missing .*aeroplane_val"):
        _load(fresh_pascal)
    sets = fresh_pascal.root / "Image_sets" / "aeroplane_imagenet_val.txt"
    sets.write_text("n02690373_2\nn02690373_9\n")
    shutil.copy(fresh_pascal.root / "Images" / "aeroplane_pascal" / "2008_000002.jpg",
                fresh_pascal.root / "Images" / "aeroplane_pascal" / "2008_000001.jpg")
    with pytest.raises(DataError, match=r"n02690373_9\.mat: missing \(image n02690373_9 is listed"):
        _load(fresh_pascal)


def test_split_lists_required(fresh_pascal: Fixture) -> None:
    main = fresh_pascal.root / VOC_MAIN
    (main / "car_val.txt").unlink()
    assert len(_load(fresh_pascal)) == 8  # falls back to the plain val.txt
    (main / "val.txt").unlink()
    with pytest.raises(DataError, match=r"car_val\.txt: missing"):
        _load(fresh_pascal)


def test_cad_files_required_and_numbered(fresh_pascal: Fixture) -> None:
    (fresh_pascal.root / "CAD" / "aeroplane" / "02.off").unlink()
    with pytest.raises(DataError, match=r"CAD/aeroplane: expected CAD files"):
        _load(fresh_pascal)
    (fresh_pascal.root / "CAD" / "car.mat").unlink()
    with pytest.raises(DataError, match=r"CAD models of 'car' missing"):
        load_cad_models(fresh_pascal.root, ["car"])


def test_validation_of_the_table(table: pd.DataFrame, pascal_fixture: Fixture) -> None:
    validate_instances(table, pascal_fixture.cad_counts, pascal_fixture.categories,
                       pascal_fixture.root)
    with pytest.raises(DataError, match=r"car_pascal: field 'objects': no test instance of 'car'"):
        validate_instances(table[~((table["category"] == "car") & (table["split"] == "test"))],
                           pascal_fixture.cad_counts, pascal_fixture.categories,
                           pascal_fixture.root)
    with pytest.raises(DataError, match=r"n02690373_1\.mat: field 'record\.objects\(1\)\.cad_index'"):
        validate_instances(table, {"aeroplane": 2, "car": 2}, pascal_fixture.categories,
                           pascal_fixture.root)


def test_reading_in_parallel_gives_the_same_table_and_report(pascal_fixture: Fixture, monkeypatch) -> None:
    assert_parallel_reading_is_serial_reading(load_instances_with_report, pascal_fixture.root,
                                              pascal_fixture.categories, monkeypatch)
