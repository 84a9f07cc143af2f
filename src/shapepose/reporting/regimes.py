"""The paper's claims by regime (``scripts/regime_study.py``, ``docs/regimes.md``): the claim
variants at several numbers of training images per CAD model, in the default ``cpu`` setting and in
a wide, longer-trained one, each point over whole-pipeline seeds.

A *point* is one experiment (``dvc exp run``): a level of images per model, a regime and a seed,
named ``r<level>-<regime>-s<seed>``. Its record (``reports/regime_study/<name>.json``, written by
``collect``) holds the claim variants' test metrics (``metrics/eval/<variant>.json``) and their fit
on training objects and held-out validation images (``shapepose check fit``), and, once
``gradients`` has run on it, each loss term's gradient at the backbone (``shapepose check
gradients``, under ``"gradients"``). A claim at a
(level, regime) is decided over its seeds by :func:`shapepose.reporting.claims.verdict`: the gain
of the means beyond two standard errors of the difference holds or fails, else a tie; with fewer
than :data:`MIN_SEEDS` seeds it is not called.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from shapepose.atomic import atomic_path
from shapepose.reporting.claims import CLAIMS, FIGURES, figure, verdict
from shapepose.reporting.figures import save_figure

#: The variants the two embedding claims compare: all a point trains and evaluates.
STUDY_VARIANTS = ("noemb-b32", "entangled-b32", "full-b32")
#: Images per CAD model (the level) -> ``synth.train_images`` of the ``cpu`` profile's 79 models
#: (about 1.57 objects an image: 20,000 images give 31,482 training objects, 398 a model).
LEVELS = {25: 1250, 100: 5000, 400: 20000}
#: Regime -> its ``-S`` overrides of the ``cpu`` profile. ``wide``: the paper's backbone (ResNet-50,
#: a 2,048-d feature, twice the 1,024-d embedding) at 48 px, trained for 16 epochs; ``long``: the
#: profile's 256-d ``resnet10s4`` trained for 48 epochs (what the training length alone does).
REGIMES: dict[str, dict[str, object]] = {
    "cpu": {},
    "long": {"regressor.epochs": 48},
    "wide": {"regressor.backbone": "resnet50", "regressor.image_size": 48, "regressor.epochs": 16},
}
#: The figures of a claim: MedErr, Acc_π/6 and the headline Top-1 (L2 for an embedding variant).
CLAIM_FIGURES = (0, 1, 2)
#: The seeds a point needs for its claims to be called (fewer: the gain is shown, not called).
MIN_SEEDS = 3
#: The gradient measurements the report tabulates, at the backbone's weights: the embedding term's
#: share of the six terms' gradient norms, and its cosine with the rotation and the shape terms.
GRADIENT_COLUMNS = (("embed share", ("shares", "embed")),
                    ("cos(embed, rotation)", ("cosines", "embed|rotation")),
                    ("cos(embed, cls)", ("cosines", "embed|cls")),
                    ("cos(cls, rotation)", ("cosines", "cls|rotation")))
_NAME = re.compile(r"^r(?P<level>\d+)-(?P<regime>[a-z]+)-s(?P<seed>\d+)$")


@dataclass(frozen=True, order=True)
class Point:
    """One experiment of the study."""

    level: int
    regime: str
    seed: int

    @property
    def name(self) -> str:
        return f"r{self.level}-{self.regime}-s{self.seed}"

    @classmethod
    def parse(cls, name: str) -> "Point | None":
        """The point an experiment name stands for (None for a name outside the study)."""
        m = _NAME.match(name)
        return cls(int(m["level"]), m["regime"], int(m["seed"])) if m else None

    def overrides(self) -> dict[str, object]:
        """The ``-S`` overrides of ``params.yaml`` that make this point."""
        if self.level not in LEVELS or self.regime not in REGIMES:
            raise ValueError(f"{self.name}: level must be one of {sorted(LEVELS)} and regime one "
                             f"of {sorted(REGIMES)}")
        return {"synth.train_images": LEVELS[self.level], "seed": self.seed, **REGIMES[self.regime]}


def params_mismatch(point: Point, params: Mapping) -> list[str]:
    """Each override of ``point`` that ``params`` (a composed ``params.yaml``) does not carry, as
    ``key: has X, the point asks Y`` (empty when the experiment is the point)."""
    wrong = []
    for key, want in point.overrides().items():
        value: object = params
        for part in key.split("."):
            value = value.get(part) if isinstance(value, Mapping) else None
        if value != want:
            wrong.append(f"{key}: has {value!r}, the point asks {want!r}")
    return wrong


def pending(points: Sequence[Point], collected: set[str], existing: set[str]) -> list[Point]:
    """The points to queue: neither collected nor already an experiment (a point is run once)."""
    return [p for p in points if p.name not in collected and p.name not in existing]


def _groups(records: Sequence[Mapping]) -> dict[tuple[int, str], list[Mapping]]:
    """Records by (level, regime), each group's records in seed order."""
    groups: dict[tuple[int, str], list[Mapping]] = {}
    for rec in sorted(records, key=lambda r: (r["level"], r["regime"], r["seed"])):
        groups.setdefault((rec["level"], rec["regime"]), []).append(rec)
    return groups


def _values(group: Sequence[Mapping], column: str, variant: str, k: int) -> np.ndarray:
    return np.array([figure(rec[column][variant], FIGURES[k][0]) for rec in group])


def _mean_se(values: np.ndarray, digits: int) -> str:
    """``mean ± SE`` over the seeds (the mean alone for one seed)."""
    if len(values) < 2:
        return f"{values.mean():.{digits}f}"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1) / np.sqrt(len(values)):.{digits}f}"


def _gain(better: np.ndarray, worse: np.ndarray, lower_is_better: bool) -> float:
    """The difference of the means in the claim's favour (no standard error: one seed, or fit)."""
    return float(worse.mean() - better.mean() if lower_is_better else better.mean() - worse.mean())


def _gradient_values(group: Sequence[Mapping], variant: str, state: str,
                     where: tuple[str, str]) -> np.ndarray:
    """One gradient measurement at the backbone's weights over a group's seeds: each seed's mean
    over batches (``[mean, SE]`` in the record; NaN where a term is absent)."""
    kind, key = where
    return np.array([np.nan if (m := rec["gradients"]["variants"][variant][state]["weights"][kind][key])
                     is None else m[0] for rec in group], dtype=float)


def gradient_table(records: Sequence[Mapping]) -> list[str]:
    """Markdown lines: at each (level, regime) whose every seed was measured, each embedding
    variant's :data:`GRADIENT_COLUMNS` at its initialisation and trained, mean ± SE over seeds."""
    lines = ["| Images/model | Regime | Seeds | Variant | State | "
             + " | ".join(title for title, _ in GRADIENT_COLUMNS) + " |",
             "|---|---|---|---|---|" + "---|" * len(GRADIENT_COLUMNS)]
    for (level, regime), group in _groups(records).items():
        if any("gradients" not in rec for rec in group):
            continue
        for variant in STUDY_VARIANTS[1:]:
            if any(variant not in rec["gradients"]["variants"] for rec in group):
                continue
            for state in ("init", "trained"):
                cells = [_mean_se(_gradient_values(group, variant, state, where), 3)
                         for _, where in GRADIENT_COLUMNS]
                lines.append(f"| {level} | {regime} | {len(group)} | {variant} | {state} | "
                             + " | ".join(cells) + " |")
    return lines if len(lines) > 2 else []


def claims_by_regime(records: Sequence[Mapping]) -> str:
    """The Markdown report: every variant's test and fit figures at each (level, regime), then each
    embedding claim's gain ± SE and verdict on test, with the gain on training objects beside."""
    groups = _groups(records)
    lines = ["Written by `python scripts/regime_study.py report` from `reports/regime_study/*.json` "
             "(one experiment each; `docs/regimes.md`). Class means over the default test subset; "
             "fit: training objects, no augmentation (`shapepose check fit`). Top-1: the L2 nearest "
             "database embedding for a variant with an embedding, the classifier for `noemb`. "
             "Each cell is the mean ± standard error over the seeds (whole-pipeline reseeds: "
             "dataset, Stage I, `pretrain`, Stage II). A claim holds or fails where its gain "
             "exceeds two standard errors of the difference, else it is a tie; a point with fewer "
             "than three seeds is not called.", "", "Each variant at each point, on test and on its training objects (fit):", "",
             "| Images/model | Regime | Seeds | Variant | MedErr ↓ | Acc_π/6 ↑ | Top-1 ↑ | "
             "Top-1 by classifier ↑ | fit MedErr | fit Acc_π/6 | fit Top-1 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (level, regime), group in groups.items():
        seeds = ", ".join(str(rec["seed"]) for rec in group)
        for variant in STUDY_VARIANTS:
            if any(variant not in rec["test"] for rec in group):
                continue
            cells = [_mean_se(_values(group, "test", variant, k), FIGURES[k][2]) for k in range(4)]
            cells += [_mean_se(_values(group, "fit", variant, k), FIGURES[k][2])
                      for k in CLAIM_FIGURES]
            lines.append(f"| {level} | {regime} | {seeds} | {variant} | " + " | ".join(
                c if c != "nan" else "–" for c in cells) + " |")
    lines += ["", "Each claim at each point: the gain of the better variant on test over the seeds, "
              "its verdict, and the same gain on training objects:", "",
              "| Images/model | Regime | Seeds | Claim | Figure | Gain ± SE (test) | Verdict | "
              "Gain (fit) |", "|---|---|---|---|---|---|---|---|"]
    for (level, regime), group in groups.items():
        for claim, better, worse, figures in CLAIMS:
            if any(better not in rec["test"] or worse not in rec["test"] for rec in group):
                continue
            for k in figures:
                _, title, digits, lower = FIGURES[k]
                a, b = (_values(group, "test", v, k) for v in (better, worse))
                fa, fb = (_values(group, "fit", v, k) for v in (better, worse))
                fit_gain = _gain(fa, fb, lower)
                if len(group) < 2:
                    cell, call = f"{_gain(a, b, lower):+.{digits}f}", "one seed"
                else:
                    gain, se, call = verdict(a, b, lower)
                    cell = f"{gain:+.{digits}f} ± {se:.{digits}f}"
                    call = f"**{call}**" if len(group) >= MIN_SEEDS else f"{len(group)} seeds"
                lines.append(f"| {level} | {regime} | {len(group)} | {claim} | {title} | {cell} | "
                             f"{call} | {fit_gain:+.{digits}f} |")
    if gradients := gradient_table(records):
        lines += ["", "Where the shared backbone's updates come from (`shapepose check gradients`: "
                  "each weighted loss term's gradient at the backbone's weights on training "
                  "objects, at the initialisation Stage II starts from and trained; embed share: "
                  "the embedding term's norm over the six terms' norms; rotation: bin + delta):",
                  "", *gradients]
    return "\n".join(lines) + "\n"


def regime_figure(records: Sequence[Mapping]) -> Figure:
    """Each claim figure against images per model: one line per variant and regime (test solid,
    fit on training objects dashed), 2-SE bars where a point has several seeds."""
    fig = Figure(figsize=(13, 4), constrained_layout=True)
    axes = fig.subplots(1, len(CLAIM_FIGURES))
    groups = _groups(records)
    regimes = sorted({regime for _, regime in groups})
    levels = sorted({level for level, _ in groups})
    colors = {v: f"C{i}" for i, v in enumerate(STUDY_VARIANTS)}
    markers = dict(zip(regimes, "osD^v"))
    for ax, k in zip(axes, CLAIM_FIGURES):
        _, title, _, _ = FIGURES[k]
        for regime in regimes:
            for variant in STUDY_VARIANTS:
                pts = [(level, g) for (level, r), g in groups.items()
                       if r == regime and all(variant in rec["test"] for rec in g)]
                if not pts:
                    continue
                x = np.array([level for level, _ in pts], float)
                for column, style in (("test", "-"), ("fit", ":")):
                    vals = [_values(g, column, variant, k) for _, g in pts]
                    mean = np.array([v.mean() for v in vals])
                    bars = np.array([2 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
                                     for v in vals])
                    ax.errorbar(x, mean, yerr=bars, color=colors[variant], marker=markers[regime],
                                linestyle=style, capsize=3,
                                label=f"{variant}, {regime}" if column == "test" else None)
        ax.set_xscale("log")
        ax.set_xticks(levels, [str(level) for level in levels])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("training images per CAD model")
        ax.set_title(title + " (dotted: fit on training objects)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    return fig


def write_report(records: Sequence[Mapping], table: Path, figure_path: Path) -> None:
    """Write :func:`claims_by_regime` to ``table`` and :func:`regime_figure` to ``figure_path``."""
    if not records:
        raise ValueError("no points collected: run `python scripts/regime_study.py collect` first")
    with atomic_path(table) as tmp:
        tmp.write_text(claims_by_regime(records))
    save_figure(regime_figure(records), figure_path)
