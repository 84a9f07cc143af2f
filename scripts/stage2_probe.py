"""Retrain one Stage II variant with Stage II settings changed, on the committed data, Stage I
targets and shared initialisation, and print its validation figures beside the committed run's.

A quicker lever check than `dvc exp run -S regressor.X=...`, which retrains all seven variants (and
then evaluates them on the test set). The overrides are `key=value` over `params.yaml`, in
OmegaConf's dotted form, and must lie under `regressor.` or `device.` (or be `seed`): the data,
Stage I and the shared initialisation are the committed ones, so any other key would be silently
ignored.

Trains in `experiments/stage2_probe/<variant>/<overrides>/` (the committed `data/prepared`,
`data/bins`, `data/targets` and `models/pretrain` linked in; its own checkpoints, model and DVCLive
log), about as long as the variant's `train_regressor` stage. Run after `dvc repro`:
`python scripts/stage2_probe.py [--variant full-b32] regressor.epochs=3 [...]`
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from omegaconf import OmegaConf

from shapepose.config import from_container, validate
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.train.regressor import train_regressor
from target_probe import link

TUNABLE = ("regressor.", "device.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="full-b32")
    parser.add_argument("overrides", nargs="+", metavar="KEY=VALUE")
    args = parser.parse_args()
    for override in args.overrides:
        key = override.split("=", 1)[0]
        if "=" not in override or not (key.startswith(TUNABLE) or key == "seed"):
            parser.error(f"{override}: expected KEY=VALUE with KEY under {' or '.join(TUNABLE)} or "
                         "`seed` (the data, Stage I and the shared initialisation are the committed ones)")
    source = f"params.yaml with {' '.join(args.overrides)}"
    cfg = from_container(OmegaConf.merge(OmegaConf.load("params.yaml"),
                                         OmegaConf.from_dotlist(args.overrides)), source)
    validate(cfg)
    if args.variant not in cfg.variants:
        parser.error(f"--variant {args.variant}: not a variant of params.yaml ({sorted(cfg.variants)})")
    committed = json.loads(Path(f"metrics/train/regressor/{args.variant}/metrics.json").read_text())["val"]
    root = (Path("experiments/stage2_probe") / args.variant / "_".join(args.overrides)).resolve()
    for path in ("data/prepared", "data/bins", "data/targets", "models/pretrain"):
        link(root, path)
    os.chdir(root)  # checkpoints/ of the probe stay apart from the pipeline's
    start = time.perf_counter()
    probe = train_regressor(cfg, args.variant, Path("data/prepared"), Path("data/bins"),
                            Path("data/targets"), Path("models/pretrain"), Path("models") / args.variant,
                            Path("live") / args.variant, data_parallel(1, cfg.device.workers))
    seconds = time.perf_counter() - start
    print(f"\n{args.variant}, validation rows held out of the training split, last epoch "
          f"(Top-1 by embedding where the variant has one); the probe trained in {seconds:.0f} s:\n")
    print("| settings | MedErr | Acc_π/6 | Top-1 |\n|---|---|---|---|")
    for name, figures in (("committed", committed), (" ".join(args.overrides), probe)):
        print(f"| {name} | {figures['med_err_deg']:.1f}° | {figures['acc_pi6']:.3f} | "
              f"{figures['top1']:.3f} |")


if __name__ == "__main__":
    stage_main(main)
