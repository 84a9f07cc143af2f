"""End to end, on the smoke project of `test_pipeline.py` (`tests/smoke_project.py`): an identical
rerun that changes no byte of dvc.lock, metrics/ or reports/, and bad parameters through
`dvc exp run -S`. Its own file so that pytest-xdist can run it on the other worker, after the
project is built (`waits_for_smoke`: `tests/conftest.py` schedules it last)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from smoke_project import DVC, ENV, copy_without_dvc_tmp, smoke_project

pytestmark = pytest.mark.waits_for_smoke


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """The project after `dvc repro` on the smoke profile (built by whichever file asks first)."""
    return smoke_project(tmp_path_factory, worker_id)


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
    copy_without_dvc_tmp(smoke, copy)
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
