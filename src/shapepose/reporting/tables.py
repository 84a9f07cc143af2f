"""The paper's tables (1-4, plus Stage I) from our metrics, as Markdown, LaTeX (booktabs) and CSV.

Each table is built as plain data (:class:`Table`) and rendered three ways. Numbers are rounded half
to even on their decimal value (so 0.5925 prints as 0.592, as in the paper) and every class mean is
recomputed here from the per-category values with an exact sum, which lets a test feed the paper's
own rows through this code and get the paper's means back. The best value of a column is bold among
the rows measured on the same dataset (the paper bolds per group for the same reason). The
per-category tables have one column per category for PASCAL3D+'s 12 (SynthPascal, PASCAL3D+);
for ObjectNet3D's 100 they are transposed: one row per category, one column per variant.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal
from pathlib import Path
from typing import Any, Union

import pandas as pd

from shapepose.atomic import atomic_path
from shapepose.categories import (CATEGORIES, DATASET_CATEGORIES, ROTATIONALLY_SYMMETRIC, SHORT_NAMES,
                                  short_name)
from shapepose.config import EMBEDDING_KINDS, Variant
from shapepose.errors import DataError
from shapepose.reporting import published

DATASET_LABELS: dict[str, str] = {"synth": "SynthPascal", "pascal3d": published.DATASET,
                                  "objectnet3d": "ObjectNet3D"}
METHOD_LABELS: dict[str, str] = {"none": published.OURS_NO_EMBEDDING,
                                 "entangled": published.OURS_NO_DISENTANGLING,
                                 "disentangled": published.OURS}
SUBSETS: tuple[str, ...] = ("default", "small", "large", "occluded", "truncated")
SUBSET_LABELS: dict[str, str] = {"default": "Default", "small": "Small objects",
                                 "large": "Large objects", "occluded": "Occluded objects",
                                 "truncated": "Truncated objects"}
TABLE_NAMES: tuple[str, ...] = ("pose_comparison", "retrieval_comparison", "pose_ablation",
                                "error_analysis", "robustness", "embedding", "embedding_pose")
SHIFTED = "shifted"   # the appearance-shifted test split's key in metrics/eval/<variant>.json
MISSING = "–"


@dataclass(frozen=True)
class Num:
    """A numeric cell: its value (None or NaN when not measured), decimals, and which way is better."""

    value: float | None
    digits: int
    better: str | None = None


Cell = Union[str, Num]


@dataclass(frozen=True)
class Table:
    """A table as data. Rows sharing a ``group`` compete for the bold best value of each column."""

    name: str
    caption: str
    headers: tuple[str, ...]
    latex_headers: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    groups: tuple[str, ...]


@dataclass(frozen=True)
class VariantMetrics:
    """One variant's evaluation metrics (``metrics/eval/<variant>.json``), validated."""

    name: str
    embedding: str
    bins: int
    dataset: str
    data: Mapping[str, Any]

    @property
    def method(self) -> str:
        return method_label(self.embedding, self.bins)

    @property
    def dataset_label(self) -> str:
        return DATASET_LABELS[self.dataset]


def method_label(embedding: str, bins: int) -> str:
    """The paper's name for a variant, e.g. ``Ours w/o embedding (8 bins)``."""
    return f"{METHOD_LABELS[embedding]} ({bins} bin{'' if bins == 1 else 's'})"


# ---------------------------------------------------------------- numbers

def _missing(value: float | None) -> bool:
    return value is None or not math.isfinite(value)


def rounded(value: float, digits: int) -> Decimal:
    """``value`` rounded half to even on its shortest decimal representation."""
    return Decimal(repr(float(value))).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_EVEN)


def format_number(value: float | None, digits: int) -> str:
    """Fixed-point text of ``value`` (``–`` when missing); identical for identical inputs."""
    if _missing(value):
        return MISSING
    number = rounded(value, digits)
    return f"{number.copy_abs() if number.is_zero() else number:f}"


def class_mean(values: Mapping[str, float | None] | Iterable[float | None]) -> float | None:
    """Mean over the categories that have a value (exact sum), None when none has."""
    items = values.values() if isinstance(values, Mapping) else values
    present = [float(v) for v in items if not _missing(v)]
    return math.fsum(present) / len(present) if present else None


# ---------------------------------------------------------------- rendering

def _best(table: Table) -> set[tuple[int, int]]:
    """(row, column) of the cells to print bold."""
    bold: set[tuple[int, int]] = set()
    for col in range(len(table.headers)):
        by_group: dict[str, list[tuple[int, Decimal, str]]] = {}
        for r, row in enumerate(table.rows):
            cell = row[col]
            if isinstance(cell, Num) and cell.better and not _missing(cell.value):
                by_group.setdefault(table.groups[r], []).append(
                    (r, rounded(cell.value, cell.digits), cell.better))
        for entries in by_group.values():
            directions = {e[2] for e in entries}
            if len(directions) != 1:
                raise ValueError(f"{table.name}: column {table.headers[col]!r} mixes directions")
            if len(entries) < 2:
                continue
            pick = min if directions == {"lower"} else max
            best = pick(e[1] for e in entries)
            bold.update((r, col) for r, value, _ in entries if value == best)
    return bold


def _texts(table: Table) -> list[list[str]]:
    return [[format_number(c.value, c.digits) if isinstance(c, Num) else c for c in row]
            for row in table.rows]


def _numeric_columns(table: Table) -> list[bool]:
    return [any(isinstance(row[c], Num) for row in table.rows) for c in range(len(table.headers))]


def latex_escape(text: str) -> str:
    """Escape LaTeX's special characters in plain text."""
    special = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
               "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
               "^": r"\textasciicircum{}", "–": "--", "π": r"$\pi$", "°": r"$^\circ$",
               "↓": r"$\downarrow$", "↑": r"$\uparrow$"}
    return "".join(special.get(ch, ch) for ch in text)


def to_markdown(table: Table) -> str:
    """GitHub Markdown: the caption, then the table (bold best values)."""
    bold = _best(table)
    texts = [[f"**{t}**" if (r, c) in bold else t for c, t in enumerate(row)]
             for r, row in enumerate(_texts(table))]
    frame = pd.DataFrame(texts, columns=list(table.headers))
    align = ["right" if n else "left" for n in _numeric_columns(table)]
    body = frame.to_markdown(index=False, tablefmt="github", disable_numparse=True, colalign=align)
    return f"{table.caption}\n\n{body}\n"


def to_latex(table: Table) -> str:
    """A booktabs ``table`` environment with the caption and label ``table:<name>``."""
    bold = _best(table)
    texts = [[rf"\textbf{{{latex_escape(t)}}}" if (r, c) in bold else latex_escape(t)
              for c, t in enumerate(row)] for r, row in enumerate(_texts(table))]
    frame = pd.DataFrame(texts, columns=list(table.latex_headers))
    spec = "".join("r" if n else "l" for n in _numeric_columns(table))
    return frame.style.hide(axis="index").to_latex(
        column_format=spec, hrules=True, caption=latex_escape(table.caption),
        label=f"table:{table.name}", position="ht", position_float="centering")


def to_csv(table: Table) -> str:
    """CSV with the printed (rounded) values, no markup; empty cells for missing values."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(table.headers)
    for row in _texts(table):
        writer.writerow(["" if t == MISSING else t for t in row])
    return buffer.getvalue()


def write_tables(tables: Sequence[Table], out_dir: str | Path) -> None:
    """Write ``<name>.md``, ``<name>.tex`` and ``<name>.csv`` of every table into ``out_dir``,
    replacing the directory atomically."""
    with atomic_path(out_dir, directory=True) as tmp:
        for table in tables:
            (tmp / f"{table.name}.md").write_text(to_markdown(table), encoding="utf-8")
            (tmp / f"{table.name}.tex").write_text(to_latex(table), encoding="utf-8")
            (tmp / f"{table.name}.csv").write_text(to_csv(table), encoding="utf-8")


# ---------------------------------------------------------------- reading metrics

def _is_number(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))


def _get(obj: Mapping[str, Any], dotted: str, path: Path, expected: str = "a number") -> Any:
    """The value at ``a.b.c`` in ``obj``; a DataError naming the file and field when absent or of
    the wrong kind (``expected`` is 'a number', 'a mapping', 'a string' or 'an integer')."""
    value: Any = obj
    for key in dotted.split("."):
        if not isinstance(value, Mapping) or key not in value:
            raise DataError(f"{path}: field '{dotted}' is missing (expected {expected})")
        value = value[key]
    ok = {"a number": _is_number(value), "a mapping": isinstance(value, Mapping),
          "a string": isinstance(value, str),
          "an integer": isinstance(value, int) and not isinstance(value, bool)}[expected]
    if not ok:
        raise DataError(f"{path}: field '{dotted}' must be {expected}, got {value!r}")
    return value


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise DataError(f"{path}: not found (expected a metrics JSON file)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object at the top level")
    return data


def _check_categories(data: Mapping[str, Any], field: str, path: Path, keys: tuple[str, ...],
                      known: tuple[str, ...]) -> None:
    per_category = _get(data, field, path, "a mapping")
    unknown = sorted(set(per_category) - set(known))
    if unknown:
        raise DataError(f"{path}: field '{field}' has unknown categories {unknown} "
                        f"(expected keys among {list(known)})")
    for cat in per_category:
        for key in keys:
            _get(data, f"{field}.{cat}.{key}", path)


def read_eval_metrics(path: str | Path, variant: str, row: Variant,
                      dataset: str | None = None) -> VariantMetrics:
    """Read and check ``metrics/eval/<variant>.json`` against the variant's params row (and the
    configured dataset, when given): stale or foreign metrics are a DataError, not a wrong table."""
    path = Path(path)
    data = _read_json(path)
    for field, expected in (("variant", variant), ("embedding", row.embedding),
                            ("bins", row.bins)):
        got = _get(data, field, path, "an integer" if field == "bins" else "a string")
        if got != expected:
            raise DataError(f"{path}: field '{field}' is {got!r}, expected {expected!r} "
                            f"(params.yaml variants.{variant}); re-run evaluate@{variant}")
    got_dataset = _get(data, "dataset", path, "a string")
    if got_dataset not in DATASET_LABELS:
        raise DataError(f"{path}: field 'dataset' must be one of {sorted(DATASET_LABELS)}, "
                        f"got {got_dataset!r}")
    if dataset is not None and got_dataset != dataset:
        raise DataError(f"{path}: field 'dataset' is {got_dataset!r} but params.yaml data.name is "
                        f"{dataset!r}; re-run evaluate@{variant}")
    for field in ("pose.mean.med_err_deg", "pose.mean.acc_pi6", "pose.pooled.med_err_deg",
                  "pose.pooled.acc_pi6", "retrieval.mean.top1", "retrieval.pooled.top1"):
        _get(data, field, path)
    _get(data, "retrieval.method", path, "a string")
    # A variant without an embedding retrieves by its classifier; one with an embedding by the
    # nearest embedding (always by L2, the paper's search), and by its classifier only when it has
    # one (not with the triplet loss).
    _get(data, "retrieval.by_embedding_l2.mean.top1" if row.embedding != "none"
         else "retrieval.by_classifier.mean.top1", path)
    known = DATASET_CATEGORIES[got_dataset]
    _check_categories(data, "pose.per_category", path, ("med_err_deg", "acc_pi6"), known)
    _check_categories(data, "retrieval.per_category", path, ("top1",), known)
    for subset in SUBSETS:
        for field in ("n", "pose.mean.med_err_deg", "pose.mean.acc_pi6", "retrieval.mean.top1"):
            _get(data, f"subsets.{subset}.{field}", path)
    return VariantMetrics(variant, row.embedding, row.bins, got_dataset, data)


def read_all_eval_metrics(variants: Mapping[str, Variant], eval_dir: str | Path,
                          dataset: str | None = None) -> list[VariantMetrics]:
    """Every variant of ``variants`` (in params order) from ``eval_dir/<variant>.json``."""
    return [read_eval_metrics(Path(eval_dir) / f"{name}.json", name, row, dataset)
            for name, row in variants.items()]


def read_bin_spacing(bins_dir: str | Path) -> dict[int, float | None]:
    """Mean nearest-neighbour spacing (degrees) of each bin set in ``bins_dir/<N>.json``."""
    spacing: dict[int, float | None] = {}
    for path in sorted(Path(bins_dir).glob("*.json")):
        data = _read_json(path)
        n = _get(data, "n", path, "an integer")
        if path.stem != str(n):
            raise DataError(f"{path}: field 'n' is {n}, expected {path.stem} (the file name)")
        spacing[n] = _get(data, "nn_spacing_deg.mean", path)
    return spacing


def read_embedding_metrics(embedding_dir: str | Path) -> dict[str, dict[str, float | None]]:
    """Scalar metrics of each Stage I network in ``embedding_dir/<embedding>.json`` (nested keys dotted)."""
    paths = sorted(Path(embedding_dir).glob("*.json"),
                   key=lambda p: (EMBEDDING_KINDS.index(p.stem) if p.stem in EMBEDDING_KINDS
                                  else len(EMBEDDING_KINDS), p.stem))
    result: dict[str, dict[str, float | None]] = {}
    for path in paths:
        flat: dict[str, float | None] = {}
        stack: list[tuple[str, Any]] = list(_read_json(path).items())
        while stack:
            key, value = stack.pop()
            if isinstance(value, Mapping):
                stack.extend((f"{key}.{k}", v) for k, v in value.items())
            elif _is_number(value):
                flat[key] = value
        result[path.stem] = dict(sorted(flat.items()))
    return result


# ---------------------------------------------------------------- the tables

POSE_METRICS = (("med_err_deg", "MedErr ↓", r"$\downarrow$\textit{MedErr}", 1, 1, "lower"),
                ("acc_pi6", "Acc_π/6 ↑", r"$\uparrow$\textit{Acc}$_{\pi/6}$", 2, 4, "higher"))
CATEGORY_HEADERS = tuple(SHORT_NAMES[c] for c in CATEGORIES)


def _our_label_cells(v: VariantMetrics) -> tuple[str, str, str]:
    return v.method, v.name, v.dataset_label


def _pascal_columns(variants: Sequence[VariantMetrics]) -> bool:
    """Whether the per-category tables have one column per PASCAL3D+ category (else transposed)."""
    return all(DATASET_CATEGORIES[v.dataset] == CATEGORIES for v in variants)


def _present_categories(variants: Sequence[VariantMetrics], section: str) -> list[str]:
    """The categories measured by any variant, in the dataset's order."""
    present = {c for v in variants for c in v.data[section]["per_category"]}
    return [c for c in DATASET_CATEGORIES[variants[0].dataset] if c in present]


def _headers(first: tuple[str, ...], variants: Sequence[VariantMetrics]) -> tuple[tuple[str, ...],
                                                                                  tuple[str, ...]]:
    headers = (*first, *(v.name for v in variants))
    return headers, tuple(latex_escape(h) for h in headers)


def pose_comparison(variants: Sequence[VariantMetrics]) -> Table:
    """Table 1 (category-agnostic): per-category MedErr and Acc_π/6, published rows beside ours
    (transposed, without the PASCAL3D+ rows, for a dataset of other categories)."""
    if not _pascal_columns(variants):
        return _pose_by_category(variants)
    rows: list[tuple[Cell, ...]] = []
    groups: list[str] = []
    published_rows = {"med_err_deg": published.POSE_MED_ERR, "acc_pi6": published.POSE_ACC_PI6}
    for key, header, _, cat_digits, mean_digits, better in POSE_METRICS:
        metric = header.split()[0]
        for row in published_rows[key]:
            values = [row.values[c] for c in CATEGORIES]
            rows.append((metric, row.method, MISSING, published.DATASET,
                         *(Num(v, cat_digits, better) for v in values),
                         Num(class_mean(values), mean_digits, better), Num(None, mean_digits)))
            groups.append(f"{key}|{published.DATASET}")
        for v in variants:
            per_cat = v.data["pose"]["per_category"]
            values = [per_cat[c][key] if c in per_cat else None for c in CATEGORIES]
            rows.append((metric, *_our_label_cells(v), *(Num(x, cat_digits, better) for x in values),
                         Num(class_mean(values), mean_digits, better),
                         Num(v.data["pose"]["pooled"][key], mean_digits, better)))
            groups.append(f"{key}|{v.dataset_label}")
    headers = ("Metric", "Method", "Variant", "Dataset", *CATEGORY_HEADERS, "Mean", "Pooled")
    return Table("pose_comparison",
                 "Pose estimation, category-agnostic (paper Table 1). Published rows: PASCAL3D+; "
                 "ours: the dataset named. Mean = class mean of the per-category values; "
                 "Pooled = over all instances. Bold: best among rows on the same dataset.",
                 headers, headers, tuple(rows), tuple(groups))


def _pose_by_category(variants: Sequence[VariantMetrics]) -> Table:
    """Table 1 transposed: a row per category (and Mean, Pooled) and metric, a column per variant."""
    rows: list[tuple[Cell, ...]] = []
    for key, header, _, cat_digits, mean_digits, _ in POSE_METRICS:
        metric = header.split()[0]
        for cat in _present_categories(variants, "pose"):
            rows.append((metric, short_name(cat),
                         *(Num(v.data["pose"]["per_category"].get(cat, {}).get(key), cat_digits)
                           for v in variants)))
        rows.append((metric, "Mean", *(Num(class_mean(
            {c: x[key] for c, x in v.data["pose"]["per_category"].items()}), mean_digits)
            for v in variants)))
        rows.append((metric, "Pooled", *(Num(v.data["pose"]["pooled"][key], mean_digits)
                                         for v in variants)))
    headers, latex = _headers(("Metric", "Category"), variants)
    return Table("pose_comparison",
                 f"Pose estimation per category, category-agnostic (paper Table 1, transposed for "
                 f"{variants[0].dataset_label}'s categories): one column per variant. Mean = class "
                 "mean of the per-category values; Pooled = over all instances.",
                 headers, latex, tuple(rows), tuple(str(k) for k in range(len(rows))))


# The searches of the retrieval tables' last columns: (key in metrics' `retrieval`, column title).
SEARCH_COLUMNS = (("by_embedding_l2", "Mean (embedding, L2)"),
                  ("by_embedding_mahalanobis", "Mean (embedding, Mahalanobis)"),
                  ("by_classifier", "Mean (classifier)"))


def _search_top1(retrieval: Mapping, key: str) -> float | None:
    """The class-mean Top-1 of one search (None where the variant has no such search)."""
    return retrieval.get(key, {}).get("mean", {}).get("top1")


def _retrieval_by_category(variants: Sequence[VariantMetrics]) -> Table:
    """Table 2 transposed: a row per category (and the means), a column per variant."""
    retrieval = [v.data["retrieval"] for v in variants]
    rows: list[tuple[Cell, ...]] = [("Retrieved by", *(r["method"] for r in retrieval))]
    for cat in _present_categories(variants, "retrieval"):
        rows.append((short_name(cat), *(Num(r["per_category"].get(cat, {}).get("top1"), 2)
                                        for r in retrieval)))
    rows.append(("Mean", *(Num(class_mean({c: x["top1"] for c, x in r["per_category"].items()}), 3)
                           for r in retrieval)))
    rows.append(("Pooled", *(Num(r["pooled"]["top1"], 3) for r in retrieval)))
    for key, label in SEARCH_COLUMNS:
        rows.append((label, *(Num(_search_top1(r, key), 3) for r in retrieval)))
    headers, latex = _headers(("Category",), variants)
    return Table("retrieval_comparison",
                 f"3D model retrieval, Top-1 accuracy with ground-truth boxes (paper Table 2, "
                 f"transposed for {variants[0].dataset_label}'s categories): one column per "
                 "variant. Mean = class mean of the per-category values of the primary retrieval.",
                 headers, latex, tuple(rows), tuple(str(k) for k in range(len(rows))))


def retrieval_comparison(variants: Sequence[VariantMetrics]) -> Table:
    """Table 2: per-category Top-1 retrieval of every variant, with the published rows
    (transposed, without the PASCAL3D+ rows, for a dataset of other categories)."""
    if not _pascal_columns(variants):
        return _retrieval_by_category(variants)
    rows: list[tuple[Cell, ...]] = []
    groups: list[str] = []
    for row in published.RETRIEVAL_TOP1:
        values = [row.values[c] for c in CATEGORIES]
        rows.append((row.method, MISSING, published.DATASET, MISSING,
                     *(Num(x, 2, "higher") for x in values), Num(class_mean(values), 3, "higher"),
                     Num(None, 3), *(Num(None, 3) for _ in SEARCH_COLUMNS)))
        groups.append(published.DATASET)
    order = {"none": 0, "entangled": 1, "disentangled": 2}
    for v in sorted(variants, key=lambda v: (order[v.embedding], v.bins, v.name)):
        retrieval = v.data["retrieval"]
        per_cat = retrieval["per_category"]
        values = [per_cat[c]["top1"] if c in per_cat else None for c in CATEGORIES]
        rows.append((*_our_label_cells(v), retrieval["method"],
                     *(Num(x, 2, "higher") for x in values), Num(class_mean(values), 3, "higher"),
                     Num(retrieval["pooled"]["top1"], 3, "higher"),
                     *(Num(_search_top1(retrieval, key), 3, "higher") for key, _ in SEARCH_COLUMNS)))
        groups.append(v.dataset_label)
    headers = ("Method", "Variant", "Dataset", "Retrieved by", *CATEGORY_HEADERS, "Mean", "Pooled",
               *(label for _, label in SEARCH_COLUMNS))
    return Table("retrieval_comparison",
                 "3D model retrieval, Top-1 accuracy with ground-truth boxes (paper Table 2). "
                 "Mean = class mean of the per-category values of the primary retrieval (the nearest "
                 "embedding by L2, the paper's search; the classifier without an embedding); the last "
                 "three columns are the class means of each search: the embedding by L2, the "
                 "embedding under the Mahalanobis metric fitted on the training residuals (closed "
                 "database only), the classifier.",
                 headers, headers, tuple(rows), tuple(groups))


def pose_ablation(variants: Sequence[VariantMetrics], spacing: Mapping[int, float | None]) -> Table:
    """Table 3: class-mean MedErr and Acc_π/6 of every variant, with each bin set's spacing."""
    rows: list[tuple[Cell, ...]] = []
    groups: list[str] = []
    for row in published.POSE_ABLATION:
        label = row.method if row.bins is None else method_label(row.embedding, row.bins)
        rows.append((label, MISSING, published.DATASET,
                     Num(row.bins, 0), Num(spacing.get(row.bins) if row.bins else None, 1),
                     Num(row.med_err_deg, 1, "lower"), Num(row.acc_pi6, 4, "higher"),
                     Num(None, 1), Num(None, 4)))
        groups.append(published.DATASET)
    for v in variants:
        if v.bins not in spacing:
            raise DataError(f"metrics/bins/{v.bins}.json: not found (the spacing of variant "
                            f"{v.name}'s {v.bins} bins)")
        per_cat = v.data["pose"]["per_category"]
        pooled = v.data["pose"]["pooled"]
        rows.append((*_our_label_cells(v), Num(v.bins, 0), Num(spacing[v.bins], 1),
                     Num(class_mean({c: x["med_err_deg"] for c, x in per_cat.items()}), 1, "lower"),
                     Num(class_mean({c: x["acc_pi6"] for c, x in per_cat.items()}), 4, "higher"),
                     Num(pooled["med_err_deg"], 1, "lower"), Num(pooled["acc_pi6"], 4, "higher")))
        groups.append(v.dataset_label)
    headers = ("Method", "Variant", "Dataset", "Bins", "Spacing (°)", "MedErr ↓", "Acc_π/6 ↑",
               "MedErr pooled ↓", "Acc_π/6 pooled ↑")
    latex = ("Method", "Variant", "Dataset", "Bins", r"Spacing ($^\circ$)",
             r"$\downarrow$\textit{MedErr}", r"$\uparrow$\textit{Acc}$_{\pi/6}$",
             r"$\downarrow$\textit{MedErr} pooled", r"$\uparrow$\textit{Acc}$_{\pi/6}$ pooled")
    return Table("pose_ablation",
                 "Ablation on pose estimation (paper Table 3): class means, and pooled over all "
                 "instances. Spacing: mean geodesic distance from a bin to its nearest neighbour.",
                 headers, latex, tuple(rows), tuple(groups))


def error_analysis(variants: Sequence[VariantMetrics]) -> Table:
    """Table 4: retrieval and pose (class means) on default / small / large / occluded / truncated."""
    rows: list[tuple[Cell, ...]] = []
    groups: list[str] = []
    for subset in SUBSETS:
        row = published.ERROR_ANALYSIS[subset]
        rows.append((published.OURS, MISSING, published.DATASET, SUBSET_LABELS[subset], Num(None, 0),
                     Num(row.top1, 3), Num(row.med_err_deg, 2), Num(row.acc_pi6, 4)))
        groups.append(published.DATASET)
    for v in variants:
        for subset in SUBSETS:
            s = v.data["subsets"][subset]
            rows.append((*_our_label_cells(v), SUBSET_LABELS[subset], Num(s["n"], 0),
                         Num(s["retrieval"]["mean"]["top1"], 3),
                         Num(s["pose"]["mean"]["med_err_deg"], 2), Num(s["pose"]["mean"]["acc_pi6"], 4)))
            groups.append(v.dataset_label)
    headers = ("Method", "Variant", "Dataset", "Setting", "n", "Top-1 ↑", "MedErr ↓", "Acc_π/6 ↑")
    latex = ("Method", "Variant", "Dataset", "Setting", "$n$", r"$\uparrow$Top-1",
             r"$\downarrow$\textit{MedErr}", r"$\uparrow$\textit{Acc}$_{\pi/6}$")
    return Table("error_analysis",
                 "Error analysis by object characteristics (paper Table 4), class means. Small / "
                 "large: bottom / top third by box size; occluded and truncated objects are outside "
                 "the default set.",
                 headers, latex, tuple(rows), tuple(groups))


def robustness(variants: Sequence[VariantMetrics]) -> Table:
    """Every variant on the default test set and on the appearance-shifted split (class means), and
    the share of its Acc_π/6 that survives the shift. Variants without a shifted split are left out."""
    rows: list[tuple[Cell, ...]] = []
    for v in variants:
        shifted = v.data.get(SHIFTED)
        if not shifted:
            continue
        cells: list[Cell] = [*_our_label_cells(v)]
        for figures in (v.data, shifted):
            cells += [Num(figures["pose"]["mean"]["med_err_deg"], 1, "lower"),
                      Num(figures["pose"]["mean"]["acc_pi6"], 4, "higher"),
                      Num(figures["retrieval"]["mean"]["top1"], 3, "higher")]
        default_acc, shifted_acc = v.data["pose"]["mean"]["acc_pi6"], shifted["pose"]["mean"]["acc_pi6"]
        ratio = None if _missing(default_acc) or _missing(shifted_acc) or not default_acc else shifted_acc / default_acc
        rows.append((*cells, Num(ratio, 2, "higher")))
    headers = ("Method", "Variant", "Dataset", "MedErr ↓", "Acc_π/6 ↑", "Top-1 ↑", "MedErr shifted ↓",
               "Acc_π/6 shifted ↑", "Top-1 shifted ↑", "Acc kept ↑")
    latex = ("Method", "Variant", "Dataset", r"$\downarrow$\textit{MedErr}", r"$\uparrow$\textit{Acc}$_{\pi/6}$",
             r"$\uparrow$Top-1", r"$\downarrow$\textit{MedErr} (shifted)",
             r"$\uparrow$\textit{Acc}$_{\pi/6}$ (shifted)", r"$\uparrow$Top-1 (shifted)", "Acc kept")
    return Table("robustness",
                 "Robustness to appearance: the default test set beside the appearance-shifted split "
                 "(one plain colour per object, light from below and the side, smooth shading, "
                 "held-out backgrounds, uniform azimuth), class means on each split's default set. "
                 "Acc kept = Acc_π/6 shifted / Acc_π/6.",
                 headers, latex, tuple(rows), tuple(r[2] for r in rows))


EMBEDDING_COLUMNS = ("shape_acc_rotated", "shape_retrieval_rotated_top1", "pose_med_err_deg",
                     "pose_acc_pi6")
PER_CATEGORY_KEY = "pose_per_category"   # Stage I's per-category pose errors (their own table)


def _direction(key: str) -> str | None:
    if "err" in key or "loss" in key:
        return "lower"
    if "acc" in key or "top" in key:
        return "higher"
    return None


def embedding_table(metrics: Mapping[str, Mapping[str, float | None]]) -> Table:
    """Stage I: the embedding networks' shape and pose metrics on rotated voxels, one row per embedding."""
    extra = sorted({k for m in metrics.values() for k in m
                    if not k.startswith(PER_CATEGORY_KEY)} - set(EMBEDDING_COLUMNS))
    keys = [k for k in EMBEDDING_COLUMNS if any(k in m for m in metrics.values())] + extra
    digits = {k: 0 if all(isinstance(m.get(k, 0), int) for m in metrics.values())
              else 2 if k.endswith("deg") else 4 for k in keys}
    rows = tuple((embedding, *(Num(m.get(k), digits[k], _direction(k)) for k in keys))
                 for embedding, m in metrics.items())
    headers = ("Embedding", *keys)
    return Table("embedding",
                 "Stage I embedding networks on randomly rotated voxel models (shape accuracy and "
                 "retrieval, pose error).",
                 headers, tuple(latex_escape(h) for h in headers), rows, ("stage1",) * len(rows))


def embedding_pose_table(metrics: Mapping[str, Mapping[str, float | None]]) -> Table:
    """Stage I: the pose head's median error per category on randomly rotated voxels, the mean
    over categories and the mean over those without rotational symmetry."""
    categories = [c for c in CATEGORIES
                  if any(f"{PER_CATEGORY_KEY}.{c}.med_err_deg" in m for m in metrics.values())]
    rows = tuple((embedding, *(Num(m.get(f"{PER_CATEGORY_KEY}.{c}.med_err_deg"), 1, "lower")
                              for c in categories),
                  Num(class_mean([m.get(f"{PER_CATEGORY_KEY}.{c}.med_err_deg") for c in categories]), 1, "lower"),
                  Num(m.get("pose_med_err_deg_asymmetric_mean"), 1, "lower"))
                 for embedding, m in metrics.items())
    headers = ("Embedding", *(SHORT_NAMES[c] for c in categories), "Mean", "Mean w/o symmetric")
    return Table("embedding_pose",
                 "Stage I pose head: median rotation error (degrees) per category on randomly rotated "
                 "voxel models; the last column leaves out the categories with rotationally symmetric "
                 f"models ({', '.join(SHORT_NAMES[c] for c in ROTATIONALLY_SYMMETRIC)}).",
                 headers, tuple(latex_escape(h) for h in headers), rows, ("stage1",) * len(rows))


def build_tables(variants: Mapping[str, Variant], metrics_dir: str | Path = "metrics",
                 dataset: str | None = None) -> list[Table]:
    """All report tables from ``metrics_dir`` (``eval/``, ``bins/``, ``embedding/``)."""
    metrics_dir = Path(metrics_dir)
    measured = read_all_eval_metrics(variants, metrics_dir / "eval", dataset)
    spacing = read_bin_spacing(metrics_dir / "bins")
    embedding = read_embedding_metrics(metrics_dir / "embedding")
    return [pose_comparison(measured), retrieval_comparison(measured),
            pose_ablation(measured, spacing), error_analysis(measured), robustness(measured),
            embedding_table(embedding), embedding_pose_table(embedding)]


__all__ = ["Num", "Table", "VariantMetrics", "method_label", "rounded", "format_number",
           "class_mean", "to_markdown", "to_latex", "to_csv", "write_tables", "read_eval_metrics",
           "read_all_eval_metrics", "read_bin_spacing", "read_embedding_metrics", "pose_comparison",
           "retrieval_comparison", "pose_ablation", "error_analysis", "robustness", "embedding_table",
           "embedding_pose_table",
           "build_tables", "TABLE_NAMES", "DATASET_LABELS"]
