"""The paper's published numbers on PASCAL3D+, typed in from its tables.

Tables 1 and 2 carry per-category values and the mean the paper prints; the report tables put these
rows beside our own and recompute every mean from the per-category values, so a printed mean that
does not follow from its row (the paper's StarMap footnote) shows. Tables 3 and 4 only print means.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

from shapepose.categories import CATEGORIES

DATASET = "PASCAL3D+"


@dataclass(frozen=True)
class CategoryRow:
    """One method's per-category values of one metric, with the mean the paper prints."""

    method: str
    values: Mapping[str, float]
    printed_mean: float


@dataclass(frozen=True)
class AblationRow:
    """One row of Table 3: a method setting (embedding, bin count) and its mean metrics."""

    method: str
    embedding: str | None
    bins: int | None
    med_err_deg: float
    acc_pi6: float


@dataclass(frozen=True)
class ErrorAnalysisRow:
    """One setting of Table 4 ("Ours"): retrieval Top-1 and pose metrics on a test subset."""

    top1: float
    med_err_deg: float
    acc_pi6: float


def _row(method: str, values: tuple[float, ...], printed_mean: float) -> CategoryRow:
    if len(values) != len(CATEGORIES):
        raise ValueError(f"{method}: {len(values)} values for {len(CATEGORIES)} categories")
    return CategoryRow(method, MappingProxyType(dict(zip(CATEGORIES, values))), printed_mean)


GRABNER = "Grabner et al."
STARMAP = "StarMap"
OURS = "Ours"
OURS_NO_EMBEDDING = "Ours w/o embedding"
OURS_NO_DISENTANGLING = "Ours w/o disentangling"

# Table 1, category-agnostic group, MedErr (degrees, lower is better).
POSE_MED_ERR: tuple[CategoryRow, ...] = (
    _row(GRABNER, (10.9, 12.2, 23.4, 9.3, 3.4, 5.2, 15.9, 16.2, 12.2, 11.6, 6.3, 11.2), 11.5),
    _row(STARMAP, (10.1, 14.5, 30.0, 9.1, 3.1, 6.5, 11.0, 23.7, 14.1, 11.1, 7.4, 13.0), 12.8),
    _row(OURS, (10.0, 13.8, 21.1, 7.5, 2.8, 4.8, 11.4, 10.5, 12.9, 9.9, 5.4, 13.2), 10.3),
)

# Table 1, category-agnostic group, Acc_pi/6 (higher is better).
POSE_ACC_PI6: tuple[CategoryRow, ...] = (
    _row(GRABNER, (0.80, 0.82, 0.57, 0.90, 0.97, 0.94, 0.72, 0.67, 0.90, 0.80, 0.82, 0.85), 0.8133),
    _row(STARMAP, (0.82, 0.86, 0.50, 0.92, 0.97, 0.92, 0.79, 0.62, 0.88, 0.92, 0.77, 0.83), 0.8167),
    _row(OURS, (0.82, 0.84, 0.58, 0.93, 0.97, 0.91, 0.79, 0.76, 0.86, 0.90, 0.83, 0.83), 0.8358),
)

# Table 2, Top-1 retrieval accuracy with ground-truth boxes (higher is better).
RETRIEVAL_TOP1: tuple[CategoryRow, ...] = (
    _row(GRABNER, (0.48, 0.31, 0.60, 0.41, 0.78, 0.41, 0.29, 0.19, 0.43, 0.36, 0.65, 0.61), 0.460),
    _row(OURS_NO_EMBEDDING,
         (0.66, 0.50, 0.76, 0.51, 0.72, 0.51, 0.37, 0.52, 0.63, 0.33, 0.50, 0.66), 0.557),
    _row(OURS_NO_DISENTANGLING,
         (0.70, 0.55, 0.75, 0.54, 0.73, 0.54, 0.32, 0.52, 0.62, 0.51, 0.54, 0.59), 0.576),
    _row(OURS, (0.64, 0.55, 0.77, 0.57, 0.75, 0.51, 0.39, 0.67, 0.63, 0.38, 0.53, 0.72), 0.592),
)

# Table 3, pose ablation (class means); embedding None = another method.
POSE_ABLATION: tuple[AblationRow, ...] = (
    AblationRow(GRABNER, None, None, 11.5, 0.8133),
    AblationRow(OURS_NO_EMBEDDING, "none", 1, 14.1, 0.7787),
    AblationRow(OURS_NO_EMBEDDING, "none", 8, 12.5, 0.8043),
    AblationRow(OURS_NO_EMBEDDING, "none", 32, 11.0, 0.8130),
    AblationRow(OURS_NO_EMBEDDING, "none", 72, 11.0, 0.8104),
    AblationRow(OURS_NO_EMBEDDING, "none", 576, 12.8, 0.7246),
    AblationRow(OURS_NO_DISENTANGLING, "entangled", 32, 12.1, 0.7951),
    AblationRow(OURS, "disentangled", 32, 10.3, 0.8358),
)

# Table 4, error analysis of "Ours" by object characteristics.
ERROR_ANALYSIS: Mapping[str, ErrorAnalysisRow] = MappingProxyType({
    "default": ErrorAnalysisRow(0.592, 10.26, 0.8358),
    "small": ErrorAnalysisRow(0.533, 13.17, 0.7428),
    "large": ErrorAnalysisRow(0.611, 9.70, 0.8583),
    "occluded": ErrorAnalysisRow(0.498, 18.61, 0.6521),
    "truncated": ErrorAnalysisRow(0.464, 21.23, 0.6119),
})

__all__ = ["DATASET", "CategoryRow", "AblationRow", "ErrorAnalysisRow", "GRABNER", "STARMAP", "OURS",
           "OURS_NO_EMBEDDING", "OURS_NO_DISENTANGLING", "POSE_MED_ERR", "POSE_ACC_PI6",
           "RETRIEVAL_TOP1", "POSE_ABLATION", "ERROR_ANALYSIS"]
