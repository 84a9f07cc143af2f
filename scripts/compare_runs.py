"""Two runs of one profile side by side (two kinds of CPU, two commits): each variant's test-set
class means, MedErr / Acc_π/6 / Top-1 by the L2 embedding search and by the classifier, in both,
and their difference.

Reads two folders of `evaluate`'s `metrics/eval/<variant>.json`, e.g. the committed run's and one
copied from a run on another host (`reports/hosts/<host>/eval/`). Prints Markdown.

Run: `python scripts/compare_runs.py metrics/eval reports/hosts/amd-zen3-fp32/eval --names Intel AMD`.
"""

from __future__ import annotations

import json
from pathlib import Path

from compare_sweeps import compare_main
from shapepose.errors import DataError

FIGURES = (("MedErr °", ("pose", "mean", "med_err_deg"), ".1f"),
           ("Acc_π/6", ("pose", "mean", "acc_pi6"), ".3f"),
           ("L2 Top-1", ("retrieval", "by_embedding_l2", "mean", "top1"), ".3f"),
           ("classifier Top-1", ("retrieval", "by_classifier", "mean", "top1"), ".3f"))


def read_figures(path: Path) -> dict[str, float | None]:
    """The :data:`FIGURES` of one evaluation (None where the variant has no such search)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: not an evaluation record: {err}") from err
    figures: dict[str, float | None] = {}
    for label, keys, _ in FIGURES:
        value = record
        for key in keys:
            value = value.get(key) if isinstance(value, dict) else None
        if value is None and keys[0] == "pose":
            raise DataError(f"{path}: no {'.'.join(keys)} (expected evaluate's metrics)")
        figures[label] = value
    return figures


def comparison(a: Path, b: Path, names: tuple[str, str]) -> list[str]:
    """Markdown lines: a row per variant found in both folders, every figure as ``a → b (Δ)``."""
    variants = sorted({p.stem for p in a.glob("*.json")} & {p.stem for p in b.glob("*.json")})
    if not variants:
        raise DataError(f"{a} and {b}: no variant evaluated in both")
    lines = [f"{names[0]} → {names[1]}, test-set class means:", "",
             "| variant | " + " | ".join(label for label, _, _ in FIGURES) + " |",
             "|---|" + "---|" * len(FIGURES)]
    for variant in variants:
        fa, fb = read_figures(a / f"{variant}.json"), read_figures(b / f"{variant}.json")
        cells = []
        for label, _, fmt in FIGURES:
            x, y = fa[label], fb[label]
            cells.append("–" if x is None or y is None
                         else f"{x:{fmt}} → {y:{fmt}} ({y - x:+{fmt}})")
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    compare_main(__doc__, comparison, "a folder of metrics/eval/<variant>.json")


if __name__ == "__main__":
    main()
