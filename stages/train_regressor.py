"""DVC stage `train_regressor@<variant>`: Stage II regression network of one ablation variant."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapepose.config import ablation_of, load_params
from shapepose.errors import stage_main
from shapepose.train.regressor import train_regressor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", help="a key of `ablations` in params.yaml")
    args = parser.parse_args()
    cfg = load_params()
    ablation_of(cfg, args.variant)
    val = train_regressor(cfg, args.variant, prepared_dir=Path("data/prepared"),
                          bins_dir=Path("data/bins"), targets_root=Path("data/targets"),
                          out_dir=Path("models/regressor") / args.variant,
                          live_dir=Path("metrics/train/regressor") / args.variant)
    print(f"{args.variant}: validation {val}")


if __name__ == "__main__":
    stage_main(main)
