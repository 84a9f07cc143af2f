"""End to end: the whole pipeline on the `smoke` profile in a copy of the project, run as `make repro`
runs it (`scripts/repro.py`, two stages at a time); a serial `dvc repro` of some stages again that
changes no byte of dvc.lock, metrics/ or reports/; `shapepose predict` and `shapepose check` on
its models; bad parameters through `dvc exp run -S`."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

from scripts_module import load_script
from shapepose import cli
from shapepose.compose import compose_params
from shapepose.data.instances import PRED_ROTATION_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
DVC = str(Path(sys.executable).with_name("dvc"))


def _copy_project(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file() and not rel.startswith(("metrics/", "reports/", "dvc.lock")):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


ENV = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
       "DVC_NO_ANALYTICS": "1"}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the project after `dvc repro` on the smoke profile (run once for this module)."""
    tmp_path = tmp_path_factory.mktemp("smoke")
    _copy_project(tmp_path)
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=shapepose-test", "-c", "user.email=test@localhost"]
    subprocess.run(git + ["init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(git + ["add", "-A"], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-qm", "smoke"], cwd=tmp_path, check=True)
    run = subprocess.run([sys.executable, "scripts/repro.py", "--jobs", "2"], cwd=tmp_path, env=ENV,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    return tmp_path


@pytest.mark.slow
def test_smoke_pipeline_produces_every_product(smoke: Path) -> None:
    tmp_path = smoke
    params = yaml.safe_load((tmp_path / "params.yaml").read_text())

    for variant, row in params["variants"].items():
        metrics = json.loads((tmp_path / "metrics/eval" / f"{variant}.json").read_text())
        assert metrics["variant"] == variant and metrics["bins"] == row["bins"]
        assert metrics["n"]["test"] > 0
        assert 0.0 <= metrics["pose"]["pooled"]["acc_pi6"] <= 1.0
        model_dir = tmp_path / "models/regressor" / variant
        assert (model_dir / "model.pt").is_file()
        fitted = json.loads((model_dir / "meta.json").read_text()).get("retrieval_metric")
        assert (model_dir / "retrieval_metric.npz").is_file() == (row["embedding"] != "none")
        if row["embedding"] != "none":   # fitted on every training object, validated both ways
            assert fitted["fitted_on"] > 0 and set(fitted["val_top1"]) == {"l2", "mahalanobis"}
            # the headline is the paper's L2 search; the metric's and the classifier's beside it
            assert metrics["retrieval"]["method"] == "embedding"
            for key in ("by_embedding_l2", "by_embedding_mahalanobis", "by_classifier"):
                assert 0.0 <= metrics["retrieval"][key]["mean"]["top1"] <= 1.0, (variant, key)
            assert (metrics["retrieval"]["mean"]["top1"]
                    == metrics["retrieval"]["by_embedding_l2"]["mean"]["top1"])
        else:
            assert metrics["retrieval"]["method"] == "classifier"
    for embedding in params["embedding"]["kinds"]:
        assert (tmp_path / "metrics/embedding" / f"{embedding}.json").is_file()
    for table in ("pose_comparison", "retrieval_comparison", "pose_ablation", "error_analysis"):
        for ext in ("md", "tex", "csv"):
            assert (tmp_path / "reports/tables" / f"{table}.{ext}").is_file()
    status = subprocess.run([DVC, "status", "--json"], cwd=tmp_path, env=ENV, capture_output=True,
                            text=True)
    assert status.returncode == 0 and json.loads(status.stdout) == {}, status.stdout + status.stderr


def _predict(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(Path(sys.executable).with_name("shapepose")), "predict", *args],
                          cwd=root, env=ENV, capture_output=True, text=True)


@pytest.mark.slow
def test_predict_agrees_with_evaluate(smoke: Path, tmp_path: Path) -> None:
    """`shapepose predict` on four test objects at once (their images on the command line, their
    boxes in a --boxes file) gives the shapes and rotations `evaluate` wrote for them."""
    pred = pd.read_parquet(smoke / "data/eval/full-b32/predictions.parquet").head(4)
    expected = {(f"data/synth/{row.image_path}", (float(row.x1), float(row.y1), float(row.x2),
                                                   float(row.y2))): row for _, row in pred.iterrows()}
    boxes: dict[str, list[tuple[float, ...]]] = {}
    for image, box in expected:
        boxes.setdefault(image, []).append(box)
    boxes_file = tmp_path / "boxes.json"
    boxes_file.write_text(json.dumps(boxes))
    run = _predict(smoke, *boxes, "--boxes", str(boxes_file), "--model", "models/regressor/full-b32",
                   "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    results = json.loads(run.stdout)
    assert len(results) == len(expected)
    for out in results:
        row = expected[(out["image"], tuple(float(v) for v in out["box"]))]
        assert out["shape"]["shape_id"] == row.pred_shape_id
        assert np.allclose(out["rotation"], row[PRED_ROTATION_COLUMNS].to_numpy(float).reshape(3, 3),
                           atol=1e-4)
        assert Path(out["mesh"]).is_file()


@pytest.mark.slow
def test_predict_overlay_matches_the_rendered_prediction(smoke: Path, tmp_path: Path) -> None:
    from shapepose.data.meshes import read_cad_models
    from shapepose.synth.render import Renderer, RenderItem

    row = pd.read_parquet(smoke / "data/eval/full-b32/predictions.parquet").iloc[0]
    image_path = smoke / "data/synth" / row.image_path
    run = _predict(smoke, str(image_path), "--box", f"{row.x1},{row.y1},{row.x2},{row.y2}",
                   "--model", "models/regressor/full-b32", "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    (out,) = json.loads(run.stdout)
    photo = cv2.cvtColor(cv2.imread(str(image_path)), cv2.COLOR_BGR2RGB)
    overlay = cv2.cvtColor(cv2.imread(out["overlay"]), cv2.COLOR_BGR2RGB)
    mesh = read_cad_models(smoke / "data/prepared/cad")[out["shape"]["shape_id"]].mesh
    cam = out["camera"]
    rendered = Renderer(photo.shape[1], photo.shape[0]).render([RenderItem(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(out["rotation"]),
        cam["distance"], cam["px"], cam["py"])])
    silhouette = rendered.instance > 0
    changed = np.any(overlay != photo, axis=2)
    if silhouette.sum() == 0:
        pytest.skip("the predicted pose puts the model outside the image")
    assert (changed & silhouette).sum() / silhouette.sum() > 0.95   # the overlay covers it
    assert (changed & ~silhouette).sum() / silhouette.sum() < 0.5    # and little else (outline)


@pytest.mark.slow
def test_predict_rejects_bad_input(smoke: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Each bad input ends `shapepose predict` with exit status 2 and one line naming what is wrong.
    Run in this process through `cli.main`, which the console script calls (the tests above run
    the console script itself): six processes would cost half a minute of the pipeline's file."""
    row = pd.read_parquet(smoke / "data/eval/full-b32/predictions.parquet").iloc[0]
    image = f"data/synth/{row.image_path}"
    model = ["--model", "models/regressor/full-b32", "--out", str(tmp_path)]
    not_an_image = tmp_path / "notes.jpg"
    not_an_image.write_text("not an image")
    foreign = tmp_path / "foreign-model"
    shutil.copytree(smoke / "models/regressor/full-b32", foreign)
    meta = json.loads((foreign / "meta.json").read_text())
    meta["cad_fingerprint"] = "0" * 16
    (foreign / "meta.json").write_text(json.dumps(meta))
    cases = {
        "not a readable image": [str(not_an_image), "--box", "0,0,5,5", *model],
        "outside": [image, "--box", f"0,0,{row.img_w + 10},{row.img_h}", *model],
        "empty": [image, "--box", "10,10,10,20", *model],
        "no such model": [image, "--box", "0,0,5,5", "--model", str(tmp_path / "nowhere")],
        "another CAD database": [image, "--box", "0,0,5,5", "--model", str(foreign)],
        "no such file": [str(tmp_path / "missing.jpg"), "--box", "0,0,5,5", *model],
    }
    monkeypatch.chdir(smoke)
    for needle, args in cases.items():
        with pytest.raises(SystemExit) as stop:
            cli.main(["predict", *args])
        stderr = capsys.readouterr().err
        assert stop.value.code == 2, (needle, stderr)
        assert needle in stderr and len(stderr.strip().splitlines()) == 1, (needle, stderr)


def _check(root: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
           *args: str) -> str:
    """``shapepose check ARGS`` in ``root`` through ``cli.main`` (what the console script calls,
    with its arguments from ``sys.argv``), in this process: a process per check would spend most
    of its time importing torch. Returns what it printed; torch's thread count is restored (the
    check sets the profile's)."""
    import torch

    threads = torch.get_num_threads()
    monkeypatch.chdir(root)
    monkeypatch.setattr(sys, "argv", ["shapepose", "check", *args])
    try:
        cli.main()
    finally:
        torch.set_num_threads(threads)
    return capsys.readouterr().out


def _refused(root: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
             *args: str) -> str:
    """The one line ``shapepose check ARGS`` exits with (status 2)."""
    monkeypatch.chdir(root)
    with pytest.raises(SystemExit) as stop:
        cli.main(["check", *args])
    stderr = capsys.readouterr().err
    assert stop.value.code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    return stderr


def _table(text: str, header: str) -> list[list[str]]:
    """The cells of each row of the Markdown table whose header line starts with ``header``."""
    lines = text.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def _fractions(cells: list[str]) -> bool:
    """Whether every cell is a number in [0, 1] (of ``a ± b``, ``a``)."""
    return all(0.0 <= float(cell.split(" ± ")[0]) <= 1.0 for cell in cells)


def _figures(cell: str) -> tuple[float, float, float]:
    """``MedErr° / Acc_π/6 / Top-1``, each checked to lie in its range."""
    med_err, acc, top1 = cell.split(" / ")
    assert med_err.endswith("°") and 0.0 <= float(med_err[:-1]) <= 180.0, cell
    assert _fractions([acc, top1]), cell
    return float(med_err[:-1]), float(acc), float(top1)


def _eval_figures(root: Path, variant: str, retrieval: str = "mean") -> tuple[float, float, float]:
    """``metrics/eval/<variant>.json``'s class means as the checks print them (Top-1 of the
    ``retrieval`` entry: ``mean``, the headline, or a ``by_...`` search)."""
    m = json.loads((root / "metrics/eval" / f"{variant}.json").read_text())
    top1 = m["retrieval"][retrieval] if retrieval == "mean" else m["retrieval"][retrieval]["mean"]
    return (round(m["pose"]["mean"]["med_err_deg"], 1), round(m["pose"]["mean"]["acc_pi6"], 3),
            round(top1["top1"], 3))


@pytest.mark.slow
def test_check_fit_prints_a_row_per_variant_and_the_evaluate_stages_test_figures(
        smoke: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """`shapepose check fit`: one row per variant asked for, the fit and validation columns in
    range, the test column `evaluate`'s; under `--metric mahalanobis` the test Top-1 of a variant
    with an embedding is `evaluate`'s search under that metric, and a variant without one is
    unchanged (it retrieves by its classifier). An unknown variant is refused in one line."""
    variants = ["full-b32", "noemb-b32"]
    by_l2 = _table(_check(smoke, monkeypatch, capsys, "fit", "--variants", *variants), "| Variant |")
    assert [row[0] for row in by_l2] == variants
    for variant, fit, validation, test in by_l2:
        assert _figures(fit) and _figures(validation)
        assert _figures(test) == _eval_figures(smoke, variant)
    by_metric = _table(_check(smoke, monkeypatch, capsys, "fit", "--variants", *variants,
                              "--metric", "mahalanobis"), "| Variant |")
    assert _figures(by_metric[0][3]) == _eval_figures(smoke, "full-b32", "by_embedding_mahalanobis")
    for column in (1, 2):                              # the metric moves retrieval, not the pose
        assert _figures(by_metric[0][column])[:2] == _figures(by_l2[0][column])[:2]
    assert by_metric[1] == by_l2[1]
    stderr = _refused(smoke, monkeypatch, capsys, "fit", "--variants", "full-b32", "full-b99")
    assert "--variants full-b99: not a variant of params.yaml" in stderr and "noemb-b32" in stderr


@pytest.mark.slow
def test_regime_study_collects_the_workspace_and_plans_a_point_it_has_not_run(smoke: Path) -> None:
    """`scripts/regime_study.py collect --workspace NAME` on the smoke run: the claim variants' test
    figures are `evaluate`'s and their fit columns `shapepose check fit --json`'s, in range; `queue
    --dry-run` prints the point's `dvc exp run --queue` with its overrides and targets, and none
    for a point already collected."""
    study = [sys.executable, "scripts/regime_study.py"]
    try:
        run = subprocess.run(study + ["collect", "--workspace", "smoke", "--n", "40"], cwd=smoke,
                             env=ENV, capture_output=True, text=True)
        assert run.returncode == 0, run.stdout + run.stderr
        record = json.loads((smoke / "reports/regime_study/smoke.json").read_text())
        assert record["level"] is None and record["seed"] == 0
        assert record["params"]["regressor.backbone"] == "resnet10s4"
        for variant in ("noemb-b32", "entangled-b32", "full-b32"):
            pose, top1 = record["test"][variant]["pose"]["mean"], record["test"][variant]["retrieval"]
            assert (round(pose["med_err_deg"], 1), round(pose["acc_pi6"], 3),
                    round(top1["mean"]["top1"], 3)) == _eval_figures(smoke, variant)
            for column in ("fit", "validation"):
                m = record[column][variant]
                assert 0 <= m["pose"]["mean"]["med_err_deg"] <= 180, (variant, column)
                assert 0 <= m["pose"]["mean"]["acc_pi6"] <= 1 and 0 <= m["retrieval"]["mean"]["top1"] <= 1
        assert "by_embedding_l2" in record["test"]["full-b32"]["retrieval"]
        queue = study + ["queue", "--levels", "25", "--seeds", "0", "--dry-run", "--regimes"]
        plan = subprocess.run(queue + ["wide", "cpu"], cwd=smoke, env=ENV, capture_output=True,
                              text=True, check=True).stdout.splitlines()
        assert plan[0] == ("dvc exp run --queue --name r25-wide-s0 -S synth.train_images=1250 "
                           "-S seed=0 -S regressor.backbone=resnet50 -S regressor.image_size=48 "
                           "-S regressor.epochs=16 evaluate@noemb-b32 evaluate@entangled-b32 "
                           "evaluate@full-b32")
        assert plan[1].startswith("dvc exp run --queue --name r25-cpu-s0 "
                                  "-S synth.train_images=1250 -S seed=0 evaluate@")
        assert len(plan) == 2
        points = smoke / "reports/regime_study"
        shutil.copy(points / "smoke.json", points / "r25-cpu-s0.json")    # a collected point
        again = subprocess.run(queue + ["cpu"], cwd=smoke, env=ENV, capture_output=True, text=True,
                               check=True)
        assert again.stdout == ""
    finally:
        shutil.rmtree(smoke / "reports/regime_study", ignore_errors=True)


@pytest.mark.slow
def test_check_retrieval_and_metric_search_as_the_evaluate_stage_does(
        smoke: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """`shapepose check retrieval`: a row per split, every Top-1 in [0, 1], and on the test split
    the L2, Mahalanobis and classifier Top-1 of `evaluate`'s own predictions (all objects);
    the hedging table splits the test objects in thirds. `shapepose check metric`: L2 there too,
    the metric refitted here equal to the committed one, the held-out table a row per split and
    part. Both refuse a variant without an embedding."""
    pred = pd.read_parquet(smoke / "data/eval/full-b32/predictions.parquet")
    expected = {column: f"{(pred[column] == pred['shape_id']).mean():.3f}" for column in
                ("pred_shape_id_embedding", "pred_shape_id_embedding_mahalanobis",
                 "pred_shape_id_classifier")}
    out = _check(smoke, monkeypatch, capsys, "retrieval", "--variants", "full-b32")
    assert out.startswith("## full-b32 (disentangled")
    splits = _table(out, "| split | n |")
    assert [row[0] for row in splits] == ["validation", "test"] and int(splits[1][1]) == len(pred)
    assert all(_fractions(row[4:]) for row in splits)
    assert [splits[1][k] for k in (5, 9, 10)] == list(expected.values())
    thirds = _table(out.split("test, by the classifier's confidence:")[1], "| third |")
    assert [row[0] for row in thirds[:3]] == ["low", "middle", "high"]
    assert sum(int(row[1]) for row in thirds[:3]) == len(pred)

    out = _check(smoke, monkeypatch, capsys, "metric", "--variants", "full-b32", "--splits", "2")
    searches = {row[0]: row for row in _table(out, "| search |")}
    committed = searches["Mahalanobis, pseudo-inverse (committed)"]
    assert len(searches) == 7 and all(_fractions(row[2:]) for row in searches.values())
    assert searches["L2 (the paper)"][3] == expected["pred_shape_id_embedding"]
    assert committed[3] == expected["pred_shape_id_embedding_mahalanobis"]
    assert searches["the same, refitted here"][1] == committed[1]       # as many directions
    held = _table(out, "| split | objects of the models |")
    assert [row[:2] for row in held] == [["validation", "held out"], ["validation", "fitted"],
                                         ["test", "held out"], ["test", "fitted"]]
    assert all(_fractions([cell for cell in row[2:] if cell != "–"]) for row in held)
    for check in ("retrieval", "metric"):
        stderr = _refused(smoke, monkeypatch, capsys, check, "--variants", "noemb-b32")
        assert "--variants noemb-b32: has no embedding" in stderr, stderr


@pytest.mark.slow
def test_check_symmetry_and_oracle_print_a_row_per_category_embedding_and_variant(
        smoke: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """`shapepose check symmetry`: a row per category and one for all, IoUs in [0, 1], and the pose
    error of Stage I's held-out volumes that `train_embedding` reported, never above it when a half
    turn counts as right. `shapepose check oracle`: a row per embedding, per variant with an
    embedding and split, and per variant for the error tails."""
    params = yaml.safe_load((smoke / "params.yaml").read_text())
    stage_i = json.loads((smoke / "metrics/embedding/disentangled.json").read_text())
    rows = _table(_check(smoke, monkeypatch, capsys, "symmetry"), "| category |")
    assert [row[0] for row in rows] == [*params["data"]["categories"], "**all**"]
    reported = {**{c: f["med_err_deg"] for c, f in stage_i["pose_per_category"].items()},
                "**all**": stage_i["pose_med_err_deg"]}
    for category, _, *ious, med_err, flipped in rows:
        assert _fractions(ious), ious
        assert med_err == f"{reported[category]:.1f}°"
        assert float(flipped[:-1]) <= float(med_err[:-1])

    out = _check(smoke, monkeypatch, capsys, "oracle")
    oracle = _table(out, "| embedding |")
    assert [row[0] for row in oracle] == params["embedding"]["kinds"]
    assert all(_fractions([row[2]]) for row in oracle)
    with_embedding = [v for v, row in params["variants"].items() if row["embedding"] != "none"]
    gap = _table(out, "| variant | embedding | split |")
    assert sorted((row[0], row[2]) for row in gap) == sorted(
        (v, split) for v in with_embedding for split in ("train", "test"))
    assert all(_fractions([row[5]]) for row in gap)
    tails = _table(out, "| variant | default-set test objects |")
    assert [row[0] for row in tails] == list(params["variants"])
    for row in tails:
        assert 0.0 <= float(row[2][:-1]) + float(row[3][:-1]) <= 100.0, row


@pytest.mark.slow
def test_check_gradients_measures_every_term_of_every_variant_at_init_and_trained(
        smoke: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """`shapepose check gradients`: for each trained variant, at its initialisation and trained,
    at the backbone feature and weights, mean shares of the six terms that sum to one, no embedding
    term (and no cosine with it) without an embedding, and the printed rows the JSON's."""
    params = yaml.safe_load((smoke / "params.yaml").read_text())
    out = tmp_path / "gradients.json"
    printed = _check(smoke, monkeypatch, capsys, "gradients", "--n", "40", "--json", str(out))
    measured = json.loads(out.read_text())
    assert measured["objects"] == 40 and sorted(measured["variants"]) == sorted(params["variants"])
    for variant, states in measured["variants"].items():
        embedded = params["variants"][variant]["embedding"] != "none"
        assert sorted(states) == ["init", "trained"]
        for places in states.values():
            assert sorted(places) == ["feature", "weights"]
            for m in places.values():
                shares = {name: mean for name, (mean, _se) in m["shares"].items()}
                assert np.isclose(sum(shares.values()), 1.0)
                assert (shares["embed"] > 0) == embedded
                assert (m["cosines"]["embed|rotation"] is not None) == embedded
                assert all(c is None or -1 <= c[0] <= 1 for c in m["cosines"].values())
    rows = _table(printed, "| variant | state | at |")
    assert [(r[0], r[1], r[2]) for r in rows] == [
        (v, state, at) for v in measured["variants"] for state in ("init", "trained")
        for at in ("feature", "weights")]
    full = measured["variants"]["full-b32"]["trained"]["weights"]["shares"]["embed"][0]
    assert rows[[r[:3] for r in rows].index(["full-b32", "trained", "weights"])][3].startswith(
        f"{full:.1%}")
    stderr = _refused(smoke, monkeypatch, capsys, "gradients", "--variants", "no-such-variant")
    assert "--variants no-such-variant: not a variant of params.yaml" in stderr


@pytest.mark.slow
def test_the_large_cad_sweep_times_the_retrieval_of_a_trained_model(smoke: Path) -> None:
    """`scripts/large_cad_sweep.py`'s timing of each model it trains (`tests/test_large_cad_sweep.py`
    runs the rest of it), on a smoke model: the exact search over its database and its classifier
    head, both timed."""
    n_shapes = json.loads((smoke / "metrics/embedding/disentangled.json").read_text())["n_shapes"]
    times = load_script("large_cad_sweep").retrieval_times(smoke / "models/regressor/full-b32", "auto")
    assert times["index"] == "exact" and times["n_shapes"] == n_shapes
    assert times["embedding_ms"] > 0 and times["classifier_ms"] > 0


# One stage of every kind, forced to run again in a copy of the smoke project: every byte DVC and git
# track must come out the same. A full second `dvc repro -f` would cost as much as the first;
# synthesize and voxelize are left out here because their byte-determinism is pinned more cheaply
# (test_synth: the same seed gives identical files; test_embedding: two projects voxelize alike).
RERUN = ("prepare", "rotation_bins@32", "train_embedding@disentangled", "embed_targets@disentangled",
         "train_regressor@full-b32", "evaluate@full-b32", "report")


def _tracked_outputs(root: Path) -> dict[str, bytes]:
    """dvc.lock and every file under metrics/ and reports/, by relative path."""
    files = {"dvc.lock": (root / "dvc.lock").read_bytes()}
    for folder in ("metrics", "reports"):
        files.update({p.relative_to(root).as_posix(): p.read_bytes()
                      for p in sorted((root / folder).rglob("*")) if p.is_file()})
    return files


@pytest.fixture(scope="module")
def rerun(smoke: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the smoke project in another folder, with the RERUN stages run again (-f)."""
    copy = tmp_path_factory.mktemp("rerun") / "project"
    shutil.copytree(smoke, copy, symlinks=True)
    run = subprocess.run([DVC, "repro", "-f", "-s", *RERUN], cwd=copy, env=ENV,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    assert all(f"Running stage '{stage}'" in run.stdout for stage in RERUN), run.stdout[-4000:]
    return copy


@pytest.mark.slow
def test_an_identical_rerun_changes_no_tracked_byte(smoke: Path, rerun: Path) -> None:
    first, second = _tracked_outputs(smoke), _tracked_outputs(rerun)
    assert sorted(second) == sorted(first)
    assert [path for path in first if first[path] != second[path]] == []
    status = subprocess.run([DVC, "status", "--json"], cwd=rerun, env=ENV, capture_output=True,
                            text=True)
    assert json.loads(status.stdout) == {}, status.stdout


def _snapshot(root: Path) -> dict[str, bytes]:
    """Every file DVC produces or tracks, by relative path."""
    files = {"dvc.lock": (root / "dvc.lock").read_bytes()}
    for folder in ("data", "models", "metrics", "reports"):
        files.update({p.relative_to(root).as_posix(): p.read_bytes()
                      for p in sorted((root / folder).rglob("*")) if p.is_file()})
    return files


@pytest.mark.slow
@pytest.mark.parametrize("override,needles", [
    ("regressor.epochs=many", ("params.yaml", "'regressor.epochs'")),
    ("+regressor.learning_rate=1", ("params.yaml", "'regressor.learning_rate'")),
    ("regressor.learning_rate=1", ("regressor.learning_rate",)),
])
def test_a_bad_override_through_exp_run_stops_with_one_line(rerun: Path, override: str,
                                                            needles: tuple[str, ...]) -> None:
    """A wrong type or an unknown key given to `dvc exp run -S`: exit status != 0, one line naming
    params.yaml and the key (from the stage, or from Hydra before any stage runs for a key without
    `+`), and no output changed or half-written (DVC may have removed the failing stage's outs)."""
    before = _snapshot(rerun)
    run = subprocess.run([DVC, "exp", "run", "-S", "profile=smoke", "-S", override], cwd=rerun,
                         env=ENV, capture_output=True, text=True)
    output = run.stdout + run.stderr
    assert run.returncode != 0, output[-4000:]
    errors = [line for line in output.splitlines() if line.startswith(("error: ", "ERROR: "))]
    named = [line for line in errors if all(needle in line for needle in needles)]
    assert named and "Traceback" not in output, output[-4000:]
    after = _snapshot(rerun)
    assert after["dvc.lock"] == before["dvc.lock"]
    assert [path for path in after if before.get(path) != after[path]] == []
    subprocess.run(["git", "checkout", "-q", "--", "params.yaml"], cwd=rerun, check=True)
    subprocess.run([DVC, "checkout", "-q"], cwd=rerun, env=ENV, check=True, capture_output=True)
