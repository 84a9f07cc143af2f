"""Both networks can fit a small training set: the check that comes before asking why they
generalise badly. A pose head that cannot fit a few hundred objects it sees over and over points at
labels, bin and delta codecs and decoding that disagree, not at too little data or training.

Stage II runs the real ``train_regressor`` (crops from a generated SynthPascal root through
``prepare``'s functions, the bin & delta and translation codecs, the losses, the decoder of
``evaluate``) without augmentation on ~200 objects; Stage I the embedding network's own bin & delta
head on four CAD models seen under a fixed set of rotations, in the stage's channels-last 3D layout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from shapepose.compose import compose_params
from shapepose.config import from_container, variant_targets
from shapepose.data.meshes import write_cad_models
from shapepose.data.pascal3d import load_cad_models, load_instances_with_report
from shapepose.data.prepared import load_prepared, write_split
from shapepose.data.voxels import VolumeRotator
from shapepose.decoding import decode
from shapepose.distributed import data_parallel
from shapepose.evaluation.inference import load_regressor
from shapepose.geometry.bins import RotationCodec
from shapepose.geometry.rotations import geodesic_deg, random_rotations
from shapepose.geometry.so3_grid import rotation_bins, write_bins
from shapepose.losses import rotation_bin_loss, rotation_delta_loss, shape_loss
from shapepose.models.embedding import EmbeddingNet
from shapepose.runtime import autocast, resolve_dtype
from shapepose.synth.cad import build_model
from shapepose.synth.generate import generate_dataset
from shapepose.train.batches import ImageMaker
from shapepose.train.embedding import LAYOUT
from shapepose.train.pretrain import pretrain_backbone
from shapepose.train.regressor import train_regressor

ROOT = Path(__file__).resolve().parents[1]
CATEGORIES = ["car", "chair", "aeroplane", "bottle"]


def _config(overrides: dict) -> object:
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    params["data"]["categories"] = CATEGORIES
    params["synth"].update(train_images=130, test_images=8, width=128, height=96, shifted_images=0)
    params["variants"] = {"noemb-b32": {"embedding": "none", "bins": 32,
                                         "targets": variant_targets("none")}}
    params["report"] = {"qualitative_variant": "noemb-b32"}
    params["device"].update(workers=1, nproc=1)
    for section, values in overrides.items():
        params[section].update(values)
    return from_container(params)


@pytest.fixture(scope="module")
def overfitted(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A regressor trained for many epochs, without augmentation, on a small generated set."""
    cfg = _config({"regressor": {"epochs": 40, "batch_size": 32, "image_size": 32, "jitter": 0.0,
                                 "blur_p": 0.0, "val_fraction": 0.02, "lr": 3e-3,
                                 "schedule": "onecycle", "weight_decay": 0.0},
                   "pretrain": {"epochs": 0}})
    work = tmp_path_factory.mktemp("overfit")
    root = work / "synth"
    generate_dataset(cfg.synth, CATEGORIES, 0, root, workers=1)
    table, _ = load_instances_with_report(root, CATEGORIES)
    prepared = work / "prepared"
    prepared.mkdir()
    write_split(root, table, cfg.prepare.crop_size, cfg.prepare.crop_margin,
                prepared / "instances.parquet", prepared / "crops.npy")
    write_cad_models(load_cad_models(root, CATEGORIES), prepared / "cad")
    write_bins(work / "bins", rotation_bins(32, "hopf"))
    ranks = data_parallel(cfg.device.nproc, cfg.device.workers)
    pretrain_backbone(cfg, prepared, work / "pretrain", work / "live_pretrain", ranks)  # 0 epochs: a marker
    train_regressor(cfg, "noemb-b32", prepared, work / "bins", work / "targets", work / "pretrain",
                    work / "model", work / "live", ranks)
    return {"cfg": cfg, "prepared": prepared, "model": work / "model"}


@pytest.mark.slow
def test_the_regressor_fits_the_pose_of_its_training_objects(overfitted: dict) -> None:
    data = load_prepared(overfitted["prepared"])
    rows = np.flatnonzero((data.table["split"] == "train").to_numpy())
    assert len(rows) >= 180
    cpu = torch.device("cpu")
    trained = load_regressor(overfitted["model"], cpu)
    make = ImageMaker(data, trained.image_size, 0.0, 0.0, cpu)
    with torch.no_grad(), autocast(cpu, resolve_dtype("auto", cpu)):
        pred = decode(trained.model(make(rows, None)[0]), trained.decoder)
    err = geodesic_deg(pred["rotation"].double().numpy(), data.rotations(rows))
    assert np.median(err) < 5.0, np.percentile(err, [50, 90])
    assert (pred["shape"].numpy() == data.table["shape_id"].to_numpy()[rows]).mean() > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("pose_hidden", [0, 512], ids=["linear (paper)", "hidden layer (cpu profile)"])
def test_the_embedding_pose_head_fits_a_handful_of_models(pose_hidden: int) -> None:
    torch.manual_seed(0)
    models = [build_model(c, 0) for c in CATEGORIES]
    rotator = VolumeRotator.from_meshes([m.mesh() for m in models])
    ids = torch.arange(len(models)).repeat_interleave(12)
    R = torch.as_tensor(random_rotations(len(ids), np.random.default_rng(0)), dtype=torch.float32)
    codec = RotationCodec(rotation_bins(32, "hopf"))
    volumes, (labels, deltas) = rotator(ids, R).contiguous(memory_format=LAYOUT), codec.encode(R)
    net = EmbeddingNet("disentangled", len(models), 32, dim=256, dropout=False,
                       pose_hidden=pose_hidden).to(memory_format=LAYOUT)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(100):
        out = net(volumes)
        loss = (shape_loss(out["shape_logits"], ids) + rotation_bin_loss(out["bin_logits"], labels, "sum")
                + rotation_delta_loss(out["sixd"], deltas, labels))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        out = net.eval()(volumes)
    R_pred = codec.decode(out["bin_logits"], out["sixd"])[0]
    err = geodesic_deg(R_pred.double().numpy(), R.double().numpy())
    assert np.median(err) < 5.0, np.percentile(err, [50, 90])
