"""Two seed sweeps of one profile side by side (two hosts, two commits): every variant over the
seeds in each, the difference of the means with its standard error, and each claim's verdict in both.

Reads two `reports/seed_sweep.md` files as `scripts/seed_sweep.py` writes them: the per-seed column
of the variants table (MedErr / Acc_π/6 / Top-1 of each seed) and the claims table. A difference is
marked in bold beyond two standard errors, sqrt(s_a^2 / n_a + s_b^2 / n_b), the rule the claims use
(`shapepose.reporting.claims`). The means and spreads are those of the per-seed figures as the
reports round them (0.1°, 0.001), so they can differ from the reports' own by one in the last digit.
Prints Markdown.

Run: `python scripts/compare_sweeps.py A/seed_sweep.md B/seed_sweep.md [--names A B]`, e.g.
`python scripts/compare_sweeps.py reports/seed_sweep.md reports/hosts/intel-amx-bf16/seed_sweep.md
--names AMD Intel`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from shapepose.errors import DataError
from shapepose.reporting.claims import FIGURES, mean_std

SEED_FIGURES = FIGURES[:3]          # the per-seed column: MedErr / Acc_π/6 / Top-1
VARIANTS_HEADER = "| Variant |"
CLAIMS_HEADER = "| Claim | Better | Worse | Figure |"


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _per_seed(cell: str, where: str) -> np.ndarray:
    """``(seeds, 3)`` figures of a per-seed cell ``"a / b / c; a / b / c; ..."``."""
    try:
        seeds = [[float(v) for v in seed.split(" / ")] for seed in cell.split(";")]
    except ValueError as err:
        raise DataError(f"{where}: per-seed column {cell!r}: expected 'MedErr / Acc / Top-1' per "
                        "seed, separated by ';'") from err
    if any(len(seed) != len(SEED_FIGURES) for seed in seeds):
        raise DataError(f"{where}: per-seed column {cell!r}: expected {len(SEED_FIGURES)} figures per seed")
    return np.array(seeds)


def read_sweep(path: Path) -> tuple[dict[str, np.ndarray], dict[tuple[str, str], tuple[str, str]]]:
    """``variant -> (seeds, 3)`` per-seed figures, and ``(claim, figure) -> (gain ± SE, verdict)``,
    from one seed sweep report; a file without them is a :class:`DataError` naming it."""
    if not path.exists():        # a file, or a pipe: `<(git show REV:reports/seed_sweep.md)`
        raise DataError(f"{path}: not found (write it with `python scripts/seed_sweep.py`)")
    variants: dict[str, np.ndarray] = {}
    claims: dict[tuple[str, str], tuple[str, str]] = {}
    table = None
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.startswith("|"):
            table = None
        elif line.startswith(VARIANTS_HEADER) or line.startswith(CLAIMS_HEADER):
            table = "variants" if line.startswith(VARIANTS_HEADER) else "claims"
        elif table == "claims" and not line.startswith("|---"):
            cells = _cells(line)
            claims[(cells[0], cells[3])] = (cells[6], cells[7].strip("*"))
        elif table == "variants" and not line.startswith("|---"):
            cells = _cells(line)
            variants[cells[0]] = _per_seed(cells[-1], f"{path}:{number}")
    if not variants or not claims:
        raise DataError(f"{path}: no variants table or no claims table (expected the report "
                        "`scripts/seed_sweep.py` writes)")
    return variants, claims


def difference(a: np.ndarray, b: np.ndarray, digits: int) -> str:
    """``mean(b) - mean(a) ± SE``, in bold beyond two standard errors."""
    gain = b.mean() - a.mean()
    se = float(np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)))
    text = f"{gain:+.{digits}f} ± {se:.{digits}f}"
    return f"**{text}**" if abs(gain) > 2 * se else text


def comparison(a: Path, b: Path, names: tuple[str, str]) -> list[str]:
    """Markdown lines: the variants both sweeps ran, then the claims both decided."""
    variants_a, claims_a = read_sweep(a)
    variants_b, claims_b = read_sweep(b)
    titles = " / ".join(title.rstrip(" ↓↑") for _, title, _, _ in SEED_FIGURES)
    lines = [f"| variant | {names[0]} | {names[1]} | {names[1]} − {names[0]}: {titles} |",
             "|---|---|---|---|"]
    for variant in (v for v in variants_a if v in variants_b):
        x, y = variants_a[variant], variants_b[variant]
        cells = [" / ".join(mean_std(runs[:, k], fig[2]) for k, fig in enumerate(SEED_FIGURES))
                 for runs in (x, y)]
        diffs = " / ".join(difference(x[:, k], y[:, k], fig[2]) for k, fig in enumerate(SEED_FIGURES))
        lines.append(f"| {variant} | {cells[0]} | {cells[1]} | {diffs} |")
    lines += ["", f"| claim | figure | {names[0]}: gain ± SE | verdict | {names[1]}: gain ± SE | "
              "verdict |", "|---|---|---|---|---|---|"]
    for key in (k for k in claims_a if k in claims_b):
        (gain_a, call_a), (gain_b, call_b) = claims_a[key], claims_b[key]
        lines.append(f"| {key[0]} | {key[1]} | {gain_a} | {call_a} | {gain_b} | {call_b} |")
    return lines


def compare_main(doc: str, compare: Callable[[Path, Path, tuple[str, str]], list[str]],
                 what: str) -> None:
    """The command line of a comparison of two inputs (``A B [--names A B]``): prints the lines
    ``compare`` makes of them (this script's, ``compare_runs.py``'s)."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("a", type=Path, help=what)
    parser.add_argument("b", type=Path, help=what)
    parser.add_argument("--names", nargs=2, default=("A", "B"))
    args = parser.parse_args()
    print("\n".join(compare(args.a, args.b, tuple(args.names))))


def main() -> None:
    compare_main(__doc__, comparison, "a seed sweep report (reports/seed_sweep.md)")


if __name__ == "__main__":
    main()
