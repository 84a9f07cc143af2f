"""The paper's pose figures of a set of geodesic rotation errors: MedErr, Acc_π/6 and the CDF.

MedErr is the median error in degrees; Acc_π/6 the share of errors strictly below
``ACC_THRESHOLD_DEG`` = 30°. Training validation, Stage I evaluation, the ``evaluate`` stage and the
figures all take the threshold from here.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

ACC_THRESHOLD_DEG = 30.0


def pose_figures(err_deg: np.ndarray) -> dict[str, float | None]:
    """``med_err_deg`` and ``acc_pi6`` of rotation errors in degrees (both None when empty)."""
    err = np.asarray(err_deg, dtype=np.float64)
    if err.size == 0:
        return {"med_err_deg": None, "acc_pi6": None}
    return {"med_err_deg": float(np.median(err)), "acc_pi6": float(np.mean(err < ACC_THRESHOLD_DEG))}


def error_cdf(err_deg: np.ndarray, step_deg: float = 1.0) -> pd.DataFrame:
    """Fraction of errors at or below each threshold 0..180 deg (the rotation error CDF), columns
    ``error_deg`` and ``fraction`` (rounded to 6 decimals)."""
    thresholds = np.arange(0.0, 180.0 + step_deg / 2, step_deg)
    err = np.sort(np.asarray(err_deg, np.float64))
    frac = np.searchsorted(err, thresholds, side="right") / max(len(err), 1)
    return pd.DataFrame({"error_deg": thresholds, "fraction": np.round(frac, 6)})
