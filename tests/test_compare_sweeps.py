"""``scripts/compare_sweeps.py``: two seed sweep reports, in the format ``scripts/seed_sweep.py``
writes (the committed ``reports/seed_sweep.md`` is one), side by side."""

from __future__ import annotations

from pathlib import Path

import pytest

from scripts_module import load_script
from shapepose.errors import DataError

COMMITTED = Path(__file__).parents[1] / "reports" / "seed_sweep.md"


def _shifted(text: str, variant: str, degrees: float) -> str:
    """The report with every seed's MedErr of ``variant`` raised by ``degrees``."""
    lines = []
    for line in text.splitlines():
        if line.startswith(f"| {variant} |"):
            cells = line.split("|")
            seeds = []
            for seed in cells[-2].split(";"):
                med, acc, top1 = seed.split(" / ")
                seeds.append(f"{float(med) + degrees:.1f} / {acc.strip()} / {top1.strip()}")
            cells[-2] = " " + "; ".join(seeds) + " "
            line = "|".join(cells)
        lines.append(line)
    return "\n".join(lines) + "\n"


def test_a_sweep_against_itself_differs_by_nothing_and_keeps_every_verdict() -> None:
    check = load_script("compare_sweeps")
    variants, claims = check.read_sweep(COMMITTED)
    assert {"full-b32", "noemb-b32", "noemb-b1"} <= set(variants)
    assert all(runs.shape[1] == 3 and len(runs) >= 2 for runs in variants.values())
    assert claims[("32 bins beat 1 bin (pose)", "MedErr ↓")][1] in ("holds", "fails", "tie")
    lines = check.comparison(COMMITTED, COMMITTED, ("A", "B"))
    rows = [line for line in lines if line.startswith("| full-b32 |")]
    assert rows and "**" not in rows[0] and "+0.0 ± " in rows[0]
    claim_rows = [line for line in lines if line.startswith("| 32 bins beat 1 bin")]
    assert len(claim_rows) == 2
    for row in claim_rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2] == cells[4] and cells[3] == cells[5]


def test_a_shift_far_beyond_the_seeds_spread_is_marked_and_a_small_one_is_not(tmp_path: Path) -> None:
    """Every seed of noemb-b32 10° worse in the second report: a bold +10.0; 0.1° worse: plain."""
    check = load_script("compare_sweeps")
    far, near = tmp_path / "far.md", tmp_path / "near.md"
    far.write_text(_shifted(COMMITTED.read_text(), "noemb-b32", 10.0))
    near.write_text(_shifted(COMMITTED.read_text(), "noemb-b32", 0.1))
    row = next(line for line in check.comparison(COMMITTED, far, ("A", "B"))
               if line.startswith("| noemb-b32 |"))
    assert "**+10.0 ± " in row
    row = next(line for line in check.comparison(COMMITTED, near, ("A", "B"))
               if line.startswith("| noemb-b32 |"))
    assert row.split("|")[4].strip().startswith("+0.1 ± ") and "**" not in row


def test_a_file_that_is_not_a_sweep_report_is_named(tmp_path: Path) -> None:
    check = load_script("compare_sweeps")
    other = tmp_path / "stage_times.md"
    other.write_text("| stage | runs |\n|---|---|\n| `synthesize` | 1 |\n")
    with pytest.raises(DataError, match="stage_times.md: no variants table"):
        check.read_sweep(other)
    broken = tmp_path / "broken.md"
    lines = COMMITTED.read_text().splitlines()
    row = next(i for i, line in enumerate(lines) if line.startswith("| noemb-b1 |"))
    lines[row] = lines[row].rsplit("|", 2)[0] + "| 31.5 / 0.500; 32.6 / 0.500 / 0.589 |"
    broken.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=f"broken.md:{row + 1}: per-seed column .*3 figures per seed"):
        check.read_sweep(broken)
    with pytest.raises(DataError, match="missing.md: not found"):
        check.read_sweep(tmp_path / "missing.md")
