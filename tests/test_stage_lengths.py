"""``scripts/stage_lengths.py``: each training stage's validation curve, what its last interval
changes and what it costs, on a constructed run root in the files' real formats."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from scripts_module import load_script
from shapepose.errors import DataError


def _curve(path: Path, name: str, values: dict[int, float]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    rows = "".join(f"{step}\t{value}\n" for step, value in values.items())
    (path / f"{name}.tsv").write_text(f"step\t{name}\n{rows}")


def _root(tmp_path: Path) -> Path:
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(
        {"embedding": {"epochs": 30}, "pretrain": {"epochs": 4}, "regressor": {"epochs": 2}}))
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "stage_times.md").write_text(
        "| stage | runs | wall time (s) | training throughput |\n|---|---|---|---|\n"
        "| `train_embedding` | 1 | 3000 | 70 volumes/s (fp32) |\n| `pretrain` | 1 | 400 |  |\n"
        "| `train_regressor` | 2 | 1,000 |  |\n| all stages | 4 | 4400 | |\n")
    val = "plots/metrics/val"
    for name, values in (("pose_med_err_deg", {9: 60.0, 19: 30.0, 29: 20.0}),
                         ("pose_acc_pi6", {9: 0.2, 19: 0.5, 29: 0.6}),
                         ("shape_retrieval_rotated_top1", {9: 0.9, 19: 0.95, 29: 0.97})):
        _curve(tmp_path / "metrics/train/embedding/disentangled" / val, name, values)
    _curve(tmp_path / "metrics/train/pretrain" / val, "top1", {0: 0.2, 1: 0.3, 2: 0.4, 3: 0.4})
    for variant in ("full-b32", "noemb-b32"):
        for name in ("med_err_deg", "acc_pi6", "top1"):
            _curve(tmp_path / "metrics/train/regressor" / variant / val, name, {0: 0.5, 1: 0.75})
    return tmp_path


def test_each_figure_shows_its_last_interval_change_and_the_seconds_it_cost(tmp_path: Path) -> None:
    rows = load_script("stage_lengths").stage_rows(_root(tmp_path))
    by = {(stage, run, figure): (values, last, change, cost)
          for stage, run, figure, values, last, change, cost in rows}
    assert len(rows) == 3 + 1 + 2 * 3
    # Stage I: evaluated at epochs 10, 20, 30; 3,000 s for 30 epochs -> the last 10 cost 1,000 s.
    assert by[("`train_embedding`", "disentangled", "pose Acc_π/6")] == (
        "10: 0.2 · 20: 0.5 · 30: 0.6", "20→30", "+0.100", "1000")
    assert by[("`train_embedding`", "disentangled", "pose MedErr °")][2] == "-10.0"
    # pretrain: a plateau in the last epoch changes nothing, for 100 s.
    assert by[("`pretrain`", "–", "Top-1")][1:] == ("3→4", "+0.000", "100")
    # Stage II: two runs share the 1,000 s, two epochs each.
    assert by[("`train_regressor`", "noemb-b32", "Top-1")][1:] == ("1→2", "+0.250", "250")


def test_a_missing_curve_is_an_error_naming_it(tmp_path: Path) -> None:
    root = _root(tmp_path)
    missing = root / "metrics/train/pretrain/plots/metrics/val/top1.tsv"
    missing.unlink()
    with pytest.raises(DataError, match=str(missing)):
        load_script("stage_lengths").stage_rows(root)


def test_a_curve_not_in_dvclives_format_is_an_error_naming_it(tmp_path: Path) -> None:
    root = _root(tmp_path)
    bad = root / "metrics/train/regressor/full-b32/plots/metrics/val/top1.tsv"
    bad.write_text("epoch,top1\n0,0.5\n")
    with pytest.raises(DataError, match="expected a DVCLive curve"):
        load_script("stage_lengths").stage_rows(root)


def test_a_stage_without_any_runs_logs_is_an_error_naming_its_folder(tmp_path: Path) -> None:
    root = _root(tmp_path)
    shutil.rmtree(root / "metrics/train/regressor")
    with pytest.raises(DataError, match="metrics/train/regressor: no run's"):
        load_script("stage_lengths").stage_rows(root)
