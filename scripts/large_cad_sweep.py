"""Large CAD databases: the shape cross-entropy against the triplet ranking loss at 79 and 600 models.

Runs the pipeline's stage scripts for ``full-b32`` under ``--profile`` (``large``: a CPU-sized budget
with 50 procedural models per category; ``cpu``: the default run's budget, 20,000 training images,
with ``synth.models_per_category=50``; ``null`` gives PASCAL3D+'s 79) with ``embedding.shape_loss`` and
``regressor.shape_loss`` both ``ce`` or both ``triplet``, each in its own folder under ``--root``
(git-ignored ``experiments/``): one dataset and one shared initialisation (``pretrain``, which no
shape loss enters) per database size, shared by its two losses. A folder whose params and code are
unchanged is not run again (delete it after a change of code). Writes ``reports/large_cad.md``
(``reports/large_cad_<profile>.md`` for another profile): Top-1 (by the nearest embedding, the primary retrieval; by the
classifier where there is one), MedErr and Acc_pi/6 (class means, default test set), Stage I's
retrieval on rotated voxels, the training wall time (Stage I + Stage II) and the retrieval time per
query (the search of ``retrieval.index`` over the database, and the classifier's head).

Run: ``make sweep-large`` (``python scripts/large_cad_sweep.py [--profile P] [--threads N]
[-S key=value ...]``); ``--profile cpu`` takes about an hour on 2 cores.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
import yaml

from shapepose.atomic import atomic_path
from shapepose.compose import compose_params
from shapepose.config import from_container, validate
from shapepose.evaluation.inference import load_regressor
from shapepose.retrieval_index import nearest_shapes

ROOT = Path(__file__).resolve().parents[1]
VARIANT = "full-b32"
DATABASES = {"79": "null", "600": "50"}         # label -> synth.models_per_category
LOSSES = ("ce", "triplet")
DATA_STAGES = (("synthesize",), ("prepare",), ("voxelize",), ("rotation_bins", "32"), ("pretrain",))
DATA_PRODUCTS = ("data/synth", "data/synth_shifted", "data/prepared", "data/voxels", "data/bins",
                 "models/pretrain")
TRAIN_STAGES = (("train_embedding", "disentangled"), ("embed_targets", "disentangled"),
                ("train_regressor", VARIANT), ("evaluate", VARIANT))
QUERIES, BATCH = 1024, 64


def _code_digest() -> str:
    """A digest of the project's source, so that a changed code reruns a folder."""
    files = sorted((ROOT / "src").rglob("*.py")) + sorted((ROOT / "stages").glob("*.py"))
    return hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest()[:16]


def _run_stages(workdir: Path, params: dict, stages: tuple[tuple[str, ...], ...],
                threads: int) -> dict[str, float]:
    """Run ``stages`` (script and arguments) in ``workdir`` with ``params`` as its params.yaml;
    returns each stage's wall seconds. Reuses a finished run with the same params and code."""
    stamp = workdir / "done.json"
    key = hashlib.sha256(json.dumps([params, _code_digest()], sort_keys=True).encode()).hexdigest()
    if stamp.is_file() and (done := json.loads(stamp.read_text()))["key"] == key:
        return done["seconds"]
    (workdir / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
           "OPENBLAS_NUM_THREADS": str(threads)}
    seconds = {}
    for stage, *args in stages:
        tic = time.perf_counter()
        print(f"large_cad_sweep: {workdir.name}: {stage} {' '.join(args)}", flush=True)
        subprocess.run([sys.executable, str(ROOT / "stages" / f"{stage}.py"), *args], cwd=workdir,
                       env=env, check=True)
        seconds[stage] = time.perf_counter() - tic
    stamp.write_text(json.dumps({"key": key, "seconds": seconds}, indent=2) + "\n")
    return seconds


def _per_query_ms(fn, queries: torch.Tensor) -> float:
    """Milliseconds per query of ``fn`` over ``queries`` in batches of ``BATCH`` (best of 3)."""
    fn(queries[:BATCH])
    best = float("inf")
    for _ in range(3):
        tic = time.perf_counter()
        for start in range(0, len(queries), BATCH):
            fn(queries[start:start + BATCH])
        best = min(best, time.perf_counter() - tic)
    return best / len(queries) * 1e3


def retrieval_times(model_dir: Path, index: str) -> dict[str, float | str | None]:
    """Per-query milliseconds of the nearest-embedding search (through ``index``) and of the
    classifier head (None without one), on random queries of the right width."""
    trained = load_regressor(model_dir, torch.device("cpu"), index)
    decoder, model = trained.decoder, trained.model
    a, b = decoder.retrieval_slice
    generator = torch.Generator().manual_seed(0)
    queries = torch.randn(QUERIES, b - a, generator=generator)
    with torch.no_grad():
        search = _per_query_ms(lambda q: nearest_shapes(q, decoder.shape_index, 5), queries)
        head = None
        if model.shape_head is not None:
            features = torch.randn(QUERIES, model.shape_head.in_features, generator=generator)
            head = _per_query_ms(lambda f: torch.topk(torch.softmax(model.shape_head(f), 1), 5, 1),
                                 features)
    return {"index": decoder.shape_index.kind, "embedding_ms": search, "classifier_ms": head,
            "n_shapes": len(decoder.shape_index)}


def _link(path: Path, target: Path) -> None:
    """``path`` as a symbolic link to ``target``, replacing whatever else is there (a folder's own
    copy from an earlier layout of the sweep, a link elsewhere)."""
    if path.is_symlink() and Path(os.readlink(path)) == target:
        return
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to(target)


def run_database(label: str, models: str, root: Path, profile: str, threads: int,
                 extra: list[str]) -> list[dict]:
    """The dataset and shared initialisation of one database size, then both losses on it; one
    result row per loss."""
    base = [f"profile={profile}", f"synth.models_per_category={models}", f"device.workers={threads}",
            *extra]
    data_dir = root / label
    (data_dir / "data").mkdir(parents=True, exist_ok=True)
    data_seconds = _run_stages(data_dir, compose_params(base, ROOT / "conf"), DATA_STAGES, threads)
    rows = []
    for loss in LOSSES:
        overrides = [*base, f"embedding.shape_loss={loss}", f"regressor.shape_loss={loss}"]
        params = compose_params(overrides, ROOT / "conf")
        validate(from_container(params))
        workdir = root / f"{label}-{loss}"
        for product in DATA_PRODUCTS:
            _link(workdir / product, Path("..", "..", label, product))
        seconds = _run_stages(workdir, params, TRAIN_STAGES, threads)
        metrics = json.loads((workdir / "metrics" / "eval" / f"{VARIANT}.json").read_text())
        stage1 = json.loads((workdir / "metrics" / "embedding" / "disentangled.json").read_text())
        retrieval = metrics["retrieval"]
        rows.append({
            "models": label, "loss": loss, "n_shapes": stage1["n_shapes"],
            "top1": retrieval["mean"]["top1"],
            "top1_classifier": retrieval.get("by_classifier", {}).get("mean", {}).get("top1"),
            "med_err": metrics["pose"]["mean"]["med_err_deg"],
            "acc": metrics["pose"]["mean"]["acc_pi6"],
            "stage1_top1": stage1["shape_retrieval_rotated_top1"],
            "train_s": seconds["train_embedding"] + seconds["train_regressor"],
            "stage_s": {**data_seconds, **seconds},
            **retrieval_times(workdir / "models" / "regressor" / VARIANT, params["retrieval"]["index"]),
        })
    return rows


def _cell(value: float | None, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def table(rows: list[dict], profile: str, threads: int, extra: list[str]) -> str:
    """The Markdown report; the total counts each dataset's stages once."""
    data = {r["models"]: sum(r["stage_s"][s[0]] for s in DATA_STAGES) for r in rows}
    total_s = sum(data.values()) + sum(r["stage_s"][s[0]] for r in rows for s in TRAIN_STAGES)
    command = "make sweep-large" if not extra and threads == 2 and profile == "large" else (
        "python scripts/large_cad_sweep.py --profile {} --threads {}{}".format(
            profile, threads, "".join(f" -S {x}" for x in extra)))
    lines = [
        "# Large CAD databases: shape cross-entropy against the triplet ranking loss",
        "",
        f"`{command}` (profile `{profile}`, variant `{VARIANT}`; {threads} thread(s); total "
        f"{total_s / 60:.0f} min including the two datasets and initialisations). Class means on the default test set. "
        "Top-1 = retrieval by the nearest embedding (the primary retrieval); by classifier = the "
        "shape head, which the triplet networks do not have. Stage I Top-1 = retrieving rotated "
        "voxel models among the canonical-pose database with the Stage I network alone. Training = "
        "wall time of `train_embedding` + `train_regressor`; retrieval = per query, in batches of "
        f"{BATCH}, of the index search (`retrieval.index=auto`) and of the classifier head.",
        "",
        "| CAD models | shape loss | Top-1 ↑ | Top-1 by classifier ↑ | MedErr ↓ | Acc_π/6 ↑ | "
        "Stage I Top-1 ↑ | training (s) | retrieval, index (ms/query) | retrieval, classifier (ms/query) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['n_shapes']} | {r['loss']} | {_cell(r['top1'], 3)} | "
                     f"{_cell(r['top1_classifier'], 3)} | {_cell(r['med_err'], 1)} | {_cell(r['acc'], 3)} | "
                     f"{_cell(r['stage1_top1'], 3)} | {r['train_s']:.0f} | "
                     f"{r['embedding_ms']:.4f} ({r['index']}) | {_cell(r['classifier_ms'], 4)} |")
    lines += ["", "Wall seconds per stage:", "",
              "| CAD models | shape loss | " + " | ".join(rows[0]["stage_s"]) + " |",
              "|---|---|" + "---|" * len(rows[0]["stage_s"])]
    for r in rows:
        lines.append(f"| {r['n_shapes']} | {r['loss']} | "
                     + " | ".join(f"{s:.0f}" for s in r["stage_s"].values()) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="large", help="the conf/profile every run composes")
    parser.add_argument("--root", type=Path, help="default: experiments/large_cad[_<profile>]")
    parser.add_argument("--threads", type=int, default=2, help="device.workers and the BLAS threads")
    parser.add_argument("-S", dest="overrides", action="append", default=[],
                        help="a further Hydra override for every run, e.g. -S regressor.epochs=4")
    parser.add_argument("--out", type=Path, help="default: reports/large_cad[_<profile>].md")
    args = parser.parse_args()
    name = "large_cad" if args.profile == "large" else f"large_cad_{args.profile}"
    root, out = args.root or ROOT / "experiments" / name, args.out or ROOT / "reports" / f"{name}.md"
    torch.set_num_threads(args.threads)
    rows = [row for label, models in DATABASES.items()
            for row in run_database(label, models, root, args.profile, args.threads, args.overrides)]
    text = table(rows, args.profile, args.threads, args.overrides)
    with atomic_path(out) as tmp:
        tmp.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
