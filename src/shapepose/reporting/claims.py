"""The paper's claims decided over several Stage II seeds (``scripts/seed_sweep.py``).

A claim compares two variants on a figure (class means on the default test set). The difference of
their means is called in the paper's direction (*holds*) or against it (*fails*) only when it
exceeds two standard errors of the difference, sqrt(s_a^2 / n_a + s_b^2 / n_b) with the seeds'
sample standard deviations; otherwise it is a *tie*: the seeds cannot tell the variants apart.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

# (path to the value in metrics/eval/<variant>.json, column title, digits, lower is better)
FIGURES: tuple[tuple[tuple[str, ...], str, int, bool], ...] = (
    (("pose", "mean", "med_err_deg"), "MedErr ↓", 1, True),
    (("pose", "mean", "acc_pi6"), "Acc_π/6 ↑", 3, False),
    (("retrieval", "mean", "top1"), "Top-1 ↑", 3, False),
    (("retrieval", "by_classifier", "mean", "top1"), "Top-1 by classifier ↑", 3, False))
# (claim, variant expected better, variant expected worse, indices into FIGURES)
CLAIMS: tuple[tuple[str, str, str, tuple[int, ...]], ...] = (
    ("32 bins beat 1 bin (pose)", "noemb-b32", "noemb-b1", (0, 1)),
    ("576 bins degrade against 32 (pose)", "noemb-b32", "noemb-b576", (0, 1)),
    ("the embedding helps pose and retrieval", "full-b32", "noemb-b32", (0, 1, 2)),
    ("disentangling helps pose and retrieval", "full-b32", "entangled-b32", (0, 1, 2)))


def figure(metrics: Mapping, path: Sequence[str]) -> float:
    """The value at ``path`` in a metrics dict (NaN where it is absent: no classifier)."""
    for key in path:
        if key not in metrics:
            return float("nan")
        metrics = metrics[key]
    return float(metrics)


def mean_std(values: np.ndarray, digits: int) -> str:
    """"mean ± std" of the seeds' values (sample std), at ``digits`` decimals."""
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def verdict(better: np.ndarray, worse: np.ndarray, lower_is_better: bool) -> tuple[float, float, str]:
    """The difference of the means in the claim's favour, its standard error, and the call."""
    better, worse = np.asarray(better, np.float64), np.asarray(worse, np.float64)
    gain = (worse.mean() - better.mean()) if lower_is_better else (better.mean() - worse.mean())
    se = float(np.sqrt(better.var(ddof=1) / len(better) + worse.var(ddof=1) / len(worse)))
    call = "holds" if gain > 2 * se else "fails" if gain < -2 * se else "tie"
    return float(gain), se, call


def claims_table(results: Mapping[str, Sequence[Mapping]]) -> list[str]:
    """Markdown lines: every claim whose two variants are in ``results`` (metrics per seed), one
    row per figure it is decided on."""
    lines = ["| Claim | Better | Worse | Figure | Better (mean ± std) | Worse (mean ± std) | "
             "Gain ± SE | Verdict |", "|---|---|---|---|---|---|---|---|"]
    for claim, better, worse, figures in CLAIMS:
        if better not in results or worse not in results:
            continue
        for k in figures:
            path, title, digits, lower = FIGURES[k]
            a = np.array([figure(r, path) for r in results[better]])
            b = np.array([figure(r, path) for r in results[worse]])
            gain, se, call = verdict(a, b, lower)
            lines.append(f"| {claim} | {better} | {worse} | {title} | {mean_std(a, digits)} | "
                         f"{mean_std(b, digits)} | {gain:+.{digits}f} ± {se:.{digits}f} | **{call}** |")
    return lines


def per_category_table(results: Mapping[str, Sequence[Mapping]], better: str, worse: str) -> list[str]:
    """Markdown lines: the per-category pose figures (MedErr, Acc_π/6) of two variants over the
    seeds, each difference called by the same rule as the claims; where a class-mean claim comes
    from."""
    figures = [f for f in FIGURES if f[0][0] == "pose"]    # the class means' pose figures, per category
    names = [title.rstrip(" ↓↑") for _, title, _, _ in figures]
    lines = ["| Category | " + " | ".join(f"{name}: {better} | {name}: {worse} | Gain ± SE"
                                           for name in names) + " |",
             "|---|" + "---|---|---|" * len(figures)]
    for category in results[better][0]["pose"]["per_category"]:
        cells = []
        for path, _, digits, lower in figures:
            a, b = (np.array([r["pose"]["per_category"][category][path[-1]] for r in results[v]])
                    for v in (better, worse))
            gain, se, call = verdict(a, b, lower)
            mark = f"**{call}**" if call != "tie" else call
            cells += [mean_std(a, digits), mean_std(b, digits),
                      f"{gain:+.{digits}f} ± {se:.{digits}f} {mark}"]
        lines.append(f"| {category} | " + " | ".join(cells) + " |")
    return lines
