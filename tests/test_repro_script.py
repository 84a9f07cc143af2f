"""``scripts/repro.py`` on a small DVC project of its own: independent stages really run at once, a
stage only after its upstream ones, the result is what DVC records for a serial run (an up-to-date
`dvc status`), only stale stages and those downstream of them are handed to DVC, and a failing stage
stops the run with its name while nothing downstream of it runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from scripts_module import load_script

DVC = str(Path(sys.executable).with_name("dvc"))
ENV = {**os.environ, "DVC_NO_ANALYTICS": "1"}
repro = load_script("repro")

# b1 and b2 each leave a mark and wait for the other's: they can only both succeed side by side.
RENDEZVOUS = ("import pathlib, sys, time; marks = pathlib.Path(sys.argv[1]); me, other = sys.argv[2:];"
              "(marks / me).touch(); end = time.time() + 60\n"
              "while not (marks / other).exists():\n"
              "    assert time.time() < end, 'ran alone'; time.sleep(0.05)\n"
              "pathlib.Path(me + '.txt').write_text(pathlib.Path('a.txt').read_text() + me)")


def _project(root: Path, marks: Path) -> None:
    """a -> (b1, b2) -> c, with b1 and b2 meeting at a rendezvous in ``marks``."""
    marks.mkdir()
    (root / "rendezvous.py").write_text(RENDEZVOUS)
    (root / "seed.txt").write_text("seed ")
    stages = {
        "a": {"cmd": "python -c \"import pathlib; pathlib.Path('a.txt').write_text("
                     "pathlib.Path('seed.txt').read_text())\"",
              "deps": ["seed.txt"], "outs": ["a.txt"]},
        "b1": {"cmd": f"python rendezvous.py {marks} b1 b2", "deps": ["a.txt", "rendezvous.py"],
               "outs": ["b1.txt"]},
        "b2": {"cmd": f"python rendezvous.py {marks} b2 b1", "deps": ["a.txt", "rendezvous.py"],
               "outs": ["b2.txt"]},
        "c": {"cmd": "python -c \"import pathlib; pathlib.Path('c.txt').write_text("
                     "pathlib.Path('b1.txt').read_text() + pathlib.Path('b2.txt').read_text())\"",
              "deps": ["b1.txt", "b2.txt"], "outs": ["c.txt"]},
    }
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}, sort_keys=False))
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([DVC, "init", "-q"], cwd=root, check=True, env=ENV)


def _run(root: Path, jobs: int = 2) -> list:
    pipeline = repro.Pipeline.read(root)
    return repro.Scheduler(pipeline, pipeline.to_run(False), jobs, root / "logs", False,
                           root=root).run()


def _status(root: Path) -> dict:
    run = subprocess.run([DVC, "status", "--json"], cwd=root, env=ENV, capture_output=True,
                         text=True, check=True)
    return json.loads(run.stdout)


def test_independent_stages_run_side_by_side_and_dvc_records_them(tmp_path: Path) -> None:
    root = tmp_path / "project"
    root.mkdir()
    _project(root, tmp_path / "marks")
    jobs = {job.stage: job for job in _run(root)}

    assert sorted(jobs) == ["a", "b1", "b2", "c"] and all(job.ran for job in jobs.values())
    assert jobs["a"].ended <= min(jobs["b1"].started, jobs["b2"].started)
    assert max(jobs["b1"].ended, jobs["b2"].ended) <= jobs["c"].started
    assert (root / "c.txt").read_text() == "seed b1seed b2"
    assert _status(root) == {}
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    assert sorted(lock["stages"]) == ["a", "b1", "b2", "c"]

    assert repro.Pipeline.read(root).to_run(False) == []
    (root / "b2.txt").unlink()
    assert repro.Pipeline.read(root).to_run(False) == ["b2", "c"]


def test_a_failing_stage_stops_the_run_and_nothing_downstream_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = tmp_path / "project"
    root.mkdir()
    _project(root, tmp_path / "marks")
    (root / "rendezvous.py").write_text("raise SystemExit('b stage broke')")

    with pytest.raises(SystemExit) as stop:
        _run(root)
    assert "failed: b1, b2" in str(stop.value) or "failed: b2, b1" in str(stop.value)
    out = capsys.readouterr().out
    assert "FAILED b1" in out and "b stage broke" in out
    assert (root / "a.txt").is_file() and not (root / "c.txt").exists()
    assert "start c" not in out


def test_the_runner_writes_its_stage_time_table_with_the_stages_it_ran_at_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole command on a project of its own (two cores, no params: one thread a stage): every
    stage run, b1 and b2 side by side, and the table ``--out`` writes ends with the wall clock of
    two at a time."""
    monkeypatch.setattr(repro.os, "sched_getaffinity", lambda pid: {0, 1})
    root = tmp_path / "project"
    root.mkdir()
    _project(root, tmp_path / "marks")
    out = tmp_path / "times.md"
    repro.main(["--jobs", "2", "--out", str(out), "--logs", "logs"], root=root)
    lines = out.read_text().splitlines()
    assert lines[2].startswith("| `a` | 1 | ") and "| all stages | 4 | " in lines[-2]
    assert lines[-1].startswith("| **wall clock**, 2 at a time | | **") and lines[-1].endswith("** | |")
    assert _status(root) == {}


def test_the_stage_time_table_sums_the_stages_and_gives_the_wall_clock() -> None:
    text = repro.table([("train@x", 10.0), ("train@y", 5.5), ("report", 1.0)],
                       {"train": "3 to 4 images/s"}, wall=12.0, jobs=2)
    lines = text.splitlines()
    assert "| `train` | 2 | 16 | 3 to 4 images/s |" in lines
    assert "| all stages | 3 | 16 | |" in lines
    assert lines[-1] == "| **wall clock**, 2 at a time | | **12** | |"


def test_the_throughput_column_ranges_over_a_stage_family_and_names_its_precision(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The training stages' timing files, as they write them, give the table's throughput cell."""
    from shapepose.timing import TIMING_ROOT, write_timing

    monkeypatch.chdir(tmp_path)
    write_timing("train_regressor", "a", {"images_per_s": [120.4, 150.0], "precision": "fp32"})
    write_timing("train_regressor", "b", {"images_per_s": [93.2], "precision": "fp32"})
    write_timing("train_embedding", "x", {"samples_per_s": [75.0, 90.0], "precision": "bf16"})
    write_timing("evaluate", "y", {"seconds": 3.0})
    assert repro.throughput(tmp_path / TIMING_ROOT) == {
        "train_regressor": "93 to 150 images/s (fp32)", "train_embedding": "75 to 90 volumes/s (bf16)"}


@pytest.mark.parametrize("precision,native,stops", [
    ("bf16", False, True), ("auto", False, False), ("auto", True, False), ("bf16", True, False),
    ("fp32", False, False)])
def test_bf16_autocast_on_a_cpu_without_bf16_instructions_is_refused_before_any_stage(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, precision: str, native: bool,
        stops: bool) -> None:
    """PyTorch emulates bf16 on a CPU without AMX or AVX512-BF16, an order of magnitude slower than
    fp32: the runner names the file, the key and the way out instead of starting hours of training."""
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"seed": 0, "device": {"precision": precision, "workers": 2}}))
    why = repro.emulated_bf16(repro.read_device(params), params)
    if not stops:
        assert why is None
        return
    assert why is not None and str(params) in why and f"device.precision is {precision}" in why
    assert "-S device.precision=auto" in why and "--allow-emulated-bf16" in why


@pytest.mark.parametrize("jobs,workers,cores,expected", [
    (2, 1, 2, 2), (2, 2, 2, 1), (4, 2, 8, 4), (3, 4, 8, 2), (2, 8, 4, 1), (1, 1, 16, 1)])
def test_stages_side_by_side_never_oversubscribe_the_cores(tmp_path: Path, jobs: int, workers: int,
                                                           cores: int, expected: int) -> None:
    """At most cores // device.workers stages at once (at least one), and the reason named when
    that is fewer than asked: two stages of two threads on two cores ran bf16 training ~30x slower."""
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"seed": 0, "device": {"precision": "auto", "workers": workers}}))
    at_once, why = repro.stages_at_once(jobs, repro.read_device(params), params, cores)
    assert at_once == expected
    if expected < jobs:
        assert why is not None and str(params) in why and f"device.workers = {workers}" in why
        assert f"{cores} cores" in why
    else:
        assert why is None
