"""The protocol's metrics on a hand-made predictions table equal hand-computed values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from shapepose.evaluation.metrics import evaluate_predictions, subset_masks
from shapepose.geometry.pose_error import error_cdf, pose_figures


def _table() -> pd.DataFrame:
    rows = [
        # category, err, correct, truncated, occluded, difficult, box side
        ("car", 10.0, True, False, False, False, 10),
        ("car", 20.0, True, False, False, False, 20),
        ("car", 30.0, False, False, False, False, 30),   # exactly 30 deg: not < 30
        ("car", 50.0, False, False, False, False, 40),
        ("bus", 5.0, True, False, False, False, 50),
        ("bus", 100.0, False, False, False, False, 60),
        ("bus", 1.0, True, True, False, False, 70),      # truncated: not in the default set
        ("bus", 2.0, True, False, True, False, 80),      # occluded
        ("bus", 3.0, True, False, False, True, 90),      # difficult
    ]
    df = pd.DataFrame(rows, columns=["category", "rot_err_deg", "retrieval_correct", "truncated",
                                     "occluded", "difficult", "side"])
    df["shape_id"] = np.arange(len(df))
    df["pred_shape_id"] = np.where(df["retrieval_correct"], df["shape_id"], df["shape_id"] + 100)
    df["pred_shape_id_classifier"] = df["shape_id"]
    df["pred_shape_id_embedding"] = df["pred_shape_id"]
    df["x1"], df["y1"] = 0, 0
    df["x2"], df["y2"] = df["side"], df["side"]
    df["t_err_xy"], df["t_rel_err_z"] = 0.1, 0.2
    return df


def test_strict_threshold_and_even_median() -> None:
    figures = pose_figures(np.array([10.0, 20.0, 30.0, 50.0]))
    assert figures["med_err_deg"] == pytest.approx(25.0)      # mean of the two middle values
    assert figures["acc_pi6"] == pytest.approx(0.5)           # 30 deg itself does not count


def test_class_mean_differs_from_pooled() -> None:
    m = evaluate_predictions(_table(), ["bus", "car"])
    assert m["n"] == {"test": 9, "default": 6}
    car, bus = m["pose"]["per_category"]["car"], m["pose"]["per_category"]["bus"]
    assert car["med_err_deg"] == pytest.approx(25.0) and car["acc_pi6"] == pytest.approx(0.5)
    assert bus["med_err_deg"] == pytest.approx(52.5) and bus["acc_pi6"] == pytest.approx(0.5)
    assert m["pose"]["mean"]["med_err_deg"] == pytest.approx((25.0 + 52.5) / 2)
    assert m["pose"]["pooled"]["med_err_deg"] == pytest.approx(25.0)   # median of 5,10,20,30,50,100
    assert m["pose"]["pooled"]["acc_pi6"] == pytest.approx(3 / 6)
    assert m["retrieval"]["per_category"]["car"]["top1"] == pytest.approx(0.5)
    assert m["retrieval"]["mean"]["top1"] == pytest.approx(0.5)
    assert m["retrieval"]["by_classifier"]["pooled"]["top1"] == pytest.approx(1.0)


def test_without_a_classifier_there_is_no_classifier_retrieval() -> None:
    df = _table()
    df["pred_shape_id_classifier"] = -1
    m = evaluate_predictions(df, ["bus", "car"])
    assert "by_classifier" not in m["retrieval"] and "by_embedding_l2" in m["retrieval"]
    assert m["retrieval"]["mean"]["top1"] == pytest.approx(0.5)


def test_each_search_of_the_embedding_has_its_own_key() -> None:
    df = _table()
    df["pred_shape_id_embedding_l2"] = df["shape_id"]   # a search that is right throughout
    m = evaluate_predictions(df, ["bus", "car"], metric="mahalanobis")
    assert m["retrieval"]["by_embedding_l2"]["pooled"]["top1"] == pytest.approx(1.0)
    default = subset_masks(df)["default"]
    primary = float((df["pred_shape_id_embedding"] == df["shape_id"])[default].mean())
    assert primary < 1.0
    assert m["retrieval"]["by_embedding_mahalanobis"]["pooled"]["top1"] == pytest.approx(primary)


def test_subsets() -> None:
    df = _table()
    masks = subset_masks(df)
    assert masks["default"].sum() == 6
    assert list(np.flatnonzero(masks["small"])) == [0, 1]     # bottom third of the default set
    assert list(np.flatnonzero(masks["large"])) == [4, 5]
    assert list(np.flatnonzero(masks["occluded"])) == [7]
    assert list(np.flatnonzero(masks["truncated"])) == [6]
    m = evaluate_predictions(df, ["bus", "car"])
    assert m["subsets"]["small"]["pose"]["pooled"]["med_err_deg"] == pytest.approx(15.0)
    assert m["subsets"]["truncated"]["n"] == 1


def test_empty_category_is_null_and_left_out_of_the_mean() -> None:
    m = evaluate_predictions(_table(), ["bus", "car", "sofa"])
    assert m["pose"]["per_category"]["sofa"] == {"med_err_deg": None, "acc_pi6": None, "n": 0}
    assert m["pose"]["mean"]["med_err_deg"] == pytest.approx((25.0 + 52.5) / 2)


def test_error_cdf_is_monotone_and_ends_at_one() -> None:
    cdf = error_cdf(np.array([0.5, 10.0, 179.0]))
    assert cdf["fraction"].is_monotonic_increasing
    assert cdf["fraction"].iloc[-1] == 1.0
    assert cdf.loc[cdf["error_deg"] == 10.0, "fraction"].item() == pytest.approx(2 / 3)
