"""``scripts/compare_runs.py``: two folders of ``evaluate``'s records side by side, on the
committed run's records and a copy with known changes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from scripts_module import load_script
from shapepose.errors import DataError

COMMITTED = Path(__file__).parents[1] / "metrics" / "eval"


def _copy(tmp_path: Path, variants: tuple[str, ...]) -> Path:
    out = tmp_path / "b"
    out.mkdir()
    for variant in variants:
        shutil.copy(COMMITTED / f"{variant}.json", out / f"{variant}.json")
    return out


def test_a_run_against_a_changed_copy_shows_each_change_and_no_search_a_variant_lacks(tmp_path: Path) -> None:
    b = _copy(tmp_path, ("full-b32", "noemb-b32"))
    record = json.loads((b / "full-b32.json").read_text())
    before = record["pose"]["mean"]["med_err_deg"]
    record["pose"]["mean"]["med_err_deg"] = before + 2.0
    (b / "full-b32.json").write_text(json.dumps(record))
    lines = load_script("compare_runs").comparison(COMMITTED, b, ("A", "B"))
    rows = {line.split(" | ")[0].strip("| "): line for line in lines if line.startswith("| ")}
    assert set(rows) == {"variant", "full-b32", "noemb-b32"}       # only variants in both
    assert f"{before:.1f} → {before + 2.0:.1f} (+2.0)" in rows["full-b32"]
    cells = rows["noemb-b32"].strip("| ").split(" | ")[1:]
    assert cells[2] == "–"                                       # no embedding: no L2 search
    assert all(c.endswith(("(+0.0)", "(+0.000)")) for c in cells[:2] + cells[3:])


def test_a_record_without_pose_figures_is_an_error_naming_it(tmp_path: Path) -> None:
    b = _copy(tmp_path, ("full-b32",))
    (b / "full-b32.json").write_text(json.dumps({"variant": "full-b32"}))
    with pytest.raises(DataError, match=r"full-b32.json: no pose.mean.med_err_deg"):
        load_script("compare_runs").comparison(COMMITTED, b, ("A", "B"))


def test_folders_without_a_common_variant_are_an_error(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(DataError, match="no variant evaluated in both"):
        load_script("compare_runs").comparison(COMMITTED, tmp_path / "b", ("A", "B"))
