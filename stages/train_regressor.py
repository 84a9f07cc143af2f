"""DVC stage `train_regressor@<variant>`: the Stage II regression network of one variant.
``device.nproc`` > 1 (or ``torchrun --nproc-per-node=N``): data-parallel training, rank 0 writing."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapepose.config import load_params, variant_of
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.train.regressor import train_regressor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", help="a key of `variants` in params.yaml")
    args = parser.parse_args()
    cfg = load_params()
    variant_of(cfg, args.variant)
    ranks = data_parallel(cfg.device.nproc, cfg.device.workers)
    val = train_regressor(cfg, args.variant, prepared_dir=Path("data/prepared"),
                          bins_dir=Path("data/bins"), targets_root=Path("data/targets"),
                          pretrain_dir=Path("models/pretrain"), out_dir=Path("models/regressor") / args.variant,
                          live_dir=Path("metrics/train/regressor") / args.variant, ranks=ranks)
    print(f"{args.variant}: validation {val}")


if __name__ == "__main__":
    stage_main(main)
