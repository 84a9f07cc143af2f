"""The smoke-profile project that the end-to-end tests share: `dvc repro` of the whole pipeline in
a copy of the project, built once per test session.

Two test files use it (`test_pipeline.py`, `test_pipeline_rerun.py`), and pytest-xdist may run them
on two workers. The project is built under a file lock in the folder the workers share, by whichever
asks first; the other waits for it. `tests/conftest.py` schedules the file that only reads it last,
so by the time it asks, the project is usually there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from filelock import FileLock

from shapepose.compose import compose_params

ROOT = Path(__file__).resolve().parents[1]
DVC = str(Path(sys.executable).with_name("dvc"))
ENV = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
       "DVC_NO_ANALYTICS": "1"}


def _copy_project(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file() and not rel.startswith(("metrics/", "reports/", "dvc.lock")):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _build(project: Path) -> None:
    project.mkdir()
    _copy_project(project)
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=shapepose-test", "-c", "user.email=test@localhost"]
    subprocess.run(git + ["init", "-q"], cwd=project, check=True)
    subprocess.run(git + ["add", "-A"], cwd=project, check=True)
    subprocess.run(git + ["commit", "-qm", "smoke"], cwd=project, check=True)
    run = subprocess.run([DVC, "repro"], cwd=project, env=ENV, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]


def smoke_project(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """The smoke project of this test session, built on first use (`worker_id` is
    pytest-xdist's; ``master`` without it)."""
    shared = tmp_path_factory.getbasetemp()
    if worker_id != "master":
        shared = shared.parent
    project, done = shared / "smoke", shared / "smoke.done"
    with FileLock(str(shared / "smoke.lock")):
        if not done.exists():
            if project.exists():
                pytest.fail(f"{project}: an earlier build of the smoke project failed")
            _build(project)
            done.touch()
    return project


def copy_without_dvc_tmp(project: Path, dest: Path) -> None:
    """``project`` copied to ``dest`` (links kept), without DVC's lock and temporary files, which
    a `dvc status` run beside the copy may write and remove while it is made."""
    shutil.copytree(project, dest, symlinks=True,
                    ignore=lambda folder, names: ["tmp"] if Path(folder).name == ".dvc" else [])
