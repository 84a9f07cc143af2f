"""The ``evaluate`` stage's work: predictions for every test instance, then the metrics.

Test = the ``test`` split (PASCAL VOC val objects; SynthPascal: its val list) with ground-truth
boxes. Every test instance gets a prediction; the metrics filter (see ``metrics``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch

from shapepose.data.augment import cut_crops, normalize, object_boxes, translation_targets
from shapepose.data.instances import (FLAG_COLUMNS, PRED_ROTATION_COLUMNS, ROTATION_COLUMNS,
                                      default_mask)
from shapepose.data.prepared import Prepared
from shapepose.decoding import Decoder, decode
from shapepose.errors import DataError
from shapepose.evaluation.inference import TrainedRegressor
from shapepose.evaluation.metrics import evaluate_predictions, size_groups
from shapepose.geometry.camera import translation_to_camera
from shapepose.geometry.rotations import geodesic_deg, matrix_to_euler
from shapepose.runtime import autocast

CARRIED_COLUMNS = ["instance_id", "image_path", "category", "shape_id", "cad_index", "x1", "y1",
                   "x2", "y2", "img_w", "img_h", *FLAG_COLUMNS, "focal", "viewport", "px", "py",
                   "distance", *ROTATION_COLUMNS]


@torch.no_grad()
def predict_rows(trained: TrainedRegressor, data: Prepared, rows: np.ndarray, batch_size: int,
                 dtype: torch.dtype | None, device: torch.device,
                 searches: Mapping[str, Decoder] | None = None) -> pd.DataFrame:
    """Predictions (rotation, translation, retrieval, scores) for table rows, one row each; a
    retrieval that the network cannot make (no classifier, no embedding) is -1 in its column.
    ``searches`` names further searches of the embedding (decoders of the same database under
    another metric, :meth:`Decoder.under`): each adds ``pred_shape_id_embedding_<name>``, from the
    same forward pass."""
    searches = dict(searches or {})
    df = data.table.iloc[rows].reset_index(drop=True)
    boxes = object_boxes(data.table)[rows]
    parts: list[dict[str, np.ndarray]] = []
    for start in range(0, len(rows), batch_size):
        sl = slice(start, start + batch_size)
        images = cut_crops(data.crops[rows[sl]].to(device), data.cache_boxes[rows[sl]], boxes[sl],
                           trained.image_size)   # uint8 to the device, resampled there
        images = normalize(images).contiguous(memory_format=torch.channels_last)
        with autocast(device, dtype):
            out = trained.model(images)
        pred = decode(out, trained.decoder)
        for name, decoder in searches.items():
            pred[f"embedding_top_{name}"] = decode(out, decoder)["embedding_top"]
        parts.append({k: v.cpu().numpy() for k, v in pred.items()})
    pred = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    R = pred["rotation"].astype(np.float64)
    out_df = df[CARRIED_COLUMNS].copy()
    for k, col in enumerate(PRED_ROTATION_COLUMNS):
        out_df[col] = R.reshape(-1, 9)[:, k]
    az, el, th = matrix_to_euler(R)
    out_df["pred_azimuth"], out_df["pred_elevation"], out_df["pred_theta"] = az, el, th
    gt_R = data.rotations(rows)
    out_df["rot_err_deg"] = geodesic_deg(R, gt_R)
    out_df["bin_index"] = pred["bin_index"].astype(np.int64)
    out_df["bin_score"] = pred["bin_score"].astype(np.float64)
    t_pred = pred["translation"].astype(np.float64)
    t_gt = translation_targets(df, boxes).astype(np.float64)
    for k, axis in enumerate("xyz"):
        out_df[f"t_pred_{axis}"] = t_pred[:, k]
        out_df[f"t_gt_{axis}"] = t_gt[:, k]
    out_df["t_err_xy"] = np.linalg.norm(t_pred[:, :2] - t_gt[:, :2], axis=1)
    out_df["t_rel_err_z"] = np.abs(t_pred[:, 2] - t_gt[:, 2]) / t_gt[:, 2]
    side = boxes[:, 2]
    px, py, dist = translation_to_camera(t_pred, boxes[:, 0] - side / 2, boxes[:, 1] - side / 2,
                                         side, side, (df["viewport"] * df["focal"]).to_numpy())
    out_df["pred_px"], out_df["pred_py"], out_df["pred_distance"] = px, py, dist
    if "classifier_top" in pred:
        out_df["pred_shape_id_classifier"] = pred["classifier_top"][:, 0].astype(np.int64)
        out_df["classifier_score"] = pred["classifier_scores"][:, 0].astype(np.float64)
    else:  # trained with the triplet shape loss: no classifier
        out_df["pred_shape_id_classifier"] = -1
        out_df["classifier_score"] = np.nan
    if "embedding_top" in pred:
        out_df["pred_shape_id_embedding"] = pred["embedding_top"][:, 0].astype(np.int64)
        out_df["embedding_dist"] = pred["embedding_dist"][:, 0].astype(np.float64)
        top, scores = pred["embedding_top"], -pred["embedding_dist"]
        for name in searches:
            out_df[f"pred_shape_id_embedding_{name}"] = pred[f"embedding_top_{name}"][:, 0].astype(np.int64)
    else:
        out_df["pred_shape_id_embedding"] = -1
        top, scores = pred["classifier_top"], pred["classifier_scores"]
    out_df["pred_shape_id"] = pred["shape"].astype(np.int64)
    out_df["top5_shape_ids"] = [list(map(int, r)) for r in top]
    out_df["top5_scores"] = [list(map(float, r)) for r in scores]
    out_df["retrieval_correct"] = out_df["pred_shape_id"] == out_df["shape_id"]
    return out_df


def evaluate_variant(trained: TrainedRegressor, data: Prepared, categories: list[str],
                     batch_size: int, dtype: torch.dtype | None, device: torch.device,
                     metric: str = "l2", searches: Mapping[str, Decoder] | None = None
                     ) -> tuple[pd.DataFrame, dict]:
    """Predict every test instance and compute the metrics; ``metric`` names the search of
    ``trained``'s own decoder, ``searches`` the others (see :func:`predict_rows`)."""
    if trained.cad_fingerprint != data.cad_fingerprint:
        raise DataError(f"model {trained.variant} was trained on another CAD database than "
                        "data/prepared/cad (fingerprints differ); retrain it")
    test = data.table["split"] == "test"
    missing = [c for c in categories if not (test & (data.table["category"] == c)).any()]
    if missing:
        raise DataError(f"data/prepared/instances.parquet: no test instances of {missing}; "
                        "the protocol's class mean needs every category in data.categories")
    rows = np.flatnonzero(test.to_numpy())
    pred = predict_rows(trained, data, rows, batch_size, dtype, device, searches)
    pred["in_default"] = default_mask(pred)
    pred["size_group"] = size_groups(pred)
    metrics = evaluate_predictions(pred, categories, metric)
    return pred, metrics
