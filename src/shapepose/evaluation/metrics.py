"""The paper's metrics on a predictions table (one row per test instance).

- MedErr: median geodesic rotation error in degrees; Acc_pi/6: share of errors strictly below 30 deg;
  Top-1: share of instances whose retrieved ``shape_id`` is the annotated one.
- Each per category, then the mean over the categories (the paper's "Mean"); "pooled" figures over
  all instances are reported beside them.
- The main figures use the ``default`` subset: not truncated, not occluded, not difficult. Error
  analysis: ``small`` / ``large`` = bottom / top third of the default set by box area, ``occluded`` and
  ``truncated`` (flag set, not difficult).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from shapepose.data.instances import default_mask
from shapepose.geometry.pose_error import pose_figures

SUBSETS = ("default", "small", "large", "occluded", "truncated")


def _json_float(x: float | None) -> float | None:
    """JSON-safe float: NaN (an empty group) becomes null."""
    return None if x is None or math.isnan(x) else float(x)


def top1(correct: np.ndarray) -> float | None:
    """Top-1 accuracy of a boolean array (None when empty)."""
    correct = np.asarray(correct, dtype=bool)
    return float(correct.mean()) if correct.size else None


def _class_mean(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return _json_float(float(np.mean(present))) if present else None


def subset_masks(pred: pd.DataFrame) -> dict[str, np.ndarray]:
    """Boolean masks of the evaluation subsets (see the module docstring)."""
    trunc = pred["truncated"].to_numpy(bool)
    occl = pred["occluded"].to_numpy(bool)
    diff = pred["difficult"].to_numpy(bool)
    default = default_mask(pred)
    area = ((pred["x2"] - pred["x1"]) * (pred["y2"] - pred["y1"])).to_numpy(np.float64)
    small = np.zeros(len(pred), bool)
    large = np.zeros(len(pred), bool)
    idx = np.flatnonzero(default)
    if idx.size:
        order = idx[np.argsort(area[idx], kind="stable")]
        third = len(order) // 3
        small[order[:third]] = True
        large[order[len(order) - third:]] = True
    return {"default": default, "small": small, "large": large,
            "occluded": occl & ~diff, "truncated": trunc & ~diff}


def size_groups(pred: pd.DataFrame) -> np.ndarray:
    """'small' / 'medium' / 'large' per row (terciles of the default set; others 'medium')."""
    masks = subset_masks(pred)
    out = np.full(len(pred), "medium", dtype=object)
    out[masks["small"]] = "small"
    out[masks["large"]] = "large"
    return out


def _group_figures(sub: pd.DataFrame, categories: list[str]) -> dict:
    per_cat_pose = {}
    per_cat_ret = {}
    for cat in categories:
        rows = sub[sub["category"] == cat]
        per_cat_pose[cat] = {**pose_figures(rows["rot_err_deg"].to_numpy()), "n": int(len(rows))}
        per_cat_ret[cat] = {"top1": top1(rows["retrieval_correct"].to_numpy()), "n": int(len(rows))}
    pose = {
        "mean": {k: _class_mean([per_cat_pose[c][k] for c in categories])
                 for k in ("med_err_deg", "acc_pi6")},
        "pooled": pose_figures(sub["rot_err_deg"].to_numpy()),
        "per_category": per_cat_pose,
    }
    retrieval = {
        "mean": {"top1": _class_mean([per_cat_ret[c]["top1"] for c in categories])},
        "pooled": {"top1": top1(sub["retrieval_correct"].to_numpy())},
        "per_category": per_cat_ret,
    }
    return {"pose": pose, "retrieval": retrieval}


def _retrieval_by(sub: pd.DataFrame, column: str, categories: list[str]) -> dict:
    correct = (sub[column] == sub["shape_id"]).to_numpy()
    per_cat = [top1(correct[(sub["category"] == c).to_numpy()]) for c in categories]
    return {"mean": {"top1": _class_mean(per_cat)}, "pooled": {"top1": top1(correct)}}


EMBEDDING_SEARCH = "pred_shape_id_embedding_"   # + a metric's name: a further search's column


def evaluate_predictions(pred: pd.DataFrame, categories: list[str], metric: str = "l2") -> dict:
    """The metrics of a predictions table (columns: category, shape_id, rot_err_deg,
    retrieval_correct, pred_shape_id_classifier and pred_shape_id_embedding (-1 throughout where
    the network has no such retrieval: ``by_classifier`` / ``by_embedding_<metric>`` are then left
    out), flags, box, t_err_xy, t_rel_err_z). ``pred_shape_id_embedding`` is the search under
    ``metric`` (``by_embedding_<metric>``); each ``pred_shape_id_embedding_<name>`` column is
    another search of the same embedding (``by_embedding_<name>``)."""
    masks = subset_masks(pred)
    default = pred[masks["default"]]
    main = _group_figures(default, categories)
    retrieval = dict(main["retrieval"])
    if (pred["pred_shape_id_classifier"] >= 0).all():
        retrieval["by_classifier"] = _retrieval_by(default, "pred_shape_id_classifier", categories)
    if "pred_shape_id_embedding" in pred and (pred["pred_shape_id_embedding"] >= 0).all():
        retrieval[f"by_embedding_{metric}"] = _retrieval_by(default, "pred_shape_id_embedding",
                                                             categories)
        for column in sorted(c for c in pred.columns if c.startswith(EMBEDDING_SEARCH)):
            retrieval[f"by_embedding_{column[len(EMBEDDING_SEARCH):]}"] = _retrieval_by(
                default, column, categories)
    subsets = {}
    for name in SUBSETS:
        groups = _group_figures(pred[masks[name]], categories)
        subsets[name] = {
            "n": int(masks[name].sum()),
            "pose": {k: groups["pose"][k] for k in ("mean", "pooled")},
            "retrieval": {k: groups["retrieval"][k] for k in ("mean", "pooled")},
        }
    return {
        "n": {"test": int(len(pred)), "default": int(len(default))},
        "pose": main["pose"],
        "retrieval": retrieval,
        "translation": {
            "median_err_xy": (_json_float(float(np.median(default["t_err_xy"])))
                              if len(default) else None),
            "median_rel_err_z": (_json_float(float(np.median(default["t_rel_err_z"])))
                                 if len(default) else None),
        },
        "subsets": subsets,
    }
