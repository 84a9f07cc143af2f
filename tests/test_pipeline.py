"""End to end: the whole pipeline on the `smoke` profile in a copy of the project, run as `make repro`
runs it (`scripts/repro.py`, two stages at a time); a serial `dvc repro` of some stages again that
changes no byte of dvc.lock, metrics/ or reports/; `shapepose predict` on its
models; bad parameters through `dvc exp run -S`."""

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
