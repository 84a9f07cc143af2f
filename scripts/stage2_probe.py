"""Retrain one Stage II variant with Stage II settings (or the shared initialisation's) changed, on
the committed data and Stage I targets, and print its validation figures beside the committed run's.

A quicker lever check than `dvc exp run -S regressor.X=...`, which retrains all seven variants (and
then evaluates them on the test set). The overrides are `key=value` over `params.yaml`, in
OmegaConf's dotted form, and must lie under `regressor.`, `pretrain.` or `device.` (or be `seed`):
the data and Stage I are the committed ones, so any other key would be silently ignored; and
`device.nproc` only as 1, since the probe trains in one process.

Trains in `experiments/stage2_probe/<variant>/<overrides>/` (the committed `data/prepared`,
`data/bins` and `data/targets` linked in; its own checkpoints, model and DVCLive log), about as long
as the variant's `train_regressor` stage. The committed shared initialisation `models/pretrain` is
linked in too, unless the overrides change what `pretrain` trains (its fingerprint, which holds
the seed as well: `seed=1` reseeds the shared initialisation too, while `scripts/seed_sweep.py`
reseeds Stage II alone): the probe then trains one in
`experiments/stage2_probe/pretrain/<fingerprint>/`, which later probes with the same
initialisation settings reuse. `--test` also evaluates the probe's model on the default test set,
as the `evaluate` stage does, beside `metrics/eval/<variant>.json`: for information, since
choosing a setting on the test set would make its figures optimistic.
Run after `dvc repro`: `python scripts/stage2_probe.py [--variant full-b32] [--test] regressor.epochs=3 [...]`
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from omegaconf import OmegaConf

from shapepose.config import Config, from_container, load_params, validate
from shapepose.data.prepared import load_prepared
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.evaluation.inference import load_regressor
from shapepose.evaluation.protocol import evaluate_variant
from shapepose.runtime import resolve_dtype, select_device
from shapepose.train.pretrain import fingerprint, pretrain_backbone
from target_probe import link, retrain

TUNABLE = ("regressor.", "pretrain.", "device.")
LINKED = ("data/prepared", "data/bins", "data/targets")


def print_table(rows: list[tuple[str, float, float, float]]) -> None:
    """(settings, MedErr, Acc_π/6, Top-1) rows as a Markdown table."""
    print("| settings | MedErr | Acc_π/6 | Top-1 |\n|---|---|---|---|")
    for name, med_err, acc, top1 in rows:
        print(f"| {name} | {med_err:.1f}° | {acc:.3f} | {top1:.3f} |")


def with_overrides(overrides: list[str]) -> Config:
    """``params.yaml`` with the dotted ``overrides`` applied, validated."""
    cfg = from_container(OmegaConf.merge(OmegaConf.load("params.yaml"), OmegaConf.from_dotlist(overrides)),
                         f"params.yaml with {' '.join(overrides)}")
    validate(cfg)
    return cfg


def shared_initialisation(cfg: Config, committed: Config) -> Path:
    """The shared initialisation ``cfg`` trains: the committed ``models/pretrain`` when ``cfg``'s
    pretrain fingerprint is the committed one's, else one trained (once) under
    ``experiments/stage2_probe/pretrain/``."""
    data = load_prepared(Path("data/prepared"))
    digest = fingerprint(cfg, data)
    if digest == fingerprint(committed, data):
        return Path("models/pretrain").resolve()
    root = (Path("experiments/stage2_probe/pretrain") / digest[:16]).resolve()
    if not (root / "models/pretrain/meta.json").is_file():
        link(root, "data/prepared")
        here = Path.cwd()
        os.chdir(root)  # its checkpoints stay apart from the pipeline's
        try:
            pretrain_backbone(cfg, Path("data/prepared"), Path("models/pretrain"), Path("live/pretrain"),
                              data_parallel(1, cfg.device.workers))
        finally:
            os.chdir(here)
    return root / "models/pretrain"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="full-b32")
    parser.add_argument("--test", action="store_true", help="also evaluate on the default test set")
    parser.add_argument("overrides", nargs="+", metavar="KEY=VALUE")
    args = parser.parse_args()
    for override in args.overrides:
        key = override.split("=", 1)[0]
        if "=" not in override or not (key.startswith(TUNABLE) or key == "seed"):
            parser.error(f"{override}: expected KEY=VALUE with KEY under {' or '.join(TUNABLE)} or "
                         "`seed` (the data and Stage I are the committed ones)")
        if key == "device.nproc" and override.split("=", 1)[1].strip() != "1":
            parser.error(f"{override}: the probe trains in one process; for data-parallel ranks run "
                         "`dvc exp run -S device.nproc=N` (or torchrun on stages/train_regressor.py)")
    cfg = with_overrides(args.overrides)
    if args.variant not in cfg.variants:
        parser.error(f"--variant {args.variant}: not a variant of params.yaml ({sorted(cfg.variants)})")
    committed = json.loads(Path(f"metrics/train/regressor/{args.variant}/metrics.json").read_text())["val"]
    committed_test = (json.loads(Path(f"metrics/eval/{args.variant}.json").read_text())
                      if args.test else None)
    root = (Path("experiments/stage2_probe") / args.variant / "_".join(args.overrides)).resolve()
    start = time.perf_counter()
    link(root, "models/pretrain", shared_initialisation(cfg, load_params()))
    probe = retrain(cfg, args.variant, root, LINKED)
    seconds = time.perf_counter() - start
    print(f"\n{args.variant}, validation rows held out of the training split, last epoch "
          f"(Top-1 by embedding where the variant has one); the probe trained in {seconds:.0f} s:\n")
    print_table([(name, f["med_err_deg"], f["acc_pi6"], f["top1"])
                 for name, f in (("committed", committed), (" ".join(args.overrides), probe))])
    if committed_test is not None:
        device = select_device()
        trained = load_regressor(Path("models") / args.variant, device, cfg.retrieval.index)
        _, metrics = evaluate_variant(trained, load_prepared(Path("data/prepared")),
                                      list(cfg.data.categories), cfg.regressor.batch_size,
                                      resolve_dtype(cfg.device.precision, device), device)
        print("\nThe default test set, class means (for information: not for choosing settings):\n")
        print_table([(name, f["pose"]["mean"]["med_err_deg"], f["pose"]["mean"]["acc_pi6"],
                      f["retrieval"]["mean"]["top1"])
                     for name, f in (("committed", committed_test), (" ".join(args.overrides), metrics))])


if __name__ == "__main__":
    stage_main(main)
