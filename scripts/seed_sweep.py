"""Stage II over several seeds: mean +- std of every variant the paper's claims compare, and each
claim called *holds*, *fails* or *tie*.

Reuses the committed pipeline's products up to Stage II's input (`data/prepared`, `data/bins`,
`data/targets`, `models/pretrain`: the dataset, embedding networks and shared initialisation of
params.yaml's seed) and retrains and evaluates only the regression networks with other seeds, so the
spread shown is that of Stage II training (init of the heads, batch order, augmentation). Seed
`params.seed` is read from `metrics/eval/`; other seeds are trained in `experiments/seeds/<seed>/` (the
committed inputs linked in, so that runs side by side keep their checkpoints and logs apart),
whose results are reused while params and data are unchanged (delete the folder after a code
change). A claim compares two variants on a figure: the difference of their means is called in the
paper's direction (*holds*) or against it (*fails*) only when it exceeds two standard errors of the
difference, sqrt(s_a^2 / n + s_b^2 / n); otherwise *tie*. Writes `reports/seed_sweep.md`, and
`reports/seed_sweep_per_category.md`: the pose of the two embedding claims' variants per category,
each difference called by the same rule (where a class-mean verdict comes from).

Run after `dvc repro`: `python scripts/seed_sweep.py --seeds 1 2 [--jobs 2]` (``--jobs``: runs side by side, each
in its own process on `device.workers` threads, so that they do not oversubscribe the cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from shapepose.atomic import atomic_path
from shapepose.config import Config, load_params, variant_of
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.reporting.claims import (CLAIMS, FIGURES, claims_table, figure, mean_std,
                                        per_category_table)
from shapepose.train.regressor import fingerprint
from target_probe import evaluate_on_test, retrain

#: The committed pipeline's products a seed run reads, linked into its folder.
LINKED = ("data/prepared", "data/bins", "data/targets", "models/pretrain")


def run_seed(base: Config, data: Prepared, seed: int, variant: str, root: Path) -> dict:
    """Train and evaluate ``variant`` with ``seed``; cached in ``root/<seed>/<variant>.json`` and
    reused only while the training fingerprint (params, data) is unchanged."""
    out = root / str(seed) / f"{variant}.json"
    cfg = dataclasses.replace(base, seed=seed)
    variant_of(cfg, variant)
    fp = fingerprint(cfg, variant, data)
    if out.is_file() and (cached := json.loads(out.read_text())).get("fingerprint") == fp:
        return cached["metrics"]
    # Each seed trains in its own folder, the committed inputs linked in: its checkpoints and
    # DVCLive staging (checkpoints/train_regressor/<variant>.*, under the working directory) stay
    # apart from those of the same variant's other seeds, which --jobs runs at the same time.
    seed_root = (root / str(seed)).resolve()
    retrain(cfg, variant, seed_root, LINKED)
    metrics = evaluate_on_test(seed_root / "models" / variant, cfg, data, cfg.retrieval.metric)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps({"fingerprint": fp, "metrics": metrics}, indent=2) + "\n")
    return metrics


def run_seed_here(seed: int, variant: str, root: Path) -> dict:
    """:func:`run_seed` in a worker process, which reads params and data itself."""
    return run_seed(load_params(), load_prepared("data/prepared"), seed, variant, root)


def run_all(base: Config, data: Prepared, seeds: list[int], variants: list[str], root: Path,
            jobs: int) -> dict[str, list[dict]]:
    """``variant -> [metrics of each seed]``, ``jobs`` runs at a time (each in its own process,
    on ``device.workers`` threads: the bytes of a run do not depend on ``jobs``)."""
    if jobs == 1:
        return {v: [run_seed(base, data, s, v, root) for s in seeds] for v in variants}
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {v: [pool.submit(run_seed_here, s, v, root) for s in seeds] for v in variants}
        return {v: [f.result() for f in fs] for v, fs in futures.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--variants", nargs="+", default=["full-b32", "entangled-b32", "noemb-b32",
                                                          "noemb-b1", "noemb-b576"])
    parser.add_argument("--root", type=Path, default=Path("experiments/seeds"))
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at once, each on device.workers threads (2 on 2 cores at workers 1)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    base = load_params()
    data = load_prepared("data/prepared")
    others = run_all(base, data, args.seeds, args.variants, args.root, args.jobs)
    results = {variant: [json.loads((Path("metrics/eval") / f"{variant}.json").read_text()),
                         *others[variant]] for variant in args.variants}
    seeds = [base.seed, *args.seeds]
    lines = [f"Stage II over seeds {seeds} (Stage I and the dataset from seed {base.seed}); class "
             "means on the default test set, mean ± std (n = {}).".format(len(seeds)), "",
             "| Variant | " + " | ".join(f[1] for f in FIGURES) + " | per seed (MedErr / Acc / Top-1) |",
             "|---|" + "---|" * (len(FIGURES) + 1)]
    for variant, runs in results.items():
        cells, per_seed = [], []
        for path, _, digits, _ in FIGURES:
            cells.append(mean_std(np.array([figure(r, path) for r in runs]), digits))
        for r in runs:
            per_seed.append(" / ".join(f"{figure(r, path):.{digits}f}" for path, _, digits, _ in FIGURES[:3]))
        lines.append(f"| {variant} | " + " | ".join(cells) + " | " + "; ".join(per_seed) + " |")
    lines += ["", f"The paper's claims over the {len(seeds)} seeds (gain: the difference of the means in "
              "the claim's favour; *holds* / *fails* only beyond two standard errors of the "
              "difference, else *tie*):", "", *claims_table(results)]
    with atomic_path("reports/seed_sweep.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    per_category = [f"Pose per category over seeds {seeds}, mean ± std (n = {len(seeds)}); gain in the "
                    "better variant's favour ± its standard error, called *holds* / *fails* beyond "
                    "two standard errors, else *tie*."]
    for claim, better, worse, figures in CLAIMS:
        on_retrieval = any(FIGURES[k][0][0] == "retrieval" for k in figures)   # the embedding's claims
        if better in results and worse in results and on_retrieval:
            per_category += ["", f"{claim}: {better} against {worse}", "",
                             *per_category_table(results, better, worse)]
    with atomic_path("reports/seed_sweep_per_category.md") as tmp:
        tmp.write_text("\n".join(per_category) + "\n")
    print("\n" + "\n".join(per_category))


if __name__ == "__main__":
    main()
