"""Checks shared by the reader tests: a row of the instance table against the 1-based annotation
it was read from."""

from __future__ import annotations


def assert_row_is_the_annotation(row: object, expected: dict, offsets: dict[str, int]) -> None:
    """0-based exclusive box, 0-based principal point and ``cad_index``, and ``shape_id`` = the
    category's offset in the CAD database + ``cad_index``."""
    xmin, ymin, xmax, ymax = expected["bbox"]
    assert (row.x1, row.y1, row.x2, row.y2) == (xmin - 1, ymin - 1, xmax, ymax)
    assert (row.px, row.py) == (expected["px"] - 1, expected["py"] - 1)
    assert row.cad_index == expected["cad_index"] - 1
    assert row.shape_id == offsets[row.category] + row.cad_index
