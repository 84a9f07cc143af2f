"""Does each trained regressor fit what it was trained on? Its figures on training objects beside
those on held-out validation images and on the default test set.

For every variant (default: all with `metrics/eval/<variant>.json`) the committed model predicts
`--n` objects drawn (seeded) from the rows it was trained on, and the validation rows held out of the
training split (`regressor.val_fraction`), all without augmentation, through the `evaluate` stage's
own prediction and metric code (default subset: not truncated, occluded or difficult; class means).
The test column is `metrics/eval/<variant>.json`'s. A network that cannot fit its training objects
needs steps or signal; one that fits them but not the validation images needs data. Prints a
Markdown table.

`--metric` retrieves by the embedding under another metric than `params.yaml`'s
`retrieval.metric` (`mahalanobis`: the one `train_regressor` fitted); the test column's Top-1 is
then the `evaluate` stage's search under that metric (`retrieval.by_embedding_<metric>`). A
variant without an embedding retrieves by its classifier under either.

`--json PATH` also writes the three columns' whole metrics dicts, ``{variant: {"fit", "validation",
"test"}}`` (what `scripts/regime_study.py collect` reads).

Run after `dvc repro`: `shapepose check fit [--variants full-b32 noemb-b32] [--n 1500]
[--metric mahalanobis] [--json fit.json]`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from shapepose.atomic import atomic_path
from shapepose.checks.workspace import EVAL, MODELS, CheckError, checked_variants, committed_workspace
from shapepose.data.instances import default_mask
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.evaluation.metrics import evaluate_predictions, size_groups
from shapepose.evaluation.protocol import predict_rows
from shapepose.retrieval_metric import METRICS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variants", nargs="+", help="default: every variant in metrics/eval/")
    parser.add_argument("--n", type=int, default=1500, help="training objects to score")
    parser.add_argument("--metric", choices=METRICS,
                        help="retrieval metric of the embedding (default: params.yaml's "
                             "retrieval.metric)")
    parser.add_argument("--json", type=Path, help="also write the metrics dicts to this file")


def scored(pred: pd.DataFrame, categories: list[str]) -> dict:
    """``evaluate``'s metrics of a predictions table."""
    pred["in_default"] = default_mask(pred)
    pred["size_group"] = size_groups(pred)
    return evaluate_predictions(pred, categories)


def figures(metrics: dict) -> str:
    """``MedErr / Acc_π/6 / Top-1`` (class means) of an ``evaluate`` metrics dict."""
    pose, top1 = metrics["pose"]["mean"], metrics["retrieval"]["mean"]["top1"]
    return f"{pose['med_err_deg']:.1f}° / {pose['acc_pi6']:.3f} / {top1:.3f}"


def committed_test_metrics(variant: str, trained: TrainedRegressor, metric: str,
                           headline: str) -> dict:
    """``metrics/eval/<variant>.json``, its Top-1 that of the search under ``metric`` (the headline
    is the search under ``headline``; a variant without an embedding has its classifier's only)."""
    metrics = json.loads((EVAL / f"{variant}.json").read_text())
    if metric == headline or trained.decoder.shape_db is None:
        return metrics
    key = f"by_embedding_{metric}"
    if key not in metrics["retrieval"]:
        raise CheckError(f"{EVAL / f'{variant}.json'}: no retrieval.{key}; rerun `dvc repro` "
                         f"(evaluate@{variant})")
    return {**metrics, "retrieval": metrics["retrieval"][key]}


def run(args: argparse.Namespace) -> None:
    ws = committed_workspace()
    cfg = ws.cfg
    variants = checked_variants(cfg, args.variants or sorted(p.stem for p in EVAL.glob("*.json")))
    if not variants:
        raise CheckError(f"no {EVAL}/*.json: run `dvc repro` first")
    for variant in variants:
        if not (EVAL / f"{variant}.json").is_file():
            raise CheckError(f"--variants {variant}: no {EVAL / f'{variant}.json'}; run `dvc repro`")
    metric = args.metric or cfg.retrieval.metric
    rng = np.random.default_rng([cfg.seed, 11])
    fit_rows = np.sort(rng.choice(ws.train_rows, min(args.n, len(ws.train_rows)), replace=False))
    categories = list(cfg.data.categories)
    print(f"MedErr / Acc_π/6 / Top-1, class means over the default subset; fit: {len(fit_rows)} "
          f"training objects, validation: {len(ws.val_rows)} held-out objects, no augmentation; "
          f"retrieval by the embedding under {metric}.\n")
    print("| Variant | fit | validation | test |\n|---|---|---|---|")
    columns = {}
    for variant in variants:
        trained = load_regressor(MODELS / variant, ws.device, cfg.retrieval.index, metric)
        fit, val = (scored(predict_rows(trained, ws.data, rows, cfg.regressor.batch_size, ws.dtype,
                                        ws.device), categories)
                    for rows in (fit_rows, ws.val_rows))
        test = committed_test_metrics(variant, trained, metric, cfg.retrieval.metric)
        columns[variant] = {"fit": fit, "validation": val, "test": test}
        print(f"| {variant} | {figures(fit)} | {figures(val)} | {figures(test)} |")
    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(columns, indent=2) + "\n")
