"""The regime study's points and report (:mod:`shapepose.reporting.regimes`): names and overrides
that compose into the point's params, a finished point never queued again, and the report and
figure of a constructed results set with one claim that holds, one that fails and one tie."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from shapepose.compose import compose_params
from shapepose.reporting.regimes import (LEVELS, REGIMES, Point, claims_by_regime, params_mismatch,
                                         pending, write_report)

ROOT = Path(__file__).resolve().parents[1]


def test_a_point_name_parses_back_and_names_its_overrides() -> None:
    point = Point(25, "wide", 1)
    assert point.name == "r25-wide-s1" and Point.parse(point.name) == point
    assert Point.parse("exp-3f2a1") is None and Point.parse("r25-wide") is None
    assert point.overrides() == {"synth.train_images": LEVELS[25], "seed": 1, **REGIMES["wide"]}
    with pytest.raises(ValueError, match="r30-wide-s0: level must be one of"):
        Point(30, "wide", 0).overrides()


def test_the_overrides_compose_into_params_the_point_accepts_and_another_point_refuses() -> None:
    point = Point(100, "wide", 2)
    params = compose_params(["profile=cpu", *(f"{k}={v}" for k, v in point.overrides().items())],
                            conf_dir=ROOT / "conf")
    assert params_mismatch(point, params) == []
    assert params_mismatch(Point(100, "cpu", 2), params) == []   # cpu overrides nothing
    assert params_mismatch(Point(25, "wide", 0), params) == [
        "synth.train_images: has 5000, the point asks 1250", "seed: has 2, the point asks 0"]
    default = compose_params(["profile=cpu"], conf_dir=ROOT / "conf")
    assert params_mismatch(Point(400, "cpu", 0), default) == []   # the committed run is a point
    assert "regressor.backbone: has 'resnet10s4', the point asks 'resnet50'" in params_mismatch(
        Point(400, "wide", 0), default)


def test_a_collected_or_existing_point_is_not_queued_again() -> None:
    points = [Point(25, regime, seed) for regime in ("cpu", "wide") for seed in (0, 1)]
    assert pending(points, {"r25-cpu-s0"}, {"r25-wide-s1", "exp-other"}) == [
        Point(25, "cpu", 1), Point(25, "wide", 0)]


def _metrics(med: float, acc: float, top1: float, classifier: float | None) -> dict:
    retrieval = {"method": "embedding", "mean": {"top1": top1}, "pooled": {"top1": top1}}
    if classifier is not None:
        retrieval["by_classifier"] = {"mean": {"top1": classifier}}
    return {"pose": {"mean": {"med_err_deg": med, "acc_pi6": acc}, "pooled": {}},
            "retrieval": retrieval}


def _record(level: int, regime: str, seed: int, shift: float) -> dict:
    """A point where, against noemb-b32, full-b32's MedErr is 3° better (holds), its Acc_π/6
    0.05 worse (fails) and its Top-1 the same up to the seed's noise (tie); entangled-b32 is
    full-b32 less 0.1 Top-1 (holds) on the same pose."""
    noise = (-1, 0, 1)[seed] * 0.01
    test = {"noemb-b32": _metrics(20 + shift, 0.65, 0.50 - noise, 0.50 - noise),
            "full-b32": _metrics(17 + shift + 60 * noise, 0.60 + noise, 0.50 + noise, 0.55),
            "entangled-b32": _metrics(17 + shift - 60 * noise, 0.60 - noise, 0.40 + noise, 0.52)}
    fit = {v: _metrics(m["pose"]["mean"]["med_err_deg"] - 5, 0.9, 0.95, 0.97) for v, m in test.items()}
    return {"name": Point(level, regime, seed).name, "level": level, "regime": regime, "seed": seed,
            "test": test, "fit": fit, "validation": test}


def _claim_rows(report: str, level: int, regime: str, claim: str) -> dict[str, list[str]]:
    rows = {}
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [str(level), regime] and len(cells) == 8 and cells[3] == claim:
            rows[cells[4]] = cells
    return rows


def test_the_report_calls_a_claim_that_holds_one_that_fails_and_a_tie(tmp_path: Path) -> None:
    records = ([_record(25, "wide", seed, 0.0) for seed in range(3)]
               + [_record(25, "cpu", seed, 4.0) for seed in range(3)] + [_record(100, "cpu", 1, 2.0)]
               + [_record(100, "long", seed, 0.0) for seed in (0, 2)])
    report = claims_by_regime(records)
    emb = _claim_rows(report, 25, "wide", "the embedding helps pose and retrieval")
    assert emb["MedErr ↓"][5:7] == ["+3.0 ± 0.3", "**holds**"]
    assert emb["Acc_π/6 ↑"][6] == "**fails**" and emb["Acc_π/6 ↑"][5].startswith("-0.050 ± ")
    assert emb["Top-1 ↑"][6] == "**tie**"
    assert emb["MedErr ↓"][7] == "+3.0"       # the fit's gain beside the test's
    dis = _claim_rows(report, 25, "cpu", "disentangling helps pose and retrieval")
    assert dis["Top-1 ↑"][6] == "**holds**" and dis["MedErr ↓"][6] == "**tie**"
    single = _claim_rows(report, 100, "cpu", "the embedding helps pose and retrieval")
    assert single["MedErr ↓"][5:7] == ["+3.0", "one seed"]
    # two seeds give a spread but no verdict: a claim is called over three
    two = _claim_rows(report, 100, "long", "the embedding helps pose and retrieval")
    assert two["MedErr ↓"][5].startswith("+3.0 ± ") and two["MedErr ↓"][6] == "2 seeds"
    # the bins claims need variants the study does not train: absent, not called on nothing
    assert "32 bins beat 1 bin" not in report
    # the variants table: mean ± SE over the seeds, the fit beside, one seed without a spread
    assert "| 25 | wide | 0, 1, 2 | full-b32 | 17.0 ± 0.3 | 0.600 ± 0.006 | 0.500 ± 0.006 | " \
           "0.550 ± 0.000 | 12.0 ± 0.3 | 0.900 ± 0.000 | 0.950 ± 0.000 |" in report
    assert "| 100 | cpu | 1 | noemb-b32 | 22.0 | 0.650 | 0.500 | 0.500 | 17.0 | 0.900 | 0.950 |" in report

    table, png = tmp_path / "claims.md", tmp_path / "fig" / "claims.png"
    write_report(records, table, png)
    assert table.read_text() == report
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[1] > image.shape[0] > 100
    assert np.ptp(image[..., :3]) > 0.5           # drawn, not blank
    with pytest.raises(ValueError, match="no points collected"):
        write_report([], table, png)


def test_the_committed_report_is_the_generators_output_of_the_committed_points() -> None:
    """`reports/claims_by_regime.md` is `regime_study.py report` of `reports/regime_study/*.json`."""
    records = [json.loads(p.read_text()) for p in sorted((ROOT / "reports/regime_study").glob("*.json"))]
    assert records, "no committed points"
    assert (ROOT / "reports/claims_by_regime.md").read_text() == claims_by_regime(
        [r for r in records if r["level"] is not None]), "run `python scripts/regime_study.py report`"


def _gradients(embed_share: float, cosine: float) -> dict:
    """A ``shapepose check gradients --json`` record of the three study variants."""
    def place(share: float, cos: float | None) -> dict:
        pair = None if cos is None else [cos, 0.01]
        return {"values": {}, "shares": {"embed": [share, 0.001]},
                "cosines": {"embed|rotation": pair, "embed|cls": pair, "cls|rotation": [0.0, 0.01]}}
    variants = {v: {state: {"weights": place(0.0 if v == "noemb-b32" else embed_share * k,
                                             None if v == "noemb-b32" else cosine * k),
                            "feature": place(0.0, None)}
                    for k, state in ((1, "init"), (2, "trained"))} for v in
                ("noemb-b32", "entangled-b32", "full-b32")}
    return {"objects": 256, "variants": variants}


def test_the_report_tabulates_the_gradients_of_the_points_that_have_them() -> None:
    """The gradient table: mean ± SE over a point's seeds for the variants with an embedding; a
    (level, regime) with a seed not yet measured is left out, and without any measured the table
    is absent."""
    measured = [{**_record(25, "cpu", seed, 0.0), "gradients": _gradients(0.1 + 0.01 * seed, -0.2)}
                for seed in range(3)]
    unmeasured = [_record(100, "cpu", 0, 0.0), {**_record(100, "cpu", 1, 0.0),
                                                "gradients": _gradients(0.5, 0.5)}]
    report = claims_by_regime(measured + unmeasured)
    assert "| 25 | cpu | 3 | full-b32 | init | 0.110 ± 0.006 | -0.200 ± 0.000 | -0.200 ± 0.000 | " \
           "0.000 ± 0.000 |" in report
    assert "| 25 | cpu | 3 | entangled-b32 | trained | 0.220 ± 0.012 | -0.400 ± 0.000 |" in report
    assert "| 25 | cpu | 3 | noemb-b32 | init |" not in report
    assert "| 100 | cpu | 2 | full-b32 | init |" not in report
    assert "Where the shared backbone's updates come from" not in claims_by_regime(unmeasured)
