"""Stage ``train_embedding@EMBEDDING``: the Stage I embedding network (EMBEDDING = disentangled |
entangled).

Reads ``data/voxels/samples.npz`` and the ``embedding.bins`` rotation bins (``data/bins/``). Writes
``models/embedding/EMBEDDING/model.pt``, ``metrics/train/embedding/EMBEDDING/`` (DVCLive, per epoch),
``metrics/embedding/EMBEDDING.json`` and ``reports/figures/pose_independence_EMBEDDING.png``; resumes
from ``checkpoints/train_embedding/EMBEDDING.pt`` after an interruption. ``device.nproc`` > 1 (or
``torchrun --nproc-per-node=N``): data-parallel training, rank 0 writing.
"""

from __future__ import annotations

import sys

from shapepose.atomic import write_json
from shapepose.config import embedding_from_argv, load_params
from shapepose.data.voxels import VolumeRotator, voxel_categories
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.geometry.so3_grid import read_bins
from shapepose.runtime import resolve_dtype, seed_everything
from shapepose.train.embedding import EmbeddingSettings, train_embedding, write_pose_independence


def main() -> None:
    embedding = embedding_from_argv(sys.argv, "train_embedding.py")
    cfg = load_params()
    e = cfg.embedding
    ranks = data_parallel(cfg.device.nproc, cfg.device.workers)
    seed_everything(cfg.seed)
    bins = read_bins("data/bins", e.bins)
    rotator = VolumeRotator.load("data/voxels/samples.npz", ranks.device)
    settings = EmbeddingSettings(embedding=embedding, seed=cfg.seed, dim=e.dim, lr=e.lr,
                                 epochs=e.epochs, samples_per_epoch=e.samples_per_epoch,
                                 batch_size=e.batch_size, eval_samples=e.eval_samples,
                                 eval_every=e.eval_every,
                                 alpha=cfg.bins.alpha, beta_deg=cfg.bins.beta_deg,
                                 precision=cfg.device.precision, schedule=e.schedule,
                                 weight_decay=e.weight_decay, dropout=e.dropout,
                                 bce_reduction=cfg.bins.bce_reduction, shape_loss=e.shape_loss,
                                 triplet_margin=e.triplet_margin,
                                 database_rotations=e.database_rotations,
                                 pose_hidden=e.pose_hidden)
    _, metrics, errors = train_embedding(settings, rotator, bins, voxel_categories("data/voxels"),
                                         f"models/embedding/{embedding}",
                                         f"metrics/train/embedding/{embedding}", ranks,
                                         resolve_dtype(cfg.device.precision, ranks.device))
    if not ranks.main:
        return
    write_json(f"metrics/embedding/{embedding}.json", {"embedding": embedding, **metrics})
    write_pose_independence(errors, embedding, f"reports/figures/pose_independence_{embedding}.png")
    print(f"train_embedding: wrote models/embedding/{embedding}/model.pt, "
          f"metrics/embedding/{embedding}.json and reports/figures/pose_independence_{embedding}.png")


if __name__ == "__main__":
    stage_main(main)
