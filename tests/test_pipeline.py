"""End to end: `dvc repro` of the whole pipeline on the `smoke` profile in a copy of the project."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from shapepose.compose import compose_params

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


@pytest.mark.slow
def test_smoke_pipeline_end_to_end(tmp_path: Path) -> None:
    _copy_project(tmp_path)
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "DVC_NO_ANALYTICS": "1"}
    git = ["git", "-c", "user.name=shapepose-test", "-c", "user.email=test@localhost"]
    subprocess.run(git + ["init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(git + ["add", "-A"], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-qm", "smoke"], cwd=tmp_path, check=True)
    run = subprocess.run([DVC, "repro"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]

    for variant, row in params["ablations"].items():
        metrics = json.loads((tmp_path / "metrics/eval" / f"{variant}.json").read_text())
        assert metrics["variant"] == variant and metrics["bins"] == row["bins"]
        assert metrics["n"]["test"] > 0
        assert 0.0 <= metrics["pose"]["pooled"]["acc_pi6"] <= 1.0
        assert (tmp_path / "models/regressor" / variant / "model.pt").is_file()
    for kind in params["embedding"]["kinds"]:
        assert (tmp_path / "metrics/embedding" / f"{kind}.json").is_file()
    for table in ("pose_comparison", "retrieval_comparison", "pose_ablation", "error_analysis"):
        for ext in ("md", "tex", "csv"):
            assert (tmp_path / "reports/tables" / f"{table}.{ext}").is_file()
    status = subprocess.run([DVC, "status"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert "changed" not in status.stdout, status.stdout
