"""Checks shared by the reader tests: a row of the instance table against the 1-based annotation
it was read from, and parallel reading against serial reading."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from shapepose.data import instances


def assert_row_is_the_annotation(row: object, expected: dict, offsets: dict[str, int]) -> None:
    """0-based exclusive box, 0-based principal point and ``cad_index``, and ``shape_id`` = the
    category's offset in the CAD database + ``cad_index``."""
    xmin, ymin, xmax, ymax = expected["bbox"]
    assert (row.x1, row.y1, row.x2, row.y2) == (xmin - 1, ymin - 1, xmax, ymax)
    assert (row.px, row.py) == (expected["px"] - 1, expected["py"] - 1)
    assert row.cad_index == expected["cad_index"] - 1
    assert row.shape_id == offsets[row.category] + row.cad_index


def assert_parallel_reading_is_serial_reading(load: Callable, root: Path, categories: list[str],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """``load(root, categories, workers=2)`` (a reader's ``load_instances_with_report``) gives
    the table and report of one worker, with chunks small enough that the pool is really used."""
    table, report = load(root, categories)
    monkeypatch.setattr(instances, "READ_CHUNK", 2)
    parallel, parallel_report = load(root, categories, workers=2)
    pd.testing.assert_frame_equal(parallel, table)
    assert parallel_report.as_dict() == report.as_dict()
