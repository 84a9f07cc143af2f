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

import numpy as np
import pandas as pd
import pytest
import torch
import trimesh
import yaml

from shapepose.compose import compose_params
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.data.meshes import CadModel, write_cad_models
from shapepose.data.targets import write_targets
from shapepose.data.voxels import voxelize_models, write_voxel_store
from shapepose.geometry.rotations import random_rotations
from shapepose.geometry.so3_grid import rotation_bins, write_bins

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "SHAPEPOSE_DEVICE": "cpu", "OMP_NUM_THREADS": "1"}
EPOCHS = 3
VARIANT = "full-b8"


def _params(root: Path, pretrain_epochs: int = 0) -> None:
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    params["pretrain"].update(epochs=pretrain_epochs, batch_size=16)
    params["device"] = {"precision": "bf16", "workers": 1}
    params["embedding"].update(dim=64, bins=8, epochs=EPOCHS, samples_per_epoch=256, batch_size=32,
                               eval_samples=32)
    params["regressor"].update(epochs=EPOCHS, batch_size=16, image_size=32)
    params["variants"] = {VARIANT: {"embedding": "disentangled", "bins": 8}}
    params["report"] = {"qualitative_variant": VARIANT}
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def _stage_i_project(root: Path) -> None:
    """params.yaml, the voxel store of 3 CAD models (as the voxelize stage writes it) and the bins."""
    _params(root)
    meshes = [trimesh.creation.box((0.8, 0.4, 0.3)), trimesh.creation.cylinder(0.2, 0.9),
              trimesh.creation.icosphere(2, radius=0.4).apply_translation((0.2, 0, 0))]
    models = [CadModel(k, "car", k, m) for k, m in enumerate(meshes)]
    write_voxel_store(root / "data/voxels", models, *voxelize_models(meshes, 32))
    write_bins(root / "data/bins", rotation_bins(8, "hopf"))


def _stage_ii_project(root: Path, n: int = 120, n_shapes: int = 4, size: int = 40,
                      pretrain_epochs: int = 0) -> None:
    """params.yaml and prepare's and embed_targets' products for ``n`` instances: random crops, boxes
    and cameras in the instance table's conventions, a CAD index, the 8 bins and random targets."""
    _params(root, pretrain_epochs)
    rng = np.random.default_rng(0)
    x1, y1 = rng.uniform(0, 40, n), rng.uniform(0, 30, n)
    w, h = rng.uniform(20, 60, n), rng.uniform(20, 50, n)
    table = pd.DataFrame({
        "instance_id": [f"car_pascal/{i // 2:04d}/{i % 2}" for i in range(n)],
        "image_path": [f"Images/car_pascal/{i // 2:04d}.jpg" for i in range(n)],
        "category": "car", "split": np.where(np.arange(n) < n * 3 // 4, "train", "test"),
        "shape_id": rng.integers(0, n_shapes, n), "x1": x1, "y1": y1, "x2": x1 + w, "y2": y1 + h,
        "px": x1 + w * rng.uniform(0.3, 0.7, n), "py": y1 + h * rng.uniform(0.3, 0.7, n),
        "distance": rng.uniform(3, 8, n), "focal": 1.0, "viewport": 3000.0,
        "truncated": False, "occluded": False, "difficult": False})
    R = random_rotations(n, rng).reshape(n, 9)
    for k, column in enumerate(ROTATION_COLUMNS):
        table[column] = R[:, k]
    side = np.maximum(w, h) * 1.3
    table = table.assign(crop_cx=x1 + w / 2, crop_cy=y1 + h / 2, crop_side=side)
    prepared = root / "data/prepared"
    prepared.mkdir(parents=True)
    table.to_parquet(prepared / "instances.parquet", index=False)
    np.save(prepared / "crops.npy", rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8))
    write_cad_models([CadModel(k, "car", k, trimesh.creation.box((0.5 + 0.1 * k, 0.4, 0.3)))
                      for k in range(n_shapes)], prepared / "cad")
    write_bins(root / "data/bins", rotation_bins(8, "hopf"))
    write_targets(root / "data/targets/disentangled", "disentangled",
                  rng.normal(size=(n, 64)).astype(np.float32),
                  rng.normal(size=(n_shapes, 64)).astype(np.float32), (0, 32))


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
        if checkpoint.exists() and checkpoint.stat().st_ino != inode:
            inode = checkpoint.stat().st_ino
            times.append(time.monotonic())
        time.sleep(0.002)
    return times


def _tree(root: Path, outs: list[str]) -> dict[str, bytes]:
    """Every file of the outs, by path relative to ``root``."""
    files = {}
    for out in outs:
        path = root / out
        for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
            if f.is_file():
                files[f.relative_to(root).as_posix()] = f.read_bytes()
    return files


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
    assert len(saved) == EPOCHS, saved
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
    reference = _tree(runs["uninterrupted"], spec["outs"])
    resumed = _tree(runs["killed"], spec["outs"])
    assert sorted(resumed) == sorted(reference)
    differing = [path for path in reference if resumed[path] != reference[path]]
    assert not differing, differing
    for root in runs.values():   # the checkpoint and its staged log are gone once the stage is done
        assert not (root / spec["checkpoint"]).exists()
        assert not (root / spec["checkpoint"]).with_suffix(".live").exists()
