"""Tiny projects for the training stages, written in the real formats: ``params.yaml`` (the smoke
profile shrunk further), the voxel store and bins Stage I reads, and the products of ``prepare`` and
``embed_targets`` that the shared initialisation and Stage II read. Used by the kill/resume and the
data-parallel tests, which run the stage scripts in such a project."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import trimesh
import yaml

from shapepose.compose import compose_params
from shapepose.config import variant_targets
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.data.meshes import CadModel, write_cad_models
from shapepose.data.targets import write_targets
from shapepose.data.voxels import voxelize_models, write_voxel_store
from shapepose.geometry.rotations import random_rotations
from shapepose.geometry.so3_grid import rotation_bins, write_bins

ROOT = Path(__file__).resolve().parents[1]
VARIANT = "full-b8"


def write_params(root: Path, epochs: int, overrides: dict[str, dict] | None = None) -> None:
    """``params.yaml``: the smoke profile with ``epochs`` for every network, one 8-bin variant,
    tiny sizes, one thread; ``overrides`` updates sections (e.g. ``{"device": {"nproc": 2}}``)."""
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    params["pretrain"].update(epochs=0, batch_size=16)
    params["device"].update(workers=1, nproc=1)
    params["embedding"].update(dim=64, bins=8, epochs=epochs, samples_per_epoch=256, batch_size=32,
                               eval_samples=32)
    params["regressor"].update(epochs=epochs, batch_size=16, image_size=32)
    params["variants"] = {VARIANT: {"embedding": "disentangled", "bins": 8,
                                     "targets": variant_targets("disentangled")}}
    params["report"] = {"qualitative_variant": VARIANT}
    for section, values in (overrides or {}).items():
        params[section].update(values)
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def write_stage_i_inputs(root: Path) -> None:
    """The voxel store of 3 CAD models (as the voxelize stage writes it) and the 8 bins."""
    meshes = [trimesh.creation.box((0.8, 0.4, 0.3)), trimesh.creation.cylinder(0.2, 0.9),
              trimesh.creation.icosphere(2, radius=0.4).apply_translation((0.2, 0, 0))]
    models = [CadModel(k, "car", k, m) for k, m in enumerate(meshes)]
    write_voxel_store(root / "data/voxels", models, *voxelize_models(meshes, 32))
    write_bins(root / "data/bins", rotation_bins(8, "hopf"))


def write_stage_ii_inputs(root: Path, n: int = 120, n_shapes: int = 4, size: int = 40) -> None:
    """prepare's and embed_targets' products for ``n`` instances: random crops, boxes and cameras in
    the instance table's conventions, a CAD index, the 8 bins and random targets."""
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


def tree(root: Path, outs: list[str]) -> dict[str, bytes]:
    """Every file of the outs, by path relative to ``root``."""
    files = {}
    for out in outs:
        path = root / out
        for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
            if f.is_file():
                files[f.relative_to(root).as_posix()] = f.read_bytes()
    return files
