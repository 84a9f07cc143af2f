"""Does each trained regressor fit what it was trained on? Its figures on training objects beside
those on held-out validation images and on the default test set.

For every variant (default: all with `metrics/eval/<variant>.json`) the committed model predicts
`--n` objects drawn (seeded) from the rows it was trained on, and the validation rows held out of the
training split (`regressor.val_fraction`), all without augmentation, through the `evaluate` stage's
own prediction and metric code (default subset: not truncated, occluded or difficult; class means).
A network that cannot fit its training objects needs steps or signal; one that fits them but not
the validation images needs data. Prints a Markdown table.

Run after `dvc repro`: `python scripts/fit_check.py [--variants full-b32 noemb-b32] [--n 1500]
[--metric l2]` (`--metric`: retrieve under another metric than `params.yaml`'s; the test column is then
re-evaluated, by the `evaluate` stage's code, instead of read from `metrics/eval/`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from shapepose.config import Config, load_params
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.evaluation.inference import load_regressor
from shapepose.data.instances import default_mask
from shapepose.evaluation.metrics import evaluate_predictions, size_groups
from shapepose.evaluation.protocol import evaluate_variant, predict_rows
from shapepose.retrieval_metric import METRICS
from shapepose.runtime import resolve_dtype, select_device, set_threads
from shapepose.train.batches import split_train_val


def _scored(pred: pd.DataFrame, categories: list[str]) -> dict:
    """``evaluate``'s metrics of a predictions table."""
    pred["in_default"] = default_mask(pred)
    pred["size_group"] = size_groups(pred)
    return evaluate_predictions(pred, categories)


def _figures(metrics: dict) -> str:
    pose, top1 = metrics["pose"]["mean"], metrics["retrieval"]["mean"]["top1"]
    return f"{pose['med_err_deg']:.1f}° / {pose['acc_pi6']:.3f} / {top1:.3f}"


def committed_workspace() -> tuple[Config, torch.device, torch.dtype | None, Prepared, np.ndarray,
                                   np.ndarray]:
    """What a check of the committed models reads: params, device and precision, the prepared
    data, and the training/validation rows the regressors were trained and validated on."""
    cfg = load_params(Path("params.yaml"))
    set_threads(cfg.device.workers)
    device = select_device()
    data = load_prepared(Path("data/prepared"))
    train_rows, val_rows = split_train_val(data.table, cfg.regressor.val_fraction, cfg.seed)
    return cfg, device, resolve_dtype(cfg.device.precision, device), data, train_rows, val_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+")
    parser.add_argument("--n", type=int, default=1500, help="training objects to score")
    parser.add_argument("--metric", choices=METRICS,
                        help="retrieval metric (default: params.yaml's); another than the committed "
                             "one re-evaluates the test set as the evaluate stage does")
    args = parser.parse_args()
    cfg, device, dtype, data, train_rows, val_rows = committed_workspace()
    metric = args.metric or cfg.retrieval.metric
    rng = np.random.default_rng([cfg.seed, 11])
    fit_rows = np.sort(rng.choice(train_rows, min(args.n, len(train_rows)), replace=False))
    categories = list(cfg.data.categories)
    variants = args.variants or sorted(p.stem for p in Path("metrics/eval").glob("*.json"))
    print(f"MedErr / Acc_π/6 / Top-1, class means over the default subset; fit: {len(fit_rows)} "
          f"training objects, validation: {len(val_rows)} held-out objects, no augmentation.\n")
    print("| Variant | fit | validation | test |\n|---|---|---|---|")
    for variant in variants:
        trained = load_regressor(Path("models/regressor") / variant, device, cfg.retrieval.index,
                                 metric)
        row = [_figures(_scored(predict_rows(trained, data, rows, cfg.regressor.batch_size, dtype,
                                             device), categories))
               for rows in (fit_rows, val_rows)]
        if metric == cfg.retrieval.metric:
            test = json.loads((Path("metrics/eval") / f"{variant}.json").read_text())
        else:
            test = evaluate_variant(trained, data, categories, cfg.regressor.batch_size, dtype, device,
                                   metric)[1]
        print(f"| {variant} | {row[0]} | {row[1]} | {_figures(test)} |")


if __name__ == "__main__":
    main()
