"""The claims table: a claim holds or fails only beyond two standard errors, else it is a tie."""

from __future__ import annotations

import numpy as np
import pytest

from shapepose.reporting.claims import CLAIMS, claims_table, figure, per_category_table, verdict


def test_a_clear_gain_holds_a_clear_loss_fails_and_noise_ties() -> None:
    assert verdict(np.array([20.0, 21.0, 22.0]), np.array([30.0, 31.0, 29.0]), True)[2] == "holds"
    assert verdict(np.array([30.0, 31.0, 29.0]), np.array([20.0, 21.0, 22.0]), True)[2] == "fails"
    a, b = np.array([0.50, 0.52, 0.51]), np.array([0.50, 0.49, 0.53])
    gain, se, call = verdict(a, b, False)
    assert call == "tie" and gain == pytest.approx(0.01 / 3)
    assert se == pytest.approx(np.sqrt(a.var(ddof=1) / 3 + b.var(ddof=1) / 3))
    # se = sqrt(2/3) for these spreads: a gain of 1.9 se ties, 2.1 se holds
    b = np.array([0.0, 1.0, 2.0])
    for factor, call in ((1.9, "tie"), (2.1, "holds")):
        assert verdict(b + factor * np.sqrt(2 / 3), b, False)[2] == call


def test_claims_table_rows_follow_the_variants_swept() -> None:
    def metrics(med: float, acc: float, top1: float) -> dict:
        return {"pose": {"mean": {"med_err_deg": med, "acc_pi6": acc}},
                "retrieval": {"mean": {"top1": top1}, "by_classifier": {"mean": {"top1": top1}}}}
    results = {"noemb-b32": [metrics(20 + s, 0.6, 0.5) for s in range(3)],
               "noemb-b1": [metrics(40 + s, 0.4, 0.5) for s in range(3)]}
    lines = claims_table(results)
    assert len(lines) == 2 + 2                       # header, rule, MedErr and Acc of one claim
    assert "32 bins beat 1 bin" in lines[2] and lines[2].endswith("**holds** |")
    assert {c[1] for c in CLAIMS} | {c[2] for c in CLAIMS} == {
        "noemb-b32", "noemb-b1", "noemb-b576", "full-b32", "entangled-b32"}


def test_a_figure_without_a_classifier_is_nan() -> None:
    metrics = {"retrieval": {"mean": {"top1": 0.2}}}             # a triplet network: no classifier
    assert figure(metrics, ("retrieval", "mean", "top1")) == 0.2
    assert np.isnan(figure(metrics, ("retrieval", "by_classifier", "mean", "top1")))


def test_per_category_rows_call_each_category_by_the_claims_rule() -> None:
    def metrics(car: tuple[float, float], bus: tuple[float, float]) -> dict:
        return {"pose": {"per_category": {
            "car": {"med_err_deg": car[0], "acc_pi6": car[1]},
            "bus": {"med_err_deg": bus[0], "acc_pi6": bus[1]}}}}
    results = {"full-b32": [metrics((30 + s, 0.4), (20 + s, 0.50 + 0.01 * s)) for s in range(3)],
               "noemb-b32": [metrics((20 + s, 0.6), (20.5 - s, 0.52 - 0.01 * s)) for s in range(3)]}
    header, rule, car, bus = per_category_table(results, "full-b32", "noemb-b32")
    assert header.startswith("| Category | MedErr: full-b32 | MedErr: noemb-b32 |")
    assert rule.count("---") == 7
    # car: 10 degrees worse (std 1 each, se 0.82) and an Acc_π/6 lower without spread: both fail
    assert car.startswith("| car | 31.0 ± 1.0 | 21.0 ± 1.0 | -10.0 ± 0.8 **fails** |")
    assert car.endswith("| 0.400 ± 0.000 | 0.600 ± 0.000 | -0.200 ± 0.000 **fails** |")
    # bus: the seeds spread as far as the means differ: ties
    assert bus.count(" tie") == 2
