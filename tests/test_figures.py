"""The report figures: data readers, selections, determinism, overlays, and the whole report stage."""

from __future__ import annotations

import dataclasses
import json
import runpy
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import trimesh

from shapepose.compose import compose_params
from shapepose.data.meshes import CadModel, write_cad_models
from shapepose.errors import DataError
from shapepose.geometry.rotations import euler_to_matrix
from shapepose.reporting.tables import TABLE_NAMES
from shapepose.reporting.figures import (DPI, FIGURE_NAMES, category_color, crop_window,
                                         error_cdf_figure,
                                         overlay_panels, pca_2d, pick_pose_failures,
                                         pick_qualitative, pick_retrieval_failures,
                                         read_dvclive_logs, read_predictions, save_figure,
                                         training_curves_figure)
from test_tables import VARIANTS, write_metrics

REPO = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 160, 120


def predictions_frame() -> pd.DataFrame:
    """Hand-made predictions of 6 instances over 3 categories (no rendering needed)."""
    rows = []
    for i, (cat, err, correct, default, trunc) in enumerate([
            ("car", 5.0, True, True, False), ("car", 2.0, False, True, False),
            ("car", 170.0, False, False, True), ("boat", 150.0, True, True, False),
            ("boat", 40.0, False, True, False), ("aeroplane", 9.0, False, True, False)]):
        rows.append({"instance_id": 100 + i, "category": cat, "rot_err_deg": err,
                     "retrieval_correct": correct, "in_default": default, "truncated": trunc,
                     "occluded": False})
    return pd.DataFrame(rows)


def test_selections_are_deterministic_and_follow_their_rules():
    pred = predictions_frame()
    picked = pick_qualitative(pred)
    assert list(picked) == ["aeroplane", "boat", "car"]            # the test set's, in order
    assert picked["car"]["instance_id"] == 100          # correct retrieval beats a lower error
    assert picked["boat"]["instance_id"] == 103
    assert picked["aeroplane"]["instance_id"] == 105     # only a wrong one: still shown
    assert pick_qualitative(pred.assign(in_default=pred["category"] != "boat"))["boat"] is None
    assert list(pick_pose_failures(pred, 3)["instance_id"]) == [102, 103, 104]  # truncated included
    # Round robin over categories, best-posed wrong retrieval first: aeroplane, boat, car, car.
    assert list(pick_retrieval_failures(pred, 4)["instance_id"]) == [105, 104, 101, 102]
    pd.testing.assert_frame_equal(pick_retrieval_failures(pred.sample(frac=1, random_state=3), 4),
                                  pick_retrieval_failures(pred, 4))


def test_objectnet3d_categories_keep_the_dataset_order_and_colours():
    renamed = {"car": "wheelchair", "boat": "coffee_maker", "aeroplane": "bed"}
    pred = predictions_frame().assign(category=lambda d: d["category"].map(renamed))
    assert list(pick_qualitative(pred)) == ["bed", "coffee_maker", "wheelchair"]
    assert list(pick_retrieval_failures(pred, 4)["instance_id"]) == [105, 104, 101, 102]
    colors = {category_color(i, 100) for i in range(100)}
    assert len(colors) == 100 and category_color(3, 12) == category_color(3, 12)


def test_crop_window_is_square_with_margin_and_clipped():
    row = pd.Series({"x1": 40, "y1": 30, "x2": 80, "y2": 50, "img_w": 160, "img_h": 120})
    x1, y1, x2, y2 = crop_window(row, margin=0.25)
    assert (x2 - x1, y2 - y1) == (60, 60) and ((x1 + x2) / 2, (y1 + y2) / 2) == (60, 40)
    edge = pd.Series({"x1": 0, "y1": 100, "x2": 30, "y2": 120, "img_w": 160, "img_h": 120})
    assert crop_window(edge, margin=0.25) == (0, 87, 38, 120)   # 45 px around (15, 110)


def test_pca_recovers_the_main_axes_with_fixed_signs():
    rng = np.random.default_rng(1)
    latent = rng.normal(size=(500, 2)) * [5.0, 1.0]
    basis = np.linalg.qr(rng.normal(size=(6, 6)))[0][:, :2]
    x = latent @ basis.T + 0.01 * rng.normal(size=(500, 6))
    proj, other = pca_2d(x, x[:10])
    np.testing.assert_allclose(other, proj[:10])
    assert abs(np.corrcoef(proj[:, 0], latent[:, 0])[0, 1]) > 0.99
    assert abs(np.corrcoef(proj[:, 1], latent[:, 1])[0, 1]) > 0.99
    (flipped,) = pca_2d(-x)
    np.testing.assert_allclose(np.abs(flipped), np.abs(proj), atol=1e-9)
    (again,) = pca_2d(x)
    np.testing.assert_array_equal(again, proj)


def write_dvclive(run: Path, names: dict[str, list[float]]) -> None:
    """A DVCLive directory as DVCLive 3 writes it (tsv columns: step, <leaf name>)."""
    (run / "metrics.json").parent.mkdir(parents=True, exist_ok=True)
    (run / "metrics.json").write_text(json.dumps({k: v[-1] for k, v in names.items()}))
    for name, values in names.items():
        path = run / "plots" / "metrics" / f"{name}.tsv"
        path.parent.mkdir(parents=True, exist_ok=True)
        leaf = Path(name).name
        lines = [f"step\t{leaf}"] + [f"{i}\t{v}" for i, v in enumerate(values)]
        path.write_text("\n".join(lines) + "\n")


def test_dvclive_logs_are_discovered_and_plotted_deterministically(tmp_path):
    run = tmp_path / "full-b32"
    write_dvclive(run, {"train/loss": [3.0, 2.0, 1.5], "val/med_err_deg": [60.0, 40.0, 30.0]})
    logs = read_dvclive_logs(run)
    assert sorted(logs) == ["train/loss", "val/med_err_deg"]
    assert list(logs["val/med_err_deg"]["value"]) == [60.0, 40.0, 30.0]
    assert read_dvclive_logs(tmp_path / "absent") == {}
    runs = {"regressor": {"full-b32": logs, "noemb-b1": {"train/loss": logs["train/loss"]}},
            "embedding": {}}
    for name in ("a", "b"):
        save_figure(training_curves_figure(runs), tmp_path / f"{name}.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    image = cv2.imread(str(tmp_path / "a.png"))
    assert image.shape[:2] == (int(2.9 * DPI), int(16.0 * DPI))    # one row of four panels
    (run / "plots/metrics/train/loss.tsv").write_text("step\tvalue\n0\t1.0\n")
    with pytest.raises(DataError, match=r"loss.tsv: missing columns \['loss'\]"):
        read_dvclive_logs(run)


def test_error_cdf_figure_is_byte_identical(tmp_path):
    cdf = pd.DataFrame({"error_deg": np.arange(181.0), "fraction": np.linspace(0, 1, 181)})
    for name in ("a", "b"):
        save_figure(error_cdf_figure({"Ours (32 bins) [full-b32]": cdf}), tmp_path / f"{name}.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert not list(tmp_path.glob(".*.tmp"))


# ---------------------------------------------------------------- renderer-dependent part

@pytest.fixture(scope="module")
def renderer():
    from shapepose.synth import render

    try:
        render.gl_context()
    except Exception as exc:  # no EGL on this machine: the overlays cannot be drawn
        pytest.skip(f"no headless GL context: {exc}")
    return render


MODELS = [("aeroplane", (1.6, 1.2, 0.3)), ("aeroplane", (1.2, 1.6, 0.4)), ("car", (1.6, 0.8, 0.6))]


def make_scene(root: Path, render) -> pd.DataFrame:
    """A CAD store, rendered images and an instance table with GT cameras (0-based pixels)."""
    models = [CadModel(sid, cat, idx, trimesh.creation.box(extents))
              for sid, (cat, extents), idx in zip(range(3), MODELS, (0, 1, 0))]
    write_cad_models(models, root / "data/prepared/cad")
    rows = []
    images = root / "data/synth/JPEGImages"
    images.mkdir(parents=True)
    for i, (sid, az, px, py) in enumerate([(0, 30, 80, 60), (1, 120, 70, 55), (2, 250, 90, 65),
                                            (2, 300, 60, 70)]):
        R = euler_to_matrix(az, 15.0, 5.0)
        item = render.RenderItem(models[sid].mesh.vertices, models[sid].mesh.faces, R, 9.0, px, py,
                                 1.0, 300.0, colors=np.array([0.9, 0.9, 0.9]))
        result = render.Renderer(WIDTH, HEIGHT).render([item])
        ys, xs = np.nonzero(result.instance)
        name = f"img{i}.png"
        cv2.imwrite(str(images / name), cv2.cvtColor(result.color, cv2.COLOR_RGB2BGR))
        rows.append({"instance_id": i, "image_path": f"JPEGImages/{name}",
                     "category": models[sid].category, "shape_id": sid, "cad_index": models[sid].cad_index,
                     "x1": int(xs.min()), "y1": int(ys.min()), "x2": int(xs.max()) + 1,
                     "y2": int(ys.max()) + 1, "img_w": WIDTH, "img_h": HEIGHT, "truncated": i == 3,
                     "occluded": False, "difficult": False, "azimuth": float(az), "elevation": 15.0,
                     "theta": 5.0, "px": float(px), "py": float(py), "distance": 9.0,
                     "focal": 1.0, "viewport": 300.0,
                     **{f"r{a}{b}": R[a, b] for a in range(3) for b in range(3)}})
    instances = pd.DataFrame(rows)
    (root / "data/prepared").mkdir(parents=True, exist_ok=True)
    instances.to_parquet(root / "data/prepared/instances.parquet", index=False)
    return instances


def predictions_of(instances: pd.DataFrame, shift: float) -> pd.DataFrame:
    """Predictions: rotated by 20° about the camera axis, shifted by ``shift`` pixels; instance 1
    retrieves the wrong model. No GT camera columns (the report joins them from the table)."""
    pred = instances.drop(columns=["px", "py", "distance", "azimuth", "elevation", "theta"])
    R_err = euler_to_matrix(0.0, 90.0, 20.0)       # Rz(20°): an in-plane rotation
    for i in range(len(pred)):
        R = R_err @ instances.loc[i, [f"r{a}{b}" for a in range(3) for b in range(3)]].to_numpy(
            float).reshape(3, 3)
        for a in range(3):
            for b in range(3):
                pred.loc[i, f"p{a}{b}"] = R[a, b]
    pred["rot_err_deg"] = 20.0
    pred["pred_px"], pred["pred_py"] = instances["px"] + shift, instances["py"]
    pred["pred_distance"] = instances["distance"]
    pred["pred_shape_id"] = instances["shape_id"].where(instances.index != 1, 0)
    pred["retrieval_correct"] = pred["pred_shape_id"] == pred["shape_id"]
    pred["in_default"] = ~pred["truncated"]
    pred["size_group"] = "medium"
    return pred


def test_gt_overlay_lies_on_the_object_and_prediction_moves_with_its_camera(tmp_path, renderer):
    from shapepose.data.meshes import read_cad_models
    instances = make_scene(tmp_path, renderer)
    meshes = {m.shape_id: m.mesh for m in read_cad_models(tmp_path / "data/prepared/cad")}
    (tmp_path / "p").mkdir()
    predictions_of(instances, shift=6.0).to_parquet(tmp_path / "p/predictions.parquet")
    pred = read_predictions(tmp_path / "p/predictions.parquet", instances)
    row = pred.iloc[2]
    image, gt, pr = overlay_panels(row, meshes, tmp_path / "data/synth")
    x1, y1, x2, y2 = crop_window(row)
    silhouette = cv2.imread(str(tmp_path / "data/synth" / row["image_path"]))[y1:y2, x1:x2].any(axis=2)
    changed = (gt != image).any(axis=2)
    assert changed.sum() > 0.9 * silhouette.sum()
    assert not (changed & ~silhouette).any()           # the GT overlay never leaves the object
    moved = (pr != image).any(axis=2)
    # Rotated in-plane about the projected origin and moved 6 px right: its centre moves with it.
    shift = np.nonzero(moved)[1].mean() - np.nonzero(silhouette)[1].mean()
    assert 4.0 < shift < 8.0
    assert abs(np.nonzero(moved)[0].mean() - np.nonzero(silhouette)[0].mean()) < 2.0
    with pytest.raises(DataError, match="instance_id values missing"):
        read_predictions(tmp_path / "p/predictions.parquet", instances.iloc[:2])


def test_report_stage_writes_all_tables_and_figures(tmp_path, renderer, monkeypatch):
    instances = make_scene(tmp_path, renderer)
    metrics = write_metrics(tmp_path)
    for name in VARIANTS:
        (tmp_path / "data/eval" / name).mkdir(parents=True)
        predictions_of(instances, shift=3.0).to_parquet(tmp_path / f"data/eval/{name}/predictions.parquet")
        (metrics / "eval/cdf").mkdir(exist_ok=True)
        pd.DataFrame({"error_deg": np.arange(181.0), "fraction": np.linspace(0, 1, 181)}).to_csv(
            metrics / f"eval/cdf/{name}.csv", index=False)
        write_dvclive(metrics / "train/regressor" / name, {"train/loss": [2.0, 1.0]})
    write_dvclive(metrics / "train/embedding/disentangled", {"train/loss": [5.0, 4.0]})
    rng = np.random.default_rng(0)
    targets = tmp_path / "data/targets/disentangled"
    targets.mkdir(parents=True)
    np.save(targets / "targets.npy", rng.normal(size=(len(instances), 8)))
    np.save(targets / "shape_db.npy", rng.normal(size=(3, 8)))
    (targets / "meta.json").write_text(json.dumps({"embedding": "disentangled", "dim": 8,
                                                   "retrieval_slice": [0, 4]}))
    params = compose_params(["profile=smoke"], conf_dir=REPO / "conf")
    params["variants"] = {k: dataclasses.asdict(v) for k, v in VARIANTS.items()}
    params["report"] = {"qualitative_variant": "full-b32"}
    (tmp_path / "params.yaml").write_text(json.dumps(params))
    monkeypatch.chdir(tmp_path)
    stage = runpy.run_path(str(REPO / "stages/report.py"), run_name="report")
    stage["main"]()
    figures = sorted(p.name for p in (tmp_path / "reports/figures").iterdir())
    assert figures == sorted(f"{n}.png" for n in FIGURE_NAMES)
    for name in figures:
        assert cv2.imread(str(tmp_path / "reports/figures" / name)) is not None, name
    assert len(list((tmp_path / "reports/tables").iterdir())) == 3 * len(TABLE_NAMES)
    first = {n: (tmp_path / "reports/figures" / n).read_bytes() for n in figures}
    stage["main"]()
    assert {n: (tmp_path / "reports/figures" / n).read_bytes() for n in figures} == first
    np.save(targets / "targets.npy", rng.normal(size=(len(instances) + 1, 8)))
    with pytest.raises(DataError, match=r"targets.npy: expected shape \(4, 8\)"):
        stage["main"]()
