"""What each training stage's last epochs buy on validation, and what they cost: from a run's
DVCLive validation curves (`metrics/train/**/plots/metrics/val/*.tsv`), its `params.yaml` (the
epochs) and its `reports/stage_times.md` (each stage's wall time).

For every run of Stage I (`train_embedding`), `pretrain` and Stage II (`train_regressor`), the
validation figures at each evaluated epoch, the change over the last evaluation interval and the
seconds that interval costs (the stage's wall time / its runs / its epochs, times the interval's
epochs). A stage whose last interval still moves its figures is not one to shorten for free; how
much a shorter stage costs downstream is a separate, trained question. Prints Markdown.

Run: `python scripts/stage_lengths.py [--root .]` (a pipeline's root after `dvc repro`).
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path

import yaml

from shapepose.errors import DataError

CURVES = "plots/metrics/val"


@dataclass(frozen=True)
class Stage:
    """A training stage: its name in the stage times, its params section (``epochs``), the folder
    of its DVCLive logs (one subfolder a run, or with ``one_run`` the folder itself) and the
    validation figures to read (file stem -> label)."""

    name: str
    params: str
    logs: str
    figures: dict[str, str]
    one_run: bool = False


STAGES = (
    Stage("train_embedding", "embedding", "metrics/train/embedding",
          {"pose_med_err_deg": "pose MedErr °", "pose_acc_pi6": "pose Acc_π/6",
           "shape_retrieval_rotated_top1": "shape Top-1 (rotated)"}),
    Stage("pretrain", "pretrain", "metrics/train/pretrain", {"top1": "Top-1"}, one_run=True),
    Stage("train_regressor", "regressor", "metrics/train/regressor",
          {"med_err_deg": "MedErr °", "acc_pi6": "Acc_π/6", "top1": "Top-1"}),
)


def read_curve(path: Path) -> list[tuple[int, float]]:
    """``(epoch, value)`` pairs (1-based epochs) of a DVCLive ``step<TAB>value`` file."""
    if not path.exists():
        raise DataError(f"{path}: no such validation curve (run `dvc repro` first)")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh, delimiter="\t"))
    if not rows or rows[0][0] != "step" or len(rows) < 2:
        raise DataError(f"{path}: expected a DVCLive curve, a 'step' header and one row an epoch")
    try:
        return [(int(step) + 1, float(value)) for step, value in rows[1:]]
    except ValueError as err:
        raise DataError(f"{path}: a row is not 'step<TAB>value': {err}") from err


def read_stage_seconds(path: Path) -> dict[str, tuple[int, float]]:
    """``stage -> (runs, wall seconds)`` of a stage times table (``scripts/repro.py --out``)."""
    if not path.exists():
        raise DataError(f"{path}: no stage times (`make repro REPRO_FLAGS=\"--out {path}\"` writes them)")
    times = {}
    for line in path.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].startswith("`") and cells[1].isdigit():
            times[cells[0].strip("`")] = (int(cells[1]), float(cells[2].replace(",", "")))
    return times


def _change(delta: float) -> str:
    """A change of a fraction to 0.001, of degrees (beyond 1) to 0.1."""
    return f"{delta:+.3f}" if abs(delta) < 1 else f"{delta:+.1f}"


def stage_rows(root: Path) -> list[list[str]]:
    """One row per (stage, run, figure): the figure at each evaluated epoch, its change over the
    last interval and that interval's seconds."""
    params = yaml.safe_load((root / "params.yaml").read_text())
    times = read_stage_seconds(root / "reports" / "stage_times.md")
    rows = []
    for stage in STAGES:
        epochs = int(params[stage.params]["epochs"])
        if stage.name not in times:
            raise DataError(f"{root / 'reports' / 'stage_times.md'}: no row for `{stage.name}`")
        runs, seconds = times[stage.name]
        per_epoch = seconds / runs / epochs
        logs = root / stage.logs
        runs = [""] if stage.one_run else sorted(p.relative_to(logs).parts[0]
                                                 for p in logs.glob(f"*/{CURVES}"))
        if not runs:
            raise DataError(f"{logs}: no run's {CURVES}/ (run `dvc repro` first)")
        for run in runs:
            for stem, label in stage.figures.items():
                curve = read_curve(logs / run / CURVES / f"{stem}.tsv")
                values = " · ".join(f"{e}: {v:.3g}" for e, v in curve)
                if len(curve) > 1:
                    (e0, v0), (e1, v1) = curve[-2], curve[-1]
                    last, gain, cost = f"{e0}→{e1}", _change(v1 - v0), f"{per_epoch * (e1 - e0):.0f}"
                else:
                    last = gain = cost = "–"
                rows.append([f"`{stage.name}`", run or "–", label, values, last, gain, cost])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("."), help="the pipeline's root")
    args = parser.parse_args()
    print("| stage | run | validation figure | by epoch | last interval | change | its seconds |")
    print("|---|---|---|---|---|---|---|")
    for row in stage_rows(args.root):
        print("| " + " | ".join(row) + " |")
    print("\nits seconds = the stage's wall time / its runs / its epochs x the interval's epochs "
          "(reports/stage_times.md).")


if __name__ == "__main__":
    main()
