"""DVC stage `pretrain`: the shared initialisation of the regression backbone (CAD-model
classification on the training images), which every `train_regressor@<variant>` starts from."""

from __future__ import annotations

from pathlib import Path

from shapepose.config import load_params
from shapepose.errors import stage_main
from shapepose.train.pretrain import pretrain_backbone


def main() -> None:
    cfg = load_params()
    val = pretrain_backbone(cfg, prepared_dir=Path("data/prepared"), out_dir=Path("models/pretrain"),
                            live_dir=Path("metrics/train/pretrain"))
    print(f"pretrain: {cfg.pretrain.epochs} epochs; validation {val}")


if __name__ == "__main__":
    stage_main(main)
