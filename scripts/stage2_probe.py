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

`--embed-part shape|pose` (disentangled variants) keeps only that half of the embedding term: the
paper's L1 over the shape half (the first) or the pose half (the second) of the Stage I vector,
each kept entry weighted as in the whole term. It asks which half of the regression costs the pose
heads their share of the small backbone; it changes the loss of this probe only, not the library's.
For a variant with an embedding under a fitted metric (`retrieval.metric`), the validation table
has two Top-1 columns, by L2 and under the metric (`meta.json`'s `retrieval_metric.val_top1`), and
`--test` adds the test Top-1 by L2 of both models (the paper's search, the one a CAD model added
after training is found by).
`--seed N` reseeds Stage II alone, as `scripts/seed_sweep.py` does (the committed shared
initialisation stays), and compares with that sweep's run of seed N where it has one.
Run after `dvc repro`: `python scripts/stage2_probe.py [--variant full-b32] [--test] [--embed-part
pose] [--seed 1] regressor.epochs=3 [...]`
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import OmegaConf

from shapepose import losses
from shapepose.config import Config, from_container, load_params, validate
from shapepose.data.prepared import load_prepared
from shapepose.distributed import data_parallel
from shapepose.errors import stage_main
from shapepose.train.pretrain import fingerprint, pretrain_backbone
from target_probe import evaluate_on_test, link, retrain

TUNABLE = ("regressor.", "pretrain.", "device.")
LINKED = ("data/prepared", "data/bins", "data/targets")


def print_table(rows: list[tuple], top1_names: tuple[str, ...] = ("Top-1",)) -> None:
    """(settings, MedErr, Acc_π/6, Top-1, ...) rows as a Markdown table, one Top-1 column per
    name in ``top1_names`` (a missing figure printed as –)."""
    print("| settings | MedErr | Acc_π/6 | " + " | ".join(top1_names) + " |\n|---|---|---|"
          + "---|" * len(top1_names))
    for name, med_err, acc, *top1s in rows:
        print(f"| {name} | {med_err:.1f}° | {acc:.3f} | "
              + " | ".join("–" if t is None else f"{t:.3f}" for t in top1s) + " |")


def metric_val_top1(model_dir: Path) -> float | None:
    """The validation Top-1 under the fitted retrieval metric that ``train_regressor`` wrote into
    the model's ``meta.json`` (None for a model without a metric)."""
    meta_path = model_dir / "meta.json"
    if not meta_path.is_file():
        return None
    fitted = json.loads(meta_path.read_text()).get("retrieval_metric") or {}
    return (fitted.get("val_top1") or {}).get("mahalanobis")


def half_embedding_loss(part: str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """:func:`shapepose.losses.embedding_loss` over one half (``shape``: the first, ``pose``: the
    second) of a disentangled embedding, halved: the L1 over the kept entries divided by all of
    them, so each kept entry gets the gradient it gets in the whole term."""
    whole = losses.embedding_loss

    def loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        half = pred.shape[1] // 2
        kept = slice(0, half) if part == "shape" else slice(half, None)
        return 0.5 * whole(pred[:, kept], target[:, kept])
    return loss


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


def baseline_figures(variant: str, seed: int | None, test: bool
                     ) -> tuple[str, dict | None, dict | None, Path]:
    """What the probe is printed beside: the committed run's last-epoch validation figures (with
    the validation Top-1 under its metric, ``top1_metric``, where it has one), test metrics and
    model folder, or with ``seed`` the seed sweep's test metrics and model of that seed (it keeps
    no validation figures; None where it has not run that seed)."""
    if seed is None:
        model_dir = Path(f"models/regressor/{variant}").resolve()
        val = json.loads(Path(f"metrics/train/regressor/{variant}/metrics.json").read_text())["val"]
        return ("committed", {**val, "top1_metric": metric_val_top1(model_dir)},
                json.loads(Path(f"metrics/eval/{variant}.json").read_text()) if test else None,
                model_dir)
    swept = Path(f"experiments/seeds/{seed}/{variant}.json")
    return (f"seed sweep, seed {seed}", None,
            json.loads(swept.read_text())["metrics"] if test and swept.is_file() else None,
            Path(f"experiments/seeds/{seed}/models/{variant}").resolve())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="full-b32")
    parser.add_argument("--test", action="store_true", help="also evaluate on the default test set")
    parser.add_argument("--embed-part", choices=("shape", "pose"),
                        help="keep only this half of a disentangled variant's embedding term")
    parser.add_argument("--seed", type=int, help="reseed Stage II alone (the shared initialisation stays)")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    args = parser.parse_args()
    if not args.overrides and not args.embed_part and args.seed is None:
        parser.error("nothing to probe: give KEY=VALUE overrides, --embed-part or --seed")
    if args.seed is not None and any(o.split("=", 1)[0] == "seed" for o in args.overrides):
        parser.error("--seed reseeds Stage II alone, seed=N everything: give one of them")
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
    settings = (args.overrides + ([f"embed-part={args.embed_part}"] if args.embed_part else [])
                + ([f"stage2-seed={args.seed}"] if args.seed is not None else []))
    if args.embed_part:
        if cfg.variants[args.variant].embedding != "disentangled":
            parser.error(f"--embed-part: variant {args.variant} has embedding "
                         f"{cfg.variants[args.variant].embedding!r}; only a disentangled one has halves")
        losses.embedding_loss = half_embedding_loss(args.embed_part)
    baseline, committed, committed_test, committed_dir = baseline_figures(args.variant, args.seed,
                                                                          args.test)
    root = (Path("experiments/stage2_probe") / args.variant / "_".join(settings)).resolve()
    start = time.perf_counter()
    link(root, "models/pretrain", shared_initialisation(cfg, load_params()))
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed)
    probe = retrain(cfg, args.variant, root, LINKED)
    seconds = time.perf_counter() - start
    print(f"\n{args.variant}, validation rows held out of the training split, last epoch "
          f"(Top-1 by embedding where the variant has one); the probe trained in {seconds:.0f} s:\n")
    probe_dir = root / "models" / args.variant
    with_metric = cfg.variants[args.variant].embedding != "none" and cfg.retrieval.metric != "l2"
    if probe is not None:
        probe = {**probe, "top1_metric": metric_val_top1(probe_dir)}
    print_table([(name, f["med_err_deg"], f["acc_pi6"], f["top1"])
                 + ((f.get("top1_metric"),) if with_metric else ())
                 for name, f in ((baseline, committed), (" ".join(settings), probe)) if f is not None],
                ("Top-1 by L2", f"Top-1 under the {cfg.retrieval.metric} metric") if with_metric
                else ("Top-1",))
    if args.test:
        data = load_prepared(Path("data/prepared"))
        metrics = evaluate_on_test(probe_dir, cfg, data, cfg.retrieval.metric)
        print("\nThe default test set, class means (for information: not for choosing settings):\n")
        print_table([(name, f["pose"]["mean"]["med_err_deg"], f["pose"]["mean"]["acc_pi6"],
                      f["retrieval"]["mean"]["top1"])
                     for name, f in ((baseline, committed_test), (" ".join(settings), metrics))
                     if f is not None])
        if "by_classifier" in metrics["retrieval"]:
            print("\nTop-1 by the classifier head: " + ", ".join(
                f"{name} {f['retrieval']['by_classifier']['mean']['top1']:.3f}"
                for name, f in ((baseline, committed_test), (" ".join(settings), metrics))
                if f is not None))
        if with_metric:
            by_l2 = [(name, evaluate_on_test(model_dir, cfg, data, "l2"))
                     for name, model_dir in ((baseline, committed_dir), (" ".join(settings), probe_dir))
                     if (model_dir / "meta.json").is_file()]
            print("\nTop-1 by L2 (the paper's search; the table's Top-1 is under the "
                  f"{cfg.retrieval.metric} metric): " + ", ".join(
                      f"{name} {f['retrieval']['mean']['top1']:.3f}" for name, f in by_l2))


if __name__ == "__main__":
    stage_main(main)
