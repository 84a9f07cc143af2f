"""Stage ``train_embedding@KIND``: the Stage I embedding network (KIND = disentangled | entangled).

Reads ``data/voxels/samples.npz`` and ``data/bins/so3_{embedding.bins}.npy``. Writes
``models/embedding/KIND/`` (``checkpoint.pt`` every epoch, resumed from; ``model.pt`` at the end),
``metrics/train/embedding/KIND/`` (DVCLive, per epoch), ``metrics/embedding/KIND.json`` and
``reports/figures/pose_independence_KIND.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from shapepose.atomic import atomic_path, write_json
from shapepose.config import embedding_kind_from_argv, load_params
from shapepose.data.voxels import VolumeRotator
from shapepose.errors import DataError, stage_main
from shapepose.train.embedding import EmbeddingSettings, plot_pose_independence, train_embedding
from shapepose.train.runtime import resolve_dtype, seed_everything, select_device, set_threads


def main() -> None:
    kind = embedding_kind_from_argv(sys.argv, "train_embedding.py")
    cfg = load_params()
    e = cfg.embedding
    device = select_device()
    set_threads(cfg.device.workers)
    seed_everything(cfg.seed)
    bins_path = Path(f"data/bins/so3_{e.bins}.npy")
    if not bins_path.is_file():
        raise FileNotFoundError(f"{bins_path}: not found (run the rotation_bins@{e.bins} stage)")
    bins = np.load(bins_path)
    if bins.ndim != 3 or bins.shape[1:] != (3, 3) or len(bins) != e.bins:
        raise DataError(f"{bins_path}: shape {bins.shape}; expected ({e.bins}, 3, 3) rotations")
    rotator = VolumeRotator.load("data/voxels/samples.npz", device)
    settings = EmbeddingSettings(kind=kind, seed=cfg.seed, dim=e.dim, lr=e.lr, epochs=e.epochs,
                                 samples_per_epoch=e.samples_per_epoch, batch_size=e.batch_size,
                                 eval_samples=e.eval_samples, alpha=cfg.bins.alpha,
                                 beta_deg=cfg.bins.beta_deg, precision=cfg.device.precision)
    _, metrics, errors = train_embedding(settings, rotator, bins, f"models/embedding/{kind}",
                                         f"metrics/train/embedding/{kind}", device,
                                         resolve_dtype(cfg.device.precision, device))
    write_json(f"metrics/embedding/{kind}.json", {"kind": kind, **metrics})
    with atomic_path(f"reports/figures/pose_independence_{kind}.png") as tmp:
        plot_pose_independence(errors, kind, tmp)
    print(f"train_embedding: wrote models/embedding/{kind}/model.pt, metrics/embedding/{kind}.json "
          f"and reports/figures/pose_independence_{kind}.png")


if __name__ == "__main__":
    stage_main(main)
