"""The paper's claims by regime, through DVC's experiment queue (``docs/regimes.md``).

Each point (:class:`shapepose.reporting.regimes.Point`: images per CAD model, regime, seed) is one
experiment, ``r<level>-<regime>-s<seed>``, that runs the pipeline up to the claim variants'
evaluation under the point's ``-S`` overrides; the seed reseeds the whole pipeline (dataset, Stage I,
``pretrain``, Stage II), and DVC's run cache shares what two points have in common (a seed's
Stage I between regimes).

- ``queue``: ``dvc exp run --queue`` for every point asked for that is not collected, not an
  experiment already and not waiting or running in the queue (a finished point is never run
  again; a failed one is queued again); then ``dvc queue start -j 2``.
- ``collect``: each finished study experiment not yet collected (or, with ``--workspace NAME``, the
  workspace itself, e.g. the committed default run as ``r400-cpu-s0``) is checked out in a git
  worktree sharing this repository's DVC cache; its test metrics and ``shapepose check fit``
  columns go to ``reports/regime_study/<name>.json``.
- ``gradients``: the same checkout of each collected point without it (or the workspace, with
  ``--workspace NAME``) runs ``shapepose check gradients`` on the claim variants with an
  embedding and adds it to the point's record.
- ``report``: ``reports/claims_by_regime.md`` and ``reports/figures/claims_by_regime.png`` from
  the collected points.

Run from the project root of a ``dvc repro``'d workspace: ``python scripts/regime_study.py queue
--levels 25 --regimes cpu long --seeds 0 1 2``, ``dvc queue start -j 2``, then ``python
scripts/regime_study.py collect``, ``gradients`` and ``report``; ``dvc exp show`` lists the points.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import yaml

from shapepose.atomic import atomic_path
from shapepose.reporting.regimes import (LEVELS, REGIMES, STUDY_VARIANTS, Point, params_mismatch,
                                         pending, write_report)

POINTS = Path("reports/regime_study")
TABLE = Path("reports/claims_by_regime.md")
FIGURE = Path("reports/figures/claims_by_regime.png")
TARGETS = [f"evaluate@{v}" for v in STUDY_VARIANTS]
#: What ``collect`` reads of an experiment, and what ``gradients`` reads besides.
FIT_OUTPUTS = ["prepare", *(f"train_regressor@{v}" for v in STUDY_VARIANTS)]
GRADIENT_OUTPUTS = [*FIT_OUTPUTS, "pretrain", "embed_targets"]
EMBEDDING_VARIANTS = [v for v in STUDY_VARIANTS if not v.startswith("noemb")]
BIN = Path(sys.executable).parent


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    """Run ``cmd`` (this environment's executables first on PATH); its stdout, or exit with its
    stderr."""
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"{' '.join(cmd)} (in {cwd or Path.cwd()}): exit {done.returncode}\n"
                 f"{done.stdout[-2000:]}{done.stderr[-4000:]}")
    return done.stdout


def experiments() -> dict[str, str]:
    """Every experiment of this repository by name -> its commit (``refs/exps``)."""
    refs = _run(["git", "for-each-ref", "refs/exps", "--format=%(refname) %(objectname)"])
    return {ref.rsplit("/", 1)[1]: sha for ref, sha in
            (line.split() for line in refs.splitlines()) if not ref.startswith("refs/exps/celery")}


def queued() -> set[str]:
    """The names of the experiments waiting in or running in DVC's queue (a failed one may be
    queued again)."""
    rows = re.findall(r"^[0-9a-f]{7,}\s+(\S+)\s.*\s(\S+)\s*$", _run(["dvc", "queue", "status"]), re.M)
    return {name for name, status in rows if status in ("Queued", "Running")}


def collected() -> set[str]:
    return {p.stem for p in POINTS.glob("*.json")}


def queue(args: argparse.Namespace) -> None:
    points = [Point(level, regime, seed) for level in args.levels for regime in args.regimes
              for seed in args.seeds]
    for point in pending(points, collected(), set(experiments()) | queued()):
        cmd = ["dvc", "exp", "run", "--queue", "--name", point.name]
        for key, value in point.overrides().items():
            cmd += ["-S", f"{key}={value}"]
        print(" ".join(cmd + TARGETS))
        if not args.dry_run:
            _run(cmd + TARGETS)


def summary(metrics: dict) -> dict:
    """What the report reads of a metrics dict: the class means and pooled figures of pose and of
    each search (the per-category and subset tables stay in the experiment)."""
    retrieval = metrics["retrieval"]
    return {"pose": {k: metrics["pose"][k] for k in ("mean", "pooled")},
            "retrieval": {"method": retrieval.get("method"), "mean": retrieval["mean"],
                          "pooled": retrieval["pooled"],
                          **{k: {"mean": v["mean"]} for k, v in retrieval.items()
                             if k.startswith("by_")}}}


def collect_point(root: Path, name: str, n: int) -> dict:
    """The record of the experiment checked out in ``root``: its params, measured training
    objects per model, and the claim variants' test metrics and fit columns."""
    params = yaml.safe_load((root / "params.yaml").read_text())
    variants = [v for v in STUDY_VARIANTS if (root / "metrics/eval" / f"{v}.json").is_file()]
    columns = check_json(root, "fit", variants, n)
    counts = json.loads((root / "metrics/prepare.json").read_text())
    point = Point.parse(name)
    return {"name": name, "level": point.level if point else None,
            "regime": point.regime if point else None, "seed": params["seed"],
            "images_per_model": round(counts["n_train"] / counts["n_shapes"], 1),
            "params": {"synth.train_images": params["synth"]["train_images"],
                       **{k: params["regressor"][k.split(".")[1]]
                          for k in ("regressor.backbone", "regressor.image_size", "regressor.epochs")}},
            **{column: {v: summary(columns[v][column]) for v in variants}
               for column in ("test", "fit", "validation")}}


def write_record(name: str, record: dict) -> None:
    """Write the point ``name``'s record to ``reports/regime_study/<name>.json``, atomically."""
    with atomic_path(POINTS / f"{name}.json") as tmp:
        tmp.write_text(json.dumps(record, indent=2) + "\n")


def save(record: dict) -> None:
    write_record(record["name"], record)
    print(f"collected {record['name']}: " + ", ".join(
        f"{v} {m['pose']['mean']['med_err_deg']:.1f}° / {m['pose']['mean']['acc_pi6']:.3f} / "
        f"{m['retrieval']['mean']['top1']:.3f}" for v, m in record["test"].items()))


@contextlib.contextmanager
def checked_out(name: str, sha: str, targets: list[str]) -> Iterator[Path]:
    """Experiment ``sha`` (the point ``name``) in a git worktree sharing this repository's DVC
    cache, with the outputs of ``targets`` checked out; removed afterwards."""
    point = Point.parse(name)
    params = yaml.safe_load(_run(["git", "show", f"{sha}:params.yaml"]))
    if wrong := params_mismatch(point, params):
        sys.exit(f"experiment {name} ({sha[:7]}) is not the point its name says: {'; '.join(wrong)}")
    cache = Path(_run(["dvc", "cache", "dir"]).strip()).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / name
        _run(["git", "worktree", "add", "--detach", str(tree), sha])
        try:
            _run(["dvc", "config", "--local", "cache.dir", str(cache)], cwd=tree)
            _run(["dvc", "config", "--local", "cache.type", "hardlink,copy"], cwd=tree)
            _run(["dvc", "checkout", *targets], cwd=tree)
            yield tree
        finally:
            _run(["git", "worktree", "remove", "--force", str(tree)])


def check_json(root: Path, check: str, variants: Sequence[str], n: int) -> dict:
    """What ``shapepose check <check> --variants ... --n N --json`` writes, run in ``root``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{check}.json"
        _run(["shapepose", "check", check, "--variants", *variants, "--n", str(n), "--json",
              str(out)], cwd=root)
        return json.loads(out.read_text())


def collect(args: argparse.Namespace) -> None:
    if args.workspace:
        if (point := Point.parse(args.workspace)) and (
                wrong := params_mismatch(point, yaml.safe_load(Path("params.yaml").read_text()))):
            sys.exit(f"the workspace is not {args.workspace}: {'; '.join(wrong)}")
        save(collect_point(Path.cwd(), args.workspace, args.n))
        return
    done = collected()
    for name, sha in sorted(experiments().items()):
        if Point.parse(name) and name not in done:
            with checked_out(name, sha, FIT_OUTPUTS) as tree:
                save(collect_point(tree, name, args.n))


def gradients(args: argparse.Namespace) -> None:
    """Add ``shapepose check gradients`` to each collected point that lacks it (the point's
    experiment checked out, or the workspace for ``--workspace NAME``)."""
    records = {p.stem: json.loads(p.read_text()) for p in sorted(POINTS.glob("*.json"))}
    todo = [args.workspace] if args.workspace else [n for n, r in records.items() if "gradients" not in r]
    shas = experiments()
    for name in todo:
        if name not in records:
            sys.exit(f"{POINTS / f'{name}.json'}: not collected (run `collect` first)")
        if name == args.workspace:
            measured = check_json(Path.cwd(), "gradients", EMBEDDING_VARIANTS, args.n)
        elif name in shas:
            with checked_out(name, shas[name], GRADIENT_OUTPUTS) as tree:
                measured = check_json(tree, "gradients", EMBEDDING_VARIANTS, args.n)
        else:
            print(f"{name}: no experiment of that name here; skipped")
            continue
        write_record(name, {**records[name], "gradients": measured})
        print(f"{name}: gradients of {measured['objects']} training objects")


def report(args: argparse.Namespace) -> None:
    records = [json.loads(p.read_text()) for p in sorted(POINTS.glob("*.json"))]
    write_report([r for r in records if r["level"] is not None], TABLE, FIGURE)
    print(f"wrote {TABLE} and {FIGURE} from {len(records)} points")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    q = sub.add_parser("queue", help="queue the points not yet run")
    q.add_argument("--levels", type=int, nargs="+", choices=sorted(LEVELS), default=sorted(LEVELS))
    q.add_argument("--regimes", nargs="+", choices=sorted(REGIMES), default=sorted(REGIMES))
    q.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    q.add_argument("--dry-run", action="store_true", help="print the commands only")
    c = sub.add_parser("collect", help="collect the finished points")
    c.add_argument("--workspace", metavar="NAME", help="collect the workspace itself as NAME")
    c.add_argument("--n", type=int, default=1500, help="training objects of the fit column")
    g = sub.add_parser("gradients", help="add the loss terms' gradients to the collected points")
    g.add_argument("--workspace", metavar="NAME", help="measure the workspace itself as NAME")
    g.add_argument("--n", type=int, default=512, help="training objects to differentiate on")
    sub.add_parser("report", help="write the report and the figure")
    args = parser.parse_args(argv)
    {"queue": queue, "collect": collect, "gradients": gradients, "report": report}[args.command](args)


if __name__ == "__main__":
    if shutil.which("dvc", path=str(BIN)) is None:
        sys.exit(f"no dvc in {BIN}: run from the project's virtual environment (make venv)")
    main()
