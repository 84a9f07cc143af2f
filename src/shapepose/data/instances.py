"""The instance table that every dataset reader produces, its shared vocabulary, and the
conversions the readers share.

One row per kept object: ``instance_id``, paths, ``category``, ``source``, ``split`` (train/test),
``cad_index`` (0-based) and the global ``shape_id`` (category order, then ``cad_index``), the box in
0-based pixels with exclusive ``x2``/``y2``, the image size, the viewpoint in degrees with ``px,
py`` 0-based, the rotation R = Rz(theta) Rx(elevation - pi/2) Rz(-azimuth) (CAD -> camera) stored
row-major as ``r00..r22`` (a prediction as ``p00..p22``), and the truncated/occluded/difficult flags;
the ``default`` set, the paper's main test set, is the objects that are none of the three. Readers
turn VOC-style annotation records (PASCAL3D+, ObjectNet3D) into rows with the helpers below and
count what they drop, fill or adjust in a :class:`LoadReport`; ``prepare`` writes its summary to
``metrics/prepare.json``.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

import re

import numpy as np
import pandas as pd
from PIL import Image
from scipy.io.matlab import mat_struct
from tqdm import tqdm

from shapepose.data.matfile import elements, field_of, load_mat, numbers, scalar, text
from shapepose.errors import DataError
from shapepose.geometry.rotations import euler_to_matrix
from shapepose.parallel import ordered_map

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".jpg", ".JPEG", ".jpeg", ".JPG", ".png")
ROTATION_COLUMNS: list[str] = [f"r{i}{j}" for i in range(3) for j in range(3)]
# The predicted rotation in the ``evaluate`` stage's predictions table, in the same order.
PRED_ROTATION_COLUMNS: list[str] = [f"p{name[1:]}" for name in ROTATION_COLUMNS]
FLAG_COLUMNS: tuple[str, ...] = ("truncated", "occluded", "difficult")
COLUMNS = (["instance_id", "image_path", "annotation_path", "category", "source", "split",
            "image_id", "object_index", "cad_index", "shape_id", "x1", "y1", "x2", "y2", "img_w",
            "img_h", "azimuth", "elevation", "theta", "distance", "focal", "viewport", "px", "py"]
           + ROTATION_COLUMNS + list(FLAG_COLUMNS))


def default_mask(rows: Mapping[str, Any]) -> np.ndarray:
    """True where an object is in the default set (not truncated, occluded or difficult).

    ``rows`` is a table (or a single record) with the three flag columns; the result has their shape
    (a 0-d array for a single record).
    """
    flagged = np.zeros(np.shape(rows[FLAG_COLUMNS[0]]), dtype=bool)
    for name in FLAG_COLUMNS:
        flagged |= np.asarray(rows[name], dtype=bool)
    return ~flagged


@dataclass
class LoadReport:
    """What a reader read, ignored, dropped (per category and reason), filled and adjusted."""

    drop_reasons: tuple[str, ...]
    annotation_files: int = 0
    other_class: int = 0
    images_not_in_split: int = 0
    images_without_objects: int = 0
    images_missing: int = 0
    boxes_clipped: int = 0
    missing_flags: int = 0
    drops: dict[str, Counter] = field(default_factory=dict)
    fills: Counter = field(default_factory=Counter)

    def add(self, other: LoadReport) -> None:
        """Add ``other``'s counts to these (the partial reports of readers run in parallel): every
        integer field, every Counter, and the drops of every category."""
        for item in fields(self):
            mine, theirs = getattr(self, item.name), getattr(other, item.name)
            if isinstance(mine, int):
                setattr(self, item.name, mine + theirs)
            elif isinstance(mine, Counter):
                mine.update(theirs)
            elif item.name == "drops":
                for category, counts in theirs.items():
                    mine.setdefault(category, Counter()).update(counts)

    def drop_totals(self) -> dict[str, int]:
        """Dropped objects per reason, over all categories (every reason listed, zeros included)."""
        totals: Counter = Counter()
        for counts in self.drops.values():
            totals.update(counts)
        return {reason: int(totals[reason]) for reason in self.drop_reasons}

    def as_dict(self) -> dict[str, Any]:
        """Plain data for logs and metrics."""
        return {"annotation_files": self.annotation_files, "other_class": self.other_class,
                "images_not_in_split": self.images_not_in_split,
                "images_without_objects": self.images_without_objects,
                "images_missing": self.images_missing,
                "boxes_clipped": self.boxes_clipped, "missing_flags": self.missing_flags,
                "drops": self.drop_totals(),
                "drops_by_category": {c: {r: int(n[r]) for r in self.drop_reasons if n[r]}
                                      for c, n in self.drops.items()},
                "fills": {name: int(n) for name, n in sorted(self.fills.items())}}


def read_image_list(path: Path) -> list[str]:
    """Image ids of a list file: one ``<id>`` per line, or VOC's ``<id> <label>`` (label 1, -1, 0)."""
    ids = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) > 2 or (len(parts) == 2 and not re.fullmatch(r"-?[01]", parts[1])):
            raise DataError(f"{path}: line {number}: expected '<image id>' or '<image id> <label in "
                            f"1, -1, 0>', got {line!r}")
        ids.append(parts[0])
    return ids


def find_image(image_dir: Path, image_id: str, filename: str) -> Path | None:
    """The image file of an annotation: ``record.filename`` when given, else ``<id>`` with one
    of the usual extensions; None when there is none."""
    candidates = [image_dir / filename] if filename else [image_dir / f"{image_id}{ext}"
                                                         for ext in IMAGE_EXTENSIONS]
    return next((path for path in candidates if path.is_file()), None)


def object_where(path: Path, index: int, name: str) -> str:
    """How an error names a field of the ``index``-th (0-based) object of an annotation file."""
    return f"{path}: field 'record.objects({index + 1}).{name}'"


def image_size(record: Any, image: Path, annotation: Path) -> tuple[int, int]:
    """(width, height) from ``record.imgsize`` ([width, height, depth]) or the image header."""
    size = field_of(record, "imgsize")
    if size is None:
        try:
            with Image.open(image) as im:
                return im.size
        except (OSError, ValueError) as exc:
            raise DataError(f"{image}: cannot read the image size ({exc}); {annotation} has no "
                            "field 'record.imgsize' either") from None
    wh = numbers(size, f"{annotation}: field 'record.imgsize'")
    if wh.size < 2 or np.any(wh[:2] < 1):
        raise DataError(f"{annotation}: field 'record.imgsize' must be [width height depth], "
                        f"got {wh.tolist()}")
    return int(wh[0]), int(wh[1])


def voc_box(obj: Any, where: str, width: int, height: int,
            report: LoadReport) -> tuple[float, float, float, float]:
    """0-based box with exclusive ``x2``/``y2`` from the 1-based inclusive VOC ``bbox``; clipped
    (and counted) where it overhangs the image, an error where it misses the image."""
    bbox = field_of(obj, "bbox")
    if bbox is None:
        raise DataError(f"{where}: missing (expected [xmin ymin xmax ymax], 1-based)")
    values = numbers(bbox, where, 4)
    xmin, ymin, xmax, ymax = values.tolist()
    x1, y1, x2, y2 = xmin - 1, ymin - 1, xmax, ymax
    if not (x2 > x1 and y2 > y1 and x1 < width and y1 < height and x2 > 0 and y2 > 0):
        raise DataError(f"{where}: expected a box [xmin ymin xmax ymax] (1-based, inclusive) "
                        f"inside the {width}x{height} image, got {values.tolist()}")
    clipped = (max(x1, 0.0), max(y1, 0.0), min(x2, float(width)), min(y2, float(height)))
    if clipped != (x1, y1, x2, y2):
        report.boxes_clipped += 1
    return clipped


def flag(obj: Any, name: str, where: str, report: LoadReport) -> bool:
    """A truncated/occluded/difficult flag (uint8, bool or double); missing counts as False."""
    value = field_of(obj, name)
    if value is None:
        report.missing_flags += 1
        return False
    return bool(scalar(value, where) != 0)


def read_objects(path: Path, report: LoadReport) -> tuple[mat_struct, list[mat_struct]]:
    """The ``record`` of an annotation file and its ``record.objects`` (counted and logged when
    there are none); a DataError names the file and what is missing."""
    mat = load_mat(path, "record")
    record = mat.get("record")
    if not isinstance(record, mat_struct):
        raise DataError(f"{path}: expected a struct variable 'record', found variables "
                        f"{sorted(k for k in mat if not k.startswith('__'))}")
    if "objects" not in record._fieldnames:
        raise DataError(f"{path}: field 'record.objects' missing (expected the struct array of "
                        "annotated objects)")
    objects = elements(record.objects)
    for index, obj in enumerate(objects):
        if not isinstance(obj, mat_struct):
            raise DataError(f"{path}: field 'record.objects' element {index + 1} is not a struct")
    if not objects:
        report.images_without_objects += 1
        log.warning("%s: record without objects, skipped", path)
    return record, objects


READ_CHUNK = 256   # annotation files per task of the reading pool
Job = TypeVar("Job")


def read_annotations(read_chunk: Callable[[list[Job]], tuple[list[dict[str, Any]], LoadReport]],
                     jobs: Sequence[Job], report: LoadReport, workers: int) -> list[dict[str, Any]]:
    """The rows of all annotation ``jobs``, read ``READ_CHUNK`` at a time by ``read_chunk`` (it
    returns a chunk's rows and what reading them counted, added to ``report``) on ``workers``
    processes, in the order of the jobs: the result does not depend on the number of workers."""
    chunks = [list(jobs[i:i + READ_CHUNK]) for i in range(0, len(jobs), READ_CHUNK)]
    rows: list[dict[str, Any]] = []
    for chunk_rows, chunk_report in tqdm(ordered_map(read_chunk, chunks, workers, chunksize=1),
                                         total=len(chunks), desc="annotations",
                                         unit=f"x{READ_CHUNK} files", disable=None):
        rows.extend(chunk_rows)
        report.add(chunk_report)
    return rows


DropReason = Callable[[mat_struct, int], "str | None"]
Viewpoint = Callable[[mat_struct, int, np.ndarray], dict[str, float]]


def object_rows(path: Path, objects: Sequence[mat_struct], image: Path, size: tuple[int, int], *,
                root: Path, split: str, source: str, id_prefix: str, counts: Mapping[str, int],
                drop_reason: DropReason, viewpoint: Viewpoint,
                report: LoadReport) -> list[dict[str, Any]]:
    """Table rows (all columns but ``shape_id`` and the rotation) of the objects of one record
    whose class is a key of ``counts`` (the CAD models per category; others are counted as
    ``other_class``). ``drop_reason(obj, index)`` says why an object has no pose (it is then
    counted and skipped); ``viewpoint(obj, index, bbox)`` gives azimuth, elevation, theta,
    distance, focal, viewport and the 1-based px, py."""
    rows = []
    for index, obj in enumerate(objects):
        category = text(field_of(obj, "class")).strip()
        if category not in counts:
            report.other_class += 1
            continue
        reason = drop_reason(obj, index)
        if reason is not None:
            report.drops[category][reason] += 1
            continue
        cad_index = check_cad_index(obj.cad_index, object_where(path, index, "cad_index"),
                                    counts[category], category, root / "CAD")
        box_where = object_where(path, index, "bbox")
        x1, y1, x2, y2 = voc_box(obj, box_where, *size, report)
        view = viewpoint(obj, index, numbers(obj.bbox, box_where, 4))
        rows.append({
            "instance_id": f"{id_prefix}/{index}",
            "image_path": image.relative_to(root).as_posix(),
            "annotation_path": path.relative_to(root).as_posix(),
            "category": category, "source": source, "split": split, "image_id": path.stem,
            "object_index": index, "cad_index": cad_index,
            "x1": x1, "y1": y1, "x2": x2, "y2": y2, "img_w": size[0], "img_h": size[1],
            **{k: view[k] for k in ("azimuth", "elevation", "theta", "distance", "focal",
                                    "viewport")},
            "px": view["px"] - 1.0, "py": view["py"] - 1.0,
            **{name: flag(obj, name, object_where(path, index, name), report)
               for name in FLAG_COLUMNS},
        })
    return rows


def check_cad_index(value: Any, where: str, count: int, category: str, cad_dir: Path) -> int:
    """The 0-based CAD index of a 1-based ``cad_index`` field, checked against the category's
    ``count`` CAD models."""
    cad = scalar(value, where)
    if cad != int(cad) or not 1 <= cad <= count:
        raise DataError(f"{where}: expected an integer in 1..{count} (the {count} CAD models of "
                        f"'{category}' in {cad_dir}), got {cad:g}")
    return int(cad) - 1


def ordered_categories(categories: Sequence[str] | None, known: Sequence[str],
                       dataset: str) -> list[str]:
    """The requested categories in the dataset's order (all of ``known`` when None)."""
    wanted = list(known) if categories is None else list(categories)
    unknown = sorted(set(wanted) - set(known))
    if unknown:
        raise ValueError(f"unknown {dataset} categories {unknown}; expected a subset of "
                         f"{list(known)}")
    return [c for c in known if c in wanted]


def shape_offsets(counts: Mapping[str, int], categories: Sequence[str]) -> dict[str, int]:
    """First global ``shape_id`` of each category: ``categories`` order, then ``cad_index``."""
    offsets, total = {}, 0
    for category in categories:
        if category in counts:
            offsets[category] = total
            total += counts[category]
    return offsets


def finish_table(rows: list[dict[str, Any]], categories: Sequence[str],
                 counts: Mapping[str, int]) -> pd.DataFrame:
    """The instance table from reader rows (every column but ``shape_id`` and the rotation):
    sorted by category (``categories`` order), source, image id and object index, with the global
    ``shape_id`` and ``r00..r22`` added and the column types fixed."""
    table = pd.DataFrame(rows, columns=[c for c in COLUMNS
                                        if c not in ROTATION_COLUMNS and c != "shape_id"])
    rank = {c: i for i, c in enumerate(categories)}
    table = (table.assign(_rank=table["category"].map(rank))
             .sort_values(["_rank", "source", "image_id", "object_index"], kind="stable")
             .drop(columns="_rank").reset_index(drop=True))
    table["shape_id"] = (table["category"].map(shape_offsets(counts, categories)).astype(np.int64)
                         + table["cad_index"].astype(np.int64))
    R = euler_to_matrix(table["azimuth"].to_numpy(), table["elevation"].to_numpy(),
                        table["theta"].to_numpy()).reshape(-1, 9)
    for k, name in enumerate(ROTATION_COLUMNS):
        table[name] = R[:, k]
    return table[COLUMNS].astype({"object_index": np.int64, "cad_index": np.int64,
                                  "img_w": np.int64, "img_h": np.int64,
                                  **{f: bool for f in FLAG_COLUMNS}})


def with_report(table: pd.DataFrame, report: LoadReport) -> pd.DataFrame:
    """The table with ``attrs["drops"]`` (dropped objects per reason) and ``attrs["report"]``
    (the full report as plain data)."""
    table.attrs["drops"] = report.drop_totals()
    table.attrs["report"] = report.as_dict()
    return table


def check_cad_indices(table: pd.DataFrame, counts: Mapping[str, int], root: Path) -> None:
    """Every row's ``cad_index`` lies within its category's ``counts`` CAD models; a DataError
    names the annotation file and field otherwise."""
    for row in table.itertuples():
        count = counts.get(row.category, 0)
        if not 0 <= row.cad_index < count:
            raise DataError(f"{object_where(root / row.annotation_path, row.object_index, 'cad_index')}"
                            f": expected 1..{count} (CAD models of '{row.category}'), "
                            f"got {row.cad_index + 1}")


def validate_table(table: pd.DataFrame, counts: Mapping[str, int], categories: Sequence[str],
                   root: Path, no_test: Callable[[str], str]) -> None:
    """Check a table before it is used: every category has test instances (else a DataError with
    the reader's message ``no_test(category)``), every ``cad_index`` lies within its category's
    ``counts`` CAD models."""
    tested = set(table.loc[table["split"] == "test", "category"])
    for category in categories:
        if category not in tested:
            raise DataError(no_test(category))
    check_cad_indices(table, counts, root)


def hold_out_categories(table: pd.DataFrame, novel: Sequence[str]) -> tuple[pd.DataFrame,
                                                                          dict[str, int]]:
    """The table without the training instances of the ``novel`` categories (their test instances
    stay: category-agnostic pose on classes never trained on), and how many were removed per
    category."""
    removed = table["category"].isin(list(novel)) & (table["split"] == "train")
    counts = {c: int((removed & (table["category"] == c)).sum()) for c in novel}
    return table[~removed].reset_index(drop=True), counts


def summarize(table: pd.DataFrame, report: LoadReport, n_shapes: int, categories: Sequence[str],
              novel_removed: Mapping[str, int] | None = None) -> dict[str, Any]:
    """Counts for ``metrics/prepare.json``: instances per category and split (and the test objects
    of the default set, which the main tables use), drops by reason, fills, the number of CAD
    models, and the training instances the novel-category split removed."""
    default = default_mask(table)
    per_category = {}
    for category in categories:
        rows = table["category"] == category
        per_category[category] = {
            "train": int((rows & (table["split"] == "train")).sum()),
            "test": int((rows & (table["split"] == "test")).sum()),
            "test_default": int((rows & (table["split"] == "test") & default).sum()),
        }
    removed = dict(novel_removed or {})
    return {"n_instances": int(len(table)), "n_train": int((table["split"] == "train").sum()),
            "n_test": int((table["split"] == "test").sum()),
            "n_test_default": int(((table["split"] == "test") & default).sum()),
            "n_shapes": int(n_shapes), "instances": per_category, **report.as_dict(),
            "novel_categories": {"categories": list(removed),
                                 "train_removed": int(sum(removed.values())),
                                 "train_removed_by_category": removed}}
