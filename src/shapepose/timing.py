"""Timings of stage runs (throughput, seconds), kept apart from everything DVC compares.

Timings differ between identical runs, so they are written to ``logs/timing/<stage>/<name>.json``
(git-ignored, no DVC out) instead of the metrics and plots: an identical rerun then leaves
``dvc.lock``, ``metrics/`` and ``reports/`` byte for byte unchanged. ``scripts/repro.py --out``
reads them into the stage-time table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shapepose.atomic import write_json

TIMING_ROOT = Path("logs/timing")


def timing_path(stage: str, name: str) -> Path:
    """The timing file of one run of ``stage`` (``name``: its foreach item, or the stage name)."""
    return TIMING_ROOT / stage / f"{name}.json"


def write_timing(stage: str, name: str, values: dict[str, Any]) -> Path:
    """Write the timing values of one run; returns the path."""
    path = timing_path(stage, name)
    write_json(path, {"stage": stage, "name": name, **values})
    return path
