"""The report's figures: qualitative results, failure cases, error CDFs, embedding space, training.

Every figure is a :class:`matplotlib.figure.Figure` (Agg canvas, no pyplot state) of a fixed size
and dpi, built from data passed in, so the same inputs give the same PNG bytes. Overlays are drawn
by the project's renderer (:mod:`shapepose.synth.render`) with the PASCAL3D+ camera of each row.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import trimesh
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from shapepose.atomic import atomic_path
from shapepose.categories import category_list, short_name
from shapepose.config import EMBEDDING_KINDS, Variant
from shapepose.data.instances import PRED_ROTATION_COLUMNS, ROTATION_COLUMNS
from shapepose.data.meshes import read_cad_models
from shapepose.data.targets import Targets, read_targets
from shapepose.errors import DataError
from shapepose.geometry.pose_error import ACC_THRESHOLD_DEG
from shapepose.reporting.tables import method_label
from shapepose.synth.render import RenderItem, overlay

DPI = 100
SEED = 0
GT_COLOR = (60, 220, 60)
PRED_COLOR = (0, 200, 255)
CROP_MARGIN = 0.15
FIGURE_NAMES = ("qualitative", "failures_pose", "failures_retrieval", "error_cdf",
                "embedding_space", "training_curves")
PREDICTION_COLUMNS = ("instance_id", "image_path", "category", "shape_id", "x1", "y1", "x2", "y2",
                      "img_w", "img_h", "truncated", "occluded", "in_default", "rot_err_deg",
                      "pred_px", "pred_py", "pred_distance", "focal", "viewport", "pred_shape_id",
                      "retrieval_correct", *ROTATION_COLUMNS, *PRED_ROTATION_COLUMNS)
GT_CAMERA_COLUMNS = ("px", "py", "distance")
CATEGORY_COLORS = tuple(colormaps["tab20"].colors[i] for i in (*range(0, 20, 2), 1, 5))
QUALITATIVE_CATEGORIES = 12  # the paper's Fig. 3: four rows of three categories
LEGEND_CATEGORIES = 24       # more categories than this get no legend


def category_color(index: int, n: int) -> tuple[float, ...]:
    """The colour of the ``index``-th of ``n`` categories: the fixed 12 for PASCAL3D+'s, a
    continuous colour map beyond."""
    if n <= len(CATEGORY_COLORS):
        return CATEGORY_COLORS[index]
    return tuple(colormaps["turbo"](index / max(1, n - 1)))


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write ``fig`` as PNG at the fixed dpi, atomically, without a timestamp in the metadata."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI, metadata={"Software": None})


def _require_columns(df: pd.DataFrame, columns: Sequence[str], path: Path | str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise DataError(f"{path}: missing columns {missing} (expected {list(columns)})")


def _message(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=9, transform=ax.transAxes)
    ax.set_axis_off()


# ---------------------------------------------------------------- error CDF

def read_cdf(path: str | Path) -> pd.DataFrame:
    """``metrics/eval/cdf/<variant>.csv``: columns ``error_deg, fraction``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not found (expected the rotation error CDF of a variant)")
    df = pd.read_csv(path)
    _require_columns(df, ("error_deg", "fraction"), path)
    return df


def error_cdf_figure(cdfs: Mapping[str, pd.DataFrame]) -> Figure:
    """Rotation error CDF on the default test set, one line per labelled variant."""
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    for index, (label, df) in enumerate(cdfs.items()):
        ax.plot(df["error_deg"], df["fraction"], drawstyle="steps-post", label=label,
                color=f"C{index % 10}", linewidth=1.4)
    ax.axvline(ACC_THRESHOLD_DEG, color="0.5", linestyle=":", linewidth=1)
    ax.text(31, 0.02, "π/6", color="0.4", fontsize=8)
    ax.set(xlim=(0, 180), ylim=(0, 1), xlabel="rotation error (degrees)",
           ylabel="fraction of instances", title="Rotation error CDF (default test set)")
    ax.grid(alpha=0.3)
    if cdfs:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- training curves

def read_dvclive_logs(run_dir: str | Path) -> dict[str, pd.DataFrame]:
    """Every step series of a DVCLive directory: log name (``train/loss``) -> (step, value)."""
    run_dir = Path(run_dir)
    root = run_dir / "plots" / "metrics"
    logs: dict[str, pd.DataFrame] = {}
    for path in sorted(root.rglob("*.tsv")):
        name = path.relative_to(root).with_suffix("").as_posix()
        df = pd.read_csv(path, sep="\t")
        _require_columns(df, ("step", path.stem), path)
        logs[name] = df[["step", path.stem]].rename(columns={path.stem: "value"})
    return logs


def training_curves_figure(runs: Mapping[str, Mapping[str, Mapping[str, pd.DataFrame]]]) -> Figure:
    """One panel per (network, log name), one line per run: ``runs[network][run][name]``.

    Series whose name says loss are drawn on a log scale when all positive.
    """
    panels = sorted({(network, name) for network, by_run in runs.items()
                     for logs in by_run.values() for name in logs},
                    key=lambda p: (list(runs).index(p[0]), p[1]))
    ncols = 4
    nrows = max(1, -(-len(panels) // ncols))
    fig = Figure(figsize=(4.0 * ncols, 2.9 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    if not panels:
        _message(axes[0], "no DVCLive training logs found")
    for ax, (network, name) in zip(axes, panels):
        positive = True
        for index, (run, logs) in enumerate(runs[network].items()):
            if name in logs:
                df = logs[name]
                ax.plot(df["step"], df["value"], label=run, color=f"C{index % 10}", linewidth=1.1)
                positive &= bool((df["value"] > 0).all())
        if "loss" in name and positive:
            ax.set_yscale("log")
        ax.set_title(f"{network}: {name}", fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in axes[len(panels):] if panels else axes[1:]:
        ax.set_axis_off()
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- embedding space

def pca_2d(x: np.ndarray, *others: np.ndarray) -> tuple[np.ndarray, ...]:
    """Project ``x`` (and ``others``, with x's mean and axes) on x's first two principal axes.

    Each axis's sign is fixed so that its largest loading is positive: deterministic output.
    """
    x = np.asarray(x, np.float64)
    mean = x.mean(axis=0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    axes = vt[:2]
    if len(axes) < 2:
        axes = np.vstack([axes, np.zeros((2 - len(axes), x.shape[1]))])
    signs = np.sign(axes[np.arange(2), np.abs(axes).argmax(axis=1)])
    axes = axes * np.where(signs == 0, 1.0, signs)[:, None]
    return tuple((np.asarray(a, np.float64) - mean) @ axes.T for a in (x, *others))


def embedding_space_figure(sets: Sequence[Targets], instances: pd.DataFrame,
                           shape_categories: np.ndarray, max_points: int = 2000) -> Figure:
    """Per embedding: shape vectors by category, by model within one category, and pose
    vectors by azimuth (PCA to 2D). ``shape_categories[shape_id]`` names each database model."""
    rng = np.random.default_rng(SEED)
    rows = np.sort(rng.choice(len(instances), size=min(max_points, len(instances)), replace=False))
    cats = instances["category"].to_numpy()[rows]
    shape_ids = instances["shape_id"].to_numpy()[rows]
    counts = pd.Series(shape_categories).value_counts()
    order = category_list({*cats, *shape_categories})
    focus = next((c for c in order if counts.get(c, 0) >= 2 and (cats == c).any()), None)
    fig = Figure(figsize=(14.0, 4.3 * max(1, len(sets))))
    axes = fig.subplots(max(1, len(sets)), 3, squeeze=False)
    if not sets:
        _message(axes[0, 0], "no target embeddings found")
        for ax in axes[0, 1:]:
            ax.set_axis_off()
    for row_axes, emb in zip(axes, sets):
        shape, db = pca_2d(emb.vectors[rows, emb.shape_slice], emb.shape_db[:, emb.shape_slice])
        ax = row_axes[0]
        for index, cat in enumerate(order):
            sel, dsel = cats == cat, shape_categories == cat
            color = category_color(index, len(order))
            if sel.any():
                ax.scatter(*shape[sel].T, s=4, color=color, alpha=0.5, label=short_name(cat))
            if dsel.any():
                ax.scatter(*db[dsel].T, s=40, marker="*", color=color, edgecolor="k", linewidth=0.4)
        ax.set_title(f"{emb.embedding}: shape vectors by category (★ database)", fontsize=9)
        if len(set(cats)) <= LEGEND_CATEGORIES:
            ax.legend(fontsize=6, markerscale=2, ncol=2)
        ax = row_axes[1]
        if focus is None:
            _message(ax, "no category with two models")
        else:
            sel = cats == focus
            ids = np.flatnonzero(shape_categories == focus)
            focus_shape, focus_db = pca_2d(emb.vectors[rows[sel], emb.shape_slice],
                                           emb.shape_db[ids, emb.shape_slice])
            for index, sid in enumerate(ids):
                color = f"C{index % 10}"
                ax.scatter(*focus_shape[shape_ids[sel] == sid].T, s=6, color=color, alpha=0.6,
                           label=f"model {sid}")
                ax.scatter(*focus_db[index], s=60, marker="*", color=color, edgecolor="k",
                           linewidth=0.4)
            ax.set_title(f"{emb.embedding}: shape vectors of {focus} by model", fontsize=9)
            ax.legend(fontsize=6, ncol=2)
        ax = row_axes[2]
        (pose,) = pca_2d(emb.vectors[rows, emb.pose_slice])
        points = ax.scatter(*pose.T, s=4, c=instances["azimuth"].to_numpy()[rows], cmap="twilight",
                            vmin=0, vmax=360)
        fig.colorbar(points, ax=ax, label="azimuth (°)")
        ax.set_title(f"{emb.embedding}: pose vectors by azimuth", fontsize=9)
        for ax in row_axes:
            ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- overlays

def read_predictions(path: str | Path, instances: pd.DataFrame | None = None) -> pd.DataFrame:
    """``data/eval/<variant>/predictions.parquet`` with the GT camera (px, py, distance), taken
    from ``instances`` (joined on instance_id) when the predictions do not carry it."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not found (run the evaluate stage)")
    pred = pd.read_parquet(path)
    _require_columns(pred, PREDICTION_COLUMNS, path)
    if not set(GT_CAMERA_COLUMNS) <= set(pred.columns):
        if instances is None:
            raise DataError(f"{path}: no GT camera columns {list(GT_CAMERA_COLUMNS)} and no "
                            f"instance table to join them from")
        _require_columns(instances, ("instance_id", *GT_CAMERA_COLUMNS), "instances.parquet")
        pred = pred.merge(instances[["instance_id", *GT_CAMERA_COLUMNS]], on="instance_id",
                          how="left", validate="one_to_one")
        if pred["distance"].isna().any():
            raise DataError(f"{path}: instance_id values missing from instances.parquet")
    return pred


def pick_qualitative(pred: pd.DataFrame) -> dict[str, pd.Series | None]:
    """One good default-set example per category of the test set (None where it has no default
    instance): retrieval correct first, then the smallest rotation error, then the smallest
    instance_id (deterministic)."""
    pool = pred[pred["in_default"].astype(bool)].assign(_wrong=lambda d: ~d["retrieval_correct"])
    pool = pool.sort_values(["_wrong", "rot_err_deg", "instance_id"], kind="mergesort")
    first = pool.groupby("category", sort=False).head(1).set_index("category")
    present = set(pred["category"])
    return {cat: first.loc[cat] if cat in first.index else None
            for cat in category_list(present) if cat in present}


def pick_pose_failures(pred: pd.DataFrame, k: int = 8) -> pd.DataFrame:
    """The ``k`` largest rotation errors over all test instances (truncated and occluded included)."""
    return pred.sort_values(["rot_err_deg", "instance_id"], ascending=[False, True],
                            kind="mergesort").head(k)


def pick_retrieval_failures(pred: pd.DataFrame, k: int = 8) -> pd.DataFrame:
    """Up to ``k`` wrong retrievals, spread over categories (round robin in category order); within
    a category the best-posed first, so the overlay shows the shape error rather than a pose error."""
    wrong = pred[~pred["retrieval_correct"].astype(bool)]
    wrong = wrong.sort_values(["rot_err_deg", "instance_id"], kind="mergesort")
    order = {c: i for i, c in enumerate(category_list(wrong["category"]))}
    wrong = wrong.assign(_rank=wrong.groupby("category").cumcount(),
                         _cat=wrong["category"].map(order))
    return wrong.sort_values(["_rank", "_cat"], kind="mergesort").head(k)


def crop_window(row: pd.Series, margin: float = CROP_MARGIN) -> tuple[int, int, int, int]:
    """Square window around the box, ``margin`` of its size added, clipped to the image."""
    cx, cy = (row["x1"] + row["x2"]) / 2, (row["y1"] + row["y2"]) / 2
    half = max(row["x2"] - row["x1"], row["y2"] - row["y1"]) * (1 + 2 * margin) / 2
    x1, y1 = int(max(0, np.floor(cx - half))), int(max(0, np.floor(cy - half)))
    x2, y2 = int(min(row["img_w"], np.ceil(cx + half))), int(min(row["img_h"], np.ceil(cy + half)))
    return x1, y1, max(x2, x1 + 1), max(y2, y1 + 1)


def read_image(path: Path) -> np.ndarray:
    """An RGB uint8 image."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: not found or not an image (column image_path of the predictions)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _item(mesh: trimesh.Trimesh, row: pd.Series, predicted: bool, origin: tuple[int, int]) -> RenderItem:
    """The row's GT or predicted camera for an image cropped at ``origin`` (x, y): cropping only
    moves the principal point."""
    prefix, cam = ("p", ("pred_px", "pred_py", "pred_distance")) if predicted else ("r", GT_CAMERA_COLUMNS)
    rotation = np.array([[row[f"{prefix}{i}{j}"] for j in range(3)] for i in range(3)], np.float64)
    return RenderItem(np.asarray(mesh.vertices), np.asarray(mesh.faces), rotation,
                      float(row[cam[2]]), float(row[cam[0]]) - origin[0],
                      float(row[cam[1]]) - origin[1], float(row["focal"]), float(row["viewport"]))


def overlay_panels(row: pd.Series, meshes: Mapping[int, trimesh.Trimesh],
                   data_root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(crop, GT model at GT pose over the crop, retrieved model at predicted pose over the crop)."""
    for key in ("shape_id", "pred_shape_id"):
        if int(row[key]) not in meshes:
            raise DataError(f"predictions: {key} {int(row[key])} of instance {row['instance_id']} "
                            f"is not in the CAD store (expected one of 0..{max(meshes)})")
    image = read_image(data_root / row["image_path"])
    if image.shape[:2] != (int(row["img_h"]), int(row["img_w"])):
        raise DataError(f"{data_root / row['image_path']}: size {image.shape[1]}x{image.shape[0]}, "
                        f"expected img_w x img_h = {row['img_w']}x{row['img_h']}")
    x1, y1, x2, y2 = crop_window(row)
    crop = np.ascontiguousarray(image[y1:y2, x1:x2])
    gt = overlay(crop, _item(meshes[int(row["shape_id"])], row, False, (x1, y1)), color=GT_COLOR)
    pr = overlay(crop, _item(meshes[int(row["pred_shape_id"])], row, True, (x1, y1)), color=PRED_COLOR)
    return crop, gt, pr


def _flags(row: pd.Series) -> str:
    flags = [name for name in ("truncated", "occluded") if bool(row[name])]
    return f" ({', '.join(flags)})" if flags else ""


def overlay_grid(cases: Sequence[tuple[str, pd.Series | None]], meshes: Mapping[int, trimesh.Trimesh],
                 data_root: Path, title: str, per_row: int) -> Figure:
    """Cases side by side, three panels each (image, GT, prediction); ``None`` leaves a note."""
    nrows = max(1, -(-len(cases) // per_row))
    fig = Figure(figsize=(2.0 * 3 * per_row, 2.5 * nrows))
    axes = fig.subplots(nrows, 3 * per_row, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    if not cases:
        _message(axes[0, 0], "no cases")
    for index, (label, row) in enumerate(cases):
        panel_axes = axes[index // per_row, 3 * (index % per_row):3 * (index % per_row) + 3]
        if row is None:
            _message(panel_axes[0], f"{label}: no default-set instance")
            continue
        panels = overlay_panels(row, meshes, data_root)
        shape = "shape ✓" if bool(row["retrieval_correct"]) else "shape ✗"
        titles = (f"{label}{_flags(row)}", "GT model, GT pose",
                  f"{float(row['rot_err_deg']):.1f}°, {shape}")
        for ax, panel, text in zip(panel_axes, panels, titles):
            ax.imshow(panel, interpolation="bilinear")
            ax.set_title(text, fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def qualitative_figure(pred: pd.DataFrame, meshes: Mapping[int, trimesh.Trimesh],
                       data_root: Path, variant: str) -> Figure:
    """Paper Fig. 3: per category the image crop, GT model at the GT pose, retrieved model at the
    predicted pose (four rows of three categories: the first 12 in the dataset's order when there
    are more)."""
    cases = [(short_name(cat), row) for cat, row in pick_qualitative(pred).items()]
    cases = cases[:QUALITATIVE_CATEGORIES]
    return overlay_grid(cases, meshes, data_root,
                        f"{variant}: image, ground truth (green), prediction (blue)", per_row=3)


def failures_figure(cases: pd.DataFrame, meshes: Mapping[int, trimesh.Trimesh], data_root: Path,
                    title: str) -> Figure:
    """Failure cases (image, GT, prediction), two per row."""
    listed = [(f"{short_name(r['category'])} #{r['instance_id']}", r)
              for _, r in cases.iterrows()]
    return overlay_grid(listed, meshes, data_root, title, per_row=2)


# ---------------------------------------------------------------- all figures

def _ordered_embeddings(directory: Path) -> list[Path]:
    found = [p for p in directory.iterdir() if p.is_dir()] if directory.is_dir() else []
    return sorted(found, key=lambda p: (EMBEDDING_KINDS.index(p.name) if p.name in EMBEDDING_KINDS
                                        else len(EMBEDDING_KINDS), p.name))


def write_figures(variants: Mapping[str, Variant], qualitative_variant: str, data_root: str | Path,
                  out_dir: str | Path = "reports/figures", metrics_dir: str | Path = "metrics",
                  data_dir: str | Path = "data") -> list[Path]:
    """Write the six report figures into ``out_dir`` (each atomically); returns their paths."""
    metrics_dir, data_dir, out_dir = Path(metrics_dir), Path(data_dir), Path(out_dir)
    data_root = Path(data_root)
    instances_path = data_dir / "prepared" / "instances.parquet"
    if not instances_path.is_file():
        raise DataError(f"{instances_path}: not found (run the prepare stage)")
    instances = pd.read_parquet(instances_path)
    _require_columns(instances, ("instance_id", "category", "shape_id", "azimuth"), instances_path)
    models = read_cad_models(data_dir / "prepared" / "cad")
    meshes = {m.shape_id: m.mesh for m in models}
    shape_categories = np.array([m.category for m in sorted(models, key=lambda m: m.shape_id)])
    labels = {name: f"{method_label(row.embedding, row.bins)} [{name}]"
              for name, row in variants.items()}
    figures: dict[str, Figure] = {}

    pred = read_predictions(data_dir / "eval" / qualitative_variant / "predictions.parquet", instances)
    figures["qualitative"] = qualitative_figure(pred, meshes, data_root, labels[qualitative_variant])
    figures["failures_pose"] = failures_figure(
        pick_pose_failures(pred), meshes, data_root,
        f"{labels[qualitative_variant]}: largest rotation errors (truncated and occluded included)")
    figures["failures_retrieval"] = failures_figure(
        pick_retrieval_failures(pred), meshes, data_root,
        f"{labels[qualitative_variant]}: wrong retrievals (GT model green, retrieved model blue)")
    figures["error_cdf"] = error_cdf_figure(
        {labels[name]: read_cdf(metrics_dir / "eval" / "cdf" / f"{name}.csv") for name in variants})
    sets = [read_targets(d, len(instances)) for d in _ordered_embeddings(data_dir / "targets")]
    figures["embedding_space"] = embedding_space_figure(sets, instances, shape_categories)
    runs = {"regressor": {name: read_dvclive_logs(metrics_dir / "train" / "regressor" / name)
                          for name in variants},
            "embedding": {d.name: read_dvclive_logs(d)
                          for d in _ordered_embeddings(metrics_dir / "train" / "embedding")}}
    figures["training_curves"] = training_curves_figure(runs)

    paths = []
    for name in FIGURE_NAMES:
        path = out_dir / f"{name}.png"
        save_figure(figures[name], path)
        paths.append(path)
    return paths


__all__ = ["DPI", "FIGURE_NAMES", "save_figure", "read_cdf", "error_cdf_figure", "read_dvclive_logs",
           "training_curves_figure", "pca_2d",
           "embedding_space_figure", "read_predictions", "pick_qualitative", "pick_pose_failures",
           "pick_retrieval_failures", "crop_window", "read_image", "overlay_panels", "overlay_grid",
           "qualitative_figure", "failures_figure", "write_figures"]
