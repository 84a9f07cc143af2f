"""Data-parallel training on CPU (DDP over gloo): two ranks train what one process trains with the
same global batch, rank 0 alone writes, a stage script launched with ``device.nproc = 2`` goes
through torchrun end to end, and a run killed with SIGKILL leaves no worker behind and resumes.

``torchrun`` runs ``tests/run_stages.py`` in two workers: the shared initialisation, Stage I, then
Stage II, killed after Stage II's first checkpoint; ``python stages/train_regressor.py`` with
``device.nproc = 2`` then relaunches itself as two workers and resumes. The same stage scripts run in
this process are the one-process reference. Batches of 25 images leave a last batch of 7 in every
epoch (shards of 4 and 3); 65 volumes in batches of 32 leave a last batch of one, so that rank 1's
shard of it is empty.

Tolerance. fp32, a small constant learning rate (1e-5), 2 epochs of 3-4 steps. The ranks' sums run in
another order than one process's (gradients summed over two halves, BatchNorm statistics from
per-rank sums), so the weights agree to float rounding, not bit for bit, and AdamW turns the rounding
of a gradient of the order of its epsilon (1e-8) into a step of up to the learning rate for that
weight. The test allows 0.5% of the weights to differ by more than 1e-6 + 1e-4·|w|: one process
with 2 threads instead of 1 differs from the 1-thread run by as much (0.16% of the shared
backbone's weights, as do two ranks), while ranks with unsynchronised BatchNorm differ in 40% of
them. Stage II starts from its own run's shared initialisation, so that network's rounding
differences carry over and grow: 2.0% of the regressor's weights (relative norm of the difference
4.6e-5) and its loss curves to 1.2e-5 relative; the regressor is allowed 5% and its curves 1e-4.
"""

from __future__ import annotations

import os
import runpy
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from fixtures_training import (ROOT, VARIANT, tree, write_params, write_stage_i_inputs,
                               write_stage_ii_inputs)
from shapepose.distributed import Ranks, is_worker, torchrun_args, weighted

ENV = {**os.environ, "SHAPEPOSE_DEVICE": "cpu", "OMP_NUM_THREADS": "1"}
EPOCHS = 2
COMMANDS = ("pretrain.py", "train_embedding.py disentangled", f"train_regressor.py {VARIANT}")
MODELS = ("models/pretrain/backbone.pt", "models/embedding/disentangled/model.pt",
          f"models/regressor/{VARIANT}/model.pt")
OUTS = ["models", "metrics", "reports"]
CHECKPOINT = f"checkpoints/train_regressor/{VARIANT}.pt"


def _project(root: Path, nproc: int) -> Path:
    settings = {"lr": 1e-5, "schedule": "constant"}
    write_params(root, EPOCHS, {
        "device": {"precision": "fp32", "nproc": nproc},
        "pretrain": {"epochs": EPOCHS, "batch_size": 25, **settings},
        "embedding": {"samples_per_epoch": 65, "batch_size": 32, **settings},
        "regressor": {"batch_size": 25, **settings}})
    write_stage_i_inputs(root)
    write_stage_ii_inputs(root)
    return root


def _processes_in(root: Path) -> list[int]:
    """The processes whose working directory is ``root``."""
    found = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if Path(os.readlink(proc / "cwd")) == root:
                    found.append(int(proc.name))
            except OSError:
                continue
    return found


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The three networks trained in this process and by two torchrun workers (killed in Stage II,
    inspected, and Stage II resumed through its stage script with device.nproc = 2)."""
    one = _project(tmp_path_factory.mktemp("one_process"), nproc=1)
    mp = pytest.MonkeyPatch()
    try:
        mp.chdir(one)
        mp.setenv("SHAPEPOSE_DEVICE", "cpu")
        for command in COMMANDS:
            script, *args = command.split()
            mp.setattr(sys, "argv", [script, *args])
            runpy.run_path(str(ROOT / "stages" / script), run_name="__main__")
    finally:
        mp.undo()

    two = _project(tmp_path_factory.mktemp("two_ranks"), nproc=2)
    torchrun = subprocess.Popen(
        [sys.executable, "-m", "torch.distributed.run",
         *torchrun_args(2, [str(ROOT / "tests/run_stages.py"), *COMMANDS])],
        cwd=two, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while not (two / CHECKPOINT).exists():
        assert torchrun.poll() is None, torchrun.stderr.read()[-3000:]
        time.sleep(0.01)
    torchrun.send_signal(signal.SIGKILL)
    torchrun.wait()
    deadline = time.monotonic() + 10
    while _processes_in(two) and time.monotonic() < deadline:
        time.sleep(0.05)
    after_kill = {"survivors": _processes_in(two),
                  "regressor": (two / "models/regressor").exists(),
                  "finished_epochs": torch.load(two / CHECKPOINT, weights_only=True)["epoch"]}
    resumed = subprocess.run([sys.executable, str(ROOT / "stages/train_regressor.py"), VARIANT],
                             cwd=two, env=ENV, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    return {"one": one, "two": two, "after_kill": after_kill, "resumed_stdout": resumed.stdout}


def _state(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["model"]


@pytest.mark.parametrize("model", MODELS)
def test_two_ranks_train_the_weights_of_one_process(runs: dict, model: str) -> None:
    one, two = _state(runs["one"] / model), _state(runs["two"] / model)
    assert sorted(one) == sorted(two)
    floats = [key for key in one if one[key].is_floating_point()]
    for key in set(one) - set(floats):       # BatchNorm's batch counters
        assert torch.equal(one[key], two[key]), key
    a = torch.cat([one[key].flatten().double() for key in floats])
    b = torch.cat([two[key].flatten().double() for key in floats])
    beyond = (a - b).abs() > 1e-6 + 1e-4 * a.abs()
    allowed = 0.05 if model.startswith("models/regressor") else 0.005
    assert beyond.double().mean() <= allowed, (int(beyond.sum()), len(a))
    assert (a - b).norm() <= 1e-4 * a.norm()


def test_two_ranks_log_what_one_process_logs(runs: dict) -> None:
    one, two = tree(runs["one"], OUTS), tree(runs["two"], OUTS)
    assert sorted(one) == sorted(two)    # written once, by rank 0, to the same paths
    curves = [path for path in one if "/plots/metrics/train/" in path]
    assert len(curves) == 1 + 4 + 7      # pretrain, Stage I, Stage II training losses
    for path in curves:
        a = pd.read_csv(runs["one"] / path, sep="\t")
        b = pd.read_csv(runs["two"] / path, sep="\t")
        assert np.allclose(a.to_numpy(), b.to_numpy(), rtol=1e-4, atol=1e-7), path
    for root in (runs["one"], runs["two"]):
        assert not list((root / "checkpoints").rglob("*.pt"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_workers_die_with_their_launcher_and_the_stage_resumes(runs: dict) -> None:
    after = runs["after_kill"]
    assert after["survivors"] == []            # no worker trains on after its launcher died
    assert not after["regressor"]              # nor wrote the stage's outputs
    assert 1 <= after["finished_epochs"] < EPOCHS
    assert "running as 2 torchrun workers" in runs["resumed_stdout"]
    assert f"resuming after epoch {after['finished_epochs']}" in runs["resumed_stdout"]


def test_one_process_is_rank_0_of_1() -> None:
    ranks = Ranks(0, 1, torch.device("cpu"))
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    assert ranks.wrap(model) is model and isinstance(model[1], torch.nn.BatchNorm2d)
    counts = torch.tensor([27.0, 31.0])
    assert torch.equal(ranks.weights(counts), torch.ones(2))
    rows = np.arange(10)
    assert rows[ranks.part].tolist() == rows.tolist()
    assert rows[Ranks(1, 3, torch.device("cpu")).part].tolist() == [1, 4, 7]
    term = torch.tensor(float("nan"))
    assert weighted(term, torch.tensor(0.0)) == 0 and weighted(torch.tensor(2.0), torch.tensor(0.5)) == 1


def test_torchrun_workers_are_recognised(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    assert not is_worker()
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert is_worker()
    assert torchrun_args(4, ["stages/train_regressor.py", "full-b32"]) == [
        "--standalone", "--nnodes=1", "--nproc-per-node=4", "stages/train_regressor.py", "full-b32"]
