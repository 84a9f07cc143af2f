"""DVC stage `evaluate@<variant>`: predictions for every test instance and the protocol's metrics,
on the test split and, where ``prepare`` made one, on the appearance-shifted split (key ``shifted``).

A variant with an embedding retrieves under ``retrieval.metric`` (the headline ``retrieval.mean``;
``l2``, the paper's, in every profile); its embedding is searched under every other metric the
model directory holds too (``retrieval.by_embedding_<metric>``: L2 always, ``mahalanobis`` where
``train_regressor`` fitted it), beside ``retrieval.by_classifier``."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapepose.atomic import atomic_path, write_json
from shapepose.config import load_params, variant_of
from shapepose.data.prepared import load_prepared
from shapepose.errors import stage_main
from shapepose.evaluation.inference import load_regressor, other_searches
from shapepose.evaluation.protocol import evaluate_variant
from shapepose.geometry.pose_error import error_cdf
from shapepose.runtime import resolve_dtype, select_device, set_threads

PREPARED = Path("data/prepared")
SHIFTED = "shifted"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", help="a key of `variants` in params.yaml")
    args = parser.parse_args()
    cfg = load_params()
    row = variant_of(cfg, args.variant)
    set_threads(cfg.device.workers)
    device = select_device()
    model_dir = Path("models/regressor") / args.variant
    metric = cfg.retrieval.metric
    trained = load_regressor(model_dir, device, cfg.retrieval.index, metric)
    searches = other_searches(trained, model_dir, metric, device)
    dtype = resolve_dtype(cfg.device.precision, device)
    categories = list(cfg.data.categories)
    data = load_prepared(PREPARED)
    pred, metrics = evaluate_variant(trained, data, categories, cfg.regressor.batch_size, dtype, device,
                                     metric, searches)
    method = ("classifier" if row.embedding == "none" else
              "embedding" if cfg.retrieval.metric == "l2" else f"embedding ({cfg.retrieval.metric})")
    summary = {"variant": args.variant, "embedding": row.embedding, "bins": row.bins,
               "dataset": cfg.data.name, **metrics}
    summary["retrieval"] = {"method": method, **summary["retrieval"]}
    shifted = None
    if (PREPARED / SHIFTED / "instances.parquet").is_file():
        shifted, s_metrics = evaluate_variant(trained, load_prepared(PREPARED, SHIFTED), categories,
                                              cfg.regressor.batch_size, dtype, device, metric,
                                              searches)
        summary[SHIFTED] = {"n": s_metrics["n"], "pose": s_metrics["pose"],
                            "retrieval": {"method": method, **s_metrics["retrieval"]}}
    with atomic_path(Path("data/eval") / args.variant, directory=True) as tmp:
        pred.to_parquet(tmp / "predictions.parquet", index=False)
        if shifted is not None:
            shifted.to_parquet(tmp / f"{SHIFTED}_predictions.parquet", index=False)
    cdf_path = Path("metrics/eval/cdf") / f"{args.variant}.csv"
    with atomic_path(cdf_path) as tmp:
        error_cdf(pred.loc[pred["in_default"], "rot_err_deg"].to_numpy()).to_csv(tmp, index=False)
    write_json(Path("metrics/eval") / f"{args.variant}.json", summary)
    for name, figures in (("test", summary), (SHIFTED, summary.get(SHIFTED))):
        if figures is not None:
            m = figures["pose"]["mean"]
            print(f"{args.variant} ({name}): MedErr {m['med_err_deg']:.1f}, Acc_pi/6 {m['acc_pi6']:.3f}, "
                  f"Top-1 {figures['retrieval']['mean']['top1']:.3f}")


if __name__ == "__main__":
    stage_main(main)
