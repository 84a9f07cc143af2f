"""A training stage killed with SIGKILL mid-epoch leaves none of its outputs behind, and resumed it
ends with the bytes of an uninterrupted run: weights, metrics, DVCLive logs and figures.

Both stages run as subprocesses (``python stages/...``, as DVC runs them) on tiny inputs written
here in the real formats, with ``smoke``-profile params shrunk further and one thread.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from fixtures_training import (ROOT, VARIANT, tree, write_params, write_stage_i_inputs,
                               write_stage_ii_inputs)

ENV = {**os.environ, "SHAPEPOSE_DEVICE": "cpu", "OMP_NUM_THREADS": "1"}
EPOCHS = 3


def _stage_i_project(root: Path) -> None:
    write_params(root, EPOCHS, {"embedding": {"eval_every": 2}})  # a resumed epoch without evaluation
    write_stage_i_inputs(root)


def _stage_ii_project(root: Path, pretrain_epochs: int = 0) -> None:
    write_params(root, EPOCHS, {"pretrain": {"epochs": pretrain_epochs}})
    write_stage_ii_inputs(root)


STAGES = {
    "pretrain": {
        "make": lambda root: _stage_ii_project(root, pretrain_epochs=EPOCHS), "args": [],
        "checkpoint": "checkpoints/pretrain/backbone.pt",
        "outs": ["models/pretrain", "metrics/train/pretrain"]},
    "train_embedding": {
        "make": _stage_i_project, "args": ["disentangled"],
        "checkpoint": "checkpoints/train_embedding/disentangled.pt",
        "outs": ["models/embedding/disentangled", "metrics/embedding/disentangled.json",
                 "metrics/train/embedding/disentangled",
                 "reports/figures/pose_independence_disentangled.png"]},
    "train_regressor": {
        "make": _stage_ii_project, "args": [VARIANT],
        "checkpoint": f"checkpoints/train_regressor/{VARIANT}.pt",
        "outs": [f"models/regressor/{VARIANT}", f"metrics/train/regressor/{VARIANT}"]},
}


def _start(root: Path, stage: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ROOT / "stages" / f"{stage}.py"),
                             *STAGES[stage]["args"]], cwd=root, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _checkpoint_times(proc: subprocess.Popen, checkpoint: Path) -> list[float]:
    """Wait for ``proc``, noting when each new checkpoint appears (every save is a new inode)."""
    times, inode = [], None
    while proc.poll() is None:
        try:
            current = checkpoint.stat().st_ino
        except FileNotFoundError:  # not written yet, or removed as the stage finishes
            current = inode
        if current != inode:
            inode = current
            times.append(time.monotonic())
        time.sleep(0.002)
    return times


@pytest.fixture(scope="module", params=sorted(STAGES))
def killed_and_resumed(request: pytest.FixtureRequest,
                       tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One uninterrupted run, and one killed with SIGKILL in the middle of its second epoch (or
    later), inspected, then run again to completion."""
    stage, spec = request.param, STAGES[request.param]
    runs = {}
    for name in ("uninterrupted", "killed"):
        root = tmp_path_factory.mktemp(f"{stage}_{name}")
        spec["make"](root)
        runs[name] = root
    reference = _start(runs["uninterrupted"], stage)
    saved = _checkpoint_times(reference, runs["uninterrupted"] / spec["checkpoint"])
    assert reference.returncode == 0, reference.stdout.read()
    # At smoke scale an epoch of the stride-4 regressor takes about 0.3 s, and on a loaded host the
    # poller can miss one save (a stall, or a new checkpoint on a reused inode): two saves still
    # time an epoch, at most two epochs long, and a third of that still kills after the first.
    assert 2 <= len(saved) <= EPOCHS, saved
    epoch_s = min(b - a for a, b in zip(saved, saved[1:]))

    root, checkpoint = runs["killed"], runs["killed"] / spec["checkpoint"]
    proc = _start(root, stage)
    while not checkpoint.exists():
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.002)
    time.sleep(epoch_s / 3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    after_kill = {"outs": {out: (root / out).exists() for out in spec["outs"]},
                  "finished_epochs": torch.load(checkpoint, weights_only=True)["epoch"],
                  "temporaries": sorted(p.relative_to(root).as_posix()
                                        for p in root.rglob(".*.tmp"))}
    resumed = subprocess.run([sys.executable, str(ROOT / "stages" / f"{stage}.py"), *spec["args"]],
                             cwd=root, env=ENV, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    return {"stage": stage, "spec": spec, "runs": runs, "after_kill": after_kill,
            "resumed_stdout": resumed.stdout}


def test_a_killed_stage_leaves_no_partial_output(killed_and_resumed: dict) -> None:
    after = killed_and_resumed["after_kill"]
    assert 1 <= after["finished_epochs"] < EPOCHS        # killed mid-run, after a checkpoint
    assert not any(after["outs"].values()), after["outs"]  # none of the stage's DVC outs exists
    assert after["temporaries"] == []                    # nor a half-written temporary


def test_a_resumed_stage_equals_an_uninterrupted_one(killed_and_resumed: dict) -> None:
    spec, runs = killed_and_resumed["spec"], killed_and_resumed["runs"]
    finished = killed_and_resumed["after_kill"]["finished_epochs"]
    assert f"resuming after epoch {finished}" in killed_and_resumed["resumed_stdout"]
    reference = tree(runs["uninterrupted"], spec["outs"])
    resumed = tree(runs["killed"], spec["outs"])
    assert sorted(resumed) == sorted(reference)
    differing = [path for path in reference if resumed[path] != reference[path]]
    assert not differing, differing
    for root in runs.values():   # the checkpoint and its staged log are gone once the stage is done
        assert not (root / spec["checkpoint"]).exists()
        assert not (root / spec["checkpoint"]).with_suffix(".live").exists()
