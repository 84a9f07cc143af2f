"""The crop cache and the `prepare` stage (run as DVC runs it, in a scratch project directory)."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pandas as pd
import pytest
from fixtures_pascal3d import (PASCAL_SIZE, Fixture, cad_meshes, make_object, viewpoint,
                               write_cad_mat, write_off, write_record)
from omegaconf import OmegaConf

from shapepose.compose import compose_params
from shapepose.data.crops import boxes_in_crop, build_crop_cache, crop_square, square_boxes
from shapepose.data.meshes import read_cad_models
from shapepose.errors import DataError

REPO = Path(__file__).resolve().parents[1]


def _ramp(width: int, height: int) -> np.ndarray:
    """float32 image whose channels are x, y and x + 2y: bilinear sampling and block means of a
    linear function are exact, so crops can be compared with the mapping itself."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.stack([x, y, x + 2 * y], axis=-1)


def _mapped(box: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Image points of the cache pixel centres (the documented mapping)."""
    cx, cy, side = box
    u = np.arange(size)
    return cx - side / 2 + (u + 0.5) * side / size, cy - side / 2 + (u + 0.5) * side / size


def test_square_boxes() -> None:
    df = pd.DataFrame({"x1": [10.0, 0.0], "y1": [20.0, 5.0], "x2": [30.0, 8.0], "y2": [60.0, 7.0]})
    np.testing.assert_allclose(square_boxes(df, 0.25), [[20, 40, 60], [4, 6, 12]])


@pytest.mark.parametrize("box", [(40.3, 30.7, 17.0), (50.0, 42.5, 61.3), (61.2, 40.1, 90.0)])
def test_crop_follows_the_documented_mapping(box: tuple[float, float, float]) -> None:
    image, size = _ramp(120, 90), 24          # sides 17 (upsampling) to 90 (k = 4 block means)
    crop = crop_square(image, np.array(box), size)
    xs, ys = _mapped(np.array(box), size)
    half = box[2] / size / 2  # a cache pixel averages the image over its cell
    inside = (((xs - half >= 0) & (xs + half <= 119))[None, :]
              & ((ys - half >= 0) & (ys + half <= 89))[:, None])
    assert inside.mean() > 0.5
    np.testing.assert_allclose(crop[..., 0][inside], np.broadcast_to(xs, crop.shape[:2])[inside],
                               atol=1e-3)
    np.testing.assert_allclose(crop[..., 1][inside],
                               np.broadcast_to(ys[:, None], crop.shape[:2])[inside], atol=1e-3)


def test_outside_the_image_is_black() -> None:
    image = np.full((40, 50, 3), 200, np.uint8)
    crop = crop_square(image, np.array([2.0, 35.0, 20.0]), 20)  # half of it beyond the left edge
    xs, ys = _mapped(np.array([2.0, 35.0, 20.0]), 20)
    assert (crop[:, xs < -1] == 0).all() and (crop[ys > 40] == 0).all()
    assert (crop[np.ix_(ys < 38, xs > 1)] == 200).all()


def test_shrinking_averages_instead_of_aliasing() -> None:
    checker = ((np.indices((256, 256)).sum(axis=0) % 2) * 255).astype(np.uint8)[..., None]
    crop = crop_square(np.repeat(checker, 3, axis=2), np.array([128.0, 128.0, 200.0]), 25)
    assert abs(crop.mean() - 127.5) < 3 and crop.std() < 6


def test_boxes_in_crop_resample_the_cache_like_the_image() -> None:
    image, size = _ramp(160, 120), 40
    cache_box = np.array([[70.0, 55.0, 100.0]])
    cache = crop_square(image, cache_box[0], size)
    jittered = np.array([[72.5, 53.0, 80.0]])
    direct = crop_square(image, jittered[0], 20)
    from_cache = crop_square(cache, boxes_in_crop(jittered, cache_box, size)[0], 20)
    np.testing.assert_allclose(from_cache, direct, atol=1e-3)


def test_build_crop_cache(tmp_path: Path) -> None:
    ramp = np.clip(_ramp(100, 80), 0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), ramp[..., ::-1])
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((30, 40, 3), np.uint8))
    df = pd.DataFrame({"image_path": ["a.png", "b.png", "a.png"], "img_w": [100, 40, 100],
                       "img_h": [80, 30, 80], "x1": [10.0, 0.0, 50.0], "y1": [10.0, 0.0, 30.0],
                       "x2": [40.0, 40.0, 90.0], "y2": [30.0, 30.0, 70.0]})
    crops, boxes = build_crop_cache(tmp_path, df, 16, 0.1)
    assert crops.shape == (3, 16, 16, 3) and crops.dtype == np.uint8
    np.testing.assert_allclose(boxes, square_boxes(df, 0.1))
    for row in (0, 2):  # rows keep table order; both come from one decoded image
        xs, ys = _mapped(boxes[row], 16)
        np.testing.assert_allclose(crops[row, :, :, 0], np.broadcast_to(xs, (16, 16)), atol=1)
        np.testing.assert_allclose(crops[row, :, :, 1], np.broadcast_to(ys[:, None], (16, 16)),
                                   atol=1)
    assert (crops[1] == 0).all()
    threaded, threaded_boxes = build_crop_cache(tmp_path, df, 16, 0.1, workers=2)
    assert np.array_equal(threaded, crops) and np.array_equal(threaded_boxes, boxes)
    with pytest.raises(DataError, match=r"b\.png: decoded size 40x30 differs"):
        build_crop_cache(tmp_path, df.assign(img_w=[100, 41, 100]), 16, 0.1)
    with pytest.raises(DataError, match=r"b\.png: decoded size 40x30 differs"):
        build_crop_cache(tmp_path, df.assign(img_w=[100, 41, 100]), 16, 0.1, workers=2)
    (tmp_path / "a.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(DataError, match=r"a\.png: cannot decode"):
        build_crop_cache(tmp_path, df, 16, 0.1)


# --- the stage ---------------------------------------------------------------------------------

OUTPUTS = ("data/prepared/instances.parquet", "data/prepared/crops.npy", "data/prepared/cad",
           "metrics/prepare.json")


def _write_params(project: Path, root: Path) -> None:
    params = compose_params(["profile=smoke", "data=pascal3d", f"data.root={root}",
                             "data.categories=[aeroplane,car]"], conf_dir=REPO / "conf")
    OmegaConf.save(OmegaConf.create(params), project / "params.yaml")


def _run_stage(project: Path, root: Path) -> subprocess.CompletedProcess:
    _write_params(project, root)
    return subprocess.run([sys.executable, str(REPO / "stages" / "prepare.py")], cwd=project,
                          capture_output=True, text=True, timeout=120)


def test_prepare_stage_writes_every_output(fresh_pascal: Fixture, tmp_path: Path) -> None:
    project = tmp_path / "project"
    project.mkdir()
    done = _run_stage(project, fresh_pascal.root)
    assert done.returncode == 0, done.stderr
    table = pd.read_parquet(project / OUTPUTS[0])
    crops = np.load(project / OUTPUTS[1])
    assert len(table) == 8 and crops.shape == (8, 48, 48, 3) and crops.dtype == np.uint8
    assert {"crop_cx", "crop_cy", "crop_side", "shape_id", "r22"} <= set(table.columns)
    np.testing.assert_allclose(table["crop_side"],
                               np.maximum(table.x2 - table.x1, table.y2 - table.y1) * 1.3)
    assert crops.reshape(8, -1).std(axis=1).min() > 0  # real image content in every crop
    models = read_cad_models(project / OUTPUTS[2])
    assert [m.shape_id for m in models] == list(range(5))
    metrics = json.loads((project / OUTPUTS[3]).read_text())
    assert metrics["n_shapes"] == 5 and metrics["n_instances"] == 8
    assert metrics["instances"]["aeroplane"] == {"train": 4, "test": 2, "test_default": 1}
    assert metrics["instances"]["car"] == {"train": 1, "test": 1, "test_default": 0}
    assert metrics["drops"]["coarse_only"] == 1 and metrics["drops"]["zero_angles"] == 1
    leftovers = [p.name for d in ("data/prepared", "metrics") for p in (project / d).iterdir()
                 if p.name.startswith(".")]
    assert leftovers == []


def test_prepare_stage_fails_cleanly(fresh_pascal: Fixture, tmp_path: Path) -> None:
    project = tmp_path / "project"
    project.mkdir()
    bad = fresh_pascal.root / "Annotations" / "car_pascal" / "2008_000006.mat"
    bad.write_bytes(bad.read_bytes()[:200])
    failed = _run_stage(project, fresh_pascal.root)
    assert failed.returncode == 2
    lines = failed.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and "2008_000006.mat" in lines[-1]
    assert "Traceback" not in failed.stderr
    assert not (project / "data").exists() and not (project / "metrics").exists()
    missing = _run_stage(project, fresh_pascal.root.parent / "absent")
    assert missing.returncode == 2 and "data.root" in missing.stderr


# --- bad input: one line naming the file and the field, exit status 2, nothing written -----------

CAR_RECORD = Path("Annotations/car_pascal/2008_000006.mat")


def _car_object(root: Path, **changes) -> None:
    """Rewrite the one car of CAR_RECORD with some of its fields changed."""
    view = viewpoint(10, 5, 0, 4, 30, 22)
    view.update(changes.pop("view", {}))
    fields = {"bbox": (4, 6, 58, 44), "cad_index": 1, **changes}
    write_record(root / CAR_RECORD, "2008_000006.jpg", *PASCAL_SIZE,
                 [make_object("car", fields["bbox"], view, cad_index=fields["cad_index"])])


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:200])


def _off_face_out_of_range(root: Path) -> None:
    mesh = cad_meshes(3, seed=1)[0]
    bad = SimpleNamespace(vertices=mesh.vertices, faces=np.vstack([mesh.faces, [[0, 1, 99]]]))
    write_off(root / "CAD/aeroplane/01.off", bad)


def _mat_face_out_of_range(root: Path) -> None:
    meshes = [SimpleNamespace(vertices=m.vertices, faces=m.faces) for m in cad_meshes(2, seed=2)]
    meshes[1].faces = np.vstack([meshes[1].faces, [[0, 1, len(meshes[1].vertices)]]])
    write_cad_mat(root / "CAD/car.mat", "car", meshes)


BAD_INPUTS: dict[str, tuple[Callable[[Path], None], tuple[str, ...]]] = {
    "truncated .mat": (lambda root: _truncate(root / CAR_RECORD),
                       ("2008_000006.mat", "variable 'record'", "truncated")),
    "viewpoint holds NaN": (lambda root: _car_object(root, view={"azimuth": float("nan")}),
                            ("2008_000006.mat", "'record.objects(1).viewpoint.azimuth'", "nan")),
    "image listed but missing": (
        lambda root: (root / "Images/aeroplane_pascal/2008_000001.jpg").unlink(),
        ("2008_000001.jpg", "aeroplane_val.txt", "'record.filename'")),
    "box outside its image": (lambda root: _car_object(root, bbox=(100, 10, 120, 30)),
                              ("2008_000006.mat", "'record.objects(1).bbox'", "64x48 image")),
    "cad_index beyond the CAD models": (lambda root: _car_object(root, cad_index=3),
                                        ("2008_000006.mat", "'record.objects(1).cad_index'",
                                         "1..2")),
    "OFF face index out of range": (_off_face_out_of_range,
                                    ("CAD/aeroplane/01.off", "field 'faces'")),
    "MAT face index out of range": (_mat_face_out_of_range,
                                    ("CAD/car.mat", "car(2)", "field 'faces'", "1-based")),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_stops_prepare_with_one_line(case: str, fresh_pascal: Fixture, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture) -> None:
    damage, needles = BAD_INPUTS[case]
    damage(fresh_pascal.root)
    project = tmp_path / "project"
    project.mkdir()
    _write_params(project, fresh_pascal.root)
    monkeypatch.chdir(project)
    with pytest.raises(SystemExit) as stopped:
        runpy.run_path(str(REPO / "stages" / "prepare.py"), run_name="__main__")
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert stopped.value.code == 2 and len(errors) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    assert sorted(p.name for p in project.iterdir()) == ["params.yaml"]   # nothing written
