"""The instance table's shared vocabulary: the rotation columns, the flags and the default set.

One row per annotated object (see :mod:`shapepose.data.pascal3d`). The ground-truth rotation
(CAD -> camera) is stored row-major as ``r00..r22`` (a prediction as ``p00..p22``); the ``default`` set, the paper's main test set,
is the objects that are neither truncated, occluded nor difficult.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

ROTATION_COLUMNS: list[str] = [f"r{i}{j}" for i in range(3) for j in range(3)]
# The predicted rotation in the ``evaluate`` stage's predictions table, in the same order.
PRED_ROTATION_COLUMNS: list[str] = [f"p{name[1:]}" for name in ROTATION_COLUMNS]
FLAG_COLUMNS: tuple[str, ...] = ("truncated", "occluded", "difficult")


def default_mask(rows: Mapping[str, Any]) -> np.ndarray:
    """True where an object is in the default set (not truncated, occluded or difficult).

    ``rows`` is a table (or a single record) with the three flag columns; the result has their shape
    (a 0-d array for a single record).
    """
    flagged = np.zeros(np.shape(rows[FLAG_COLUMNS[0]]), dtype=bool)
    for name in FLAG_COLUMNS:
        flagged |= np.asarray(rows[name], dtype=bool)
    return ~flagged
