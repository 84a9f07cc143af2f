"""DVC stage `pretrain`: the shared initialisation of the regression backbone (CAD-model
classification on the training images), which every `train_regressor@<variant>` starts from.
``device.nproc`` > 1 (or ``torchrun --nproc-per-node=N``): data-parallel training, rank 0 writing."""

from __future__ import annotations

from pathlib import Path

from shapepose.config import load_params
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.train.pretrain import pretrain_backbone


def main() -> None:
    cfg = load_params()
    ranks = data_parallel(cfg.device.nproc if cfg.pretrain.epochs else 1, cfg.device.workers)
    val = pretrain_backbone(cfg, prepared_dir=Path("data/prepared"), out_dir=Path("models/pretrain"),
                            live_dir=Path("metrics/train/pretrain"), ranks=ranks)
    print(f"pretrain: {cfg.pretrain.epochs} epochs; validation {val}")


if __name__ == "__main__":
    stage_main(main)
