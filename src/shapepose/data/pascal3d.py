"""Reader of the PASCAL3D+ release 1.1 on-disk format (real data and SynthPascal alike).

``load_instances`` turns the per-image annotation records into one table row per kept object, with
the standard protocol's split (train = ImageNet train + val lists and VOC train; test = VOC val),
boxes converted once to 0-based pixels with exclusive ``x2``/``y2``, ``px``/``py`` converted to
0-based, and the rotation R = Rz(theta) Rx(elevation - pi/2) Rz(-azimuth) flattened as ``r00..r22``.
Objects without a continuous viewpoint or a CAD index are dropped and counted by reason; the
truncated/occluded/difficult flags are kept as columns (evaluation filters on them).
``load_cad_models`` reads the CAD models (``CAD/{cat}/NN.off``, else ``CAD/{cat}.mat``).

All ``.mat`` files are read with ``loadmat(squeeze_me=True, struct_as_record=False)``; the helpers
below absorb what that does to MATLAB data: a one-element struct array becomes a bare struct, empty
fields become size-0 arrays (tested with ``.size``, never by truthiness), logicals arrive as uint8
or doubles.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.io
from PIL import Image
from scipy.io.matlab import mat_struct
from tqdm import tqdm

from shapepose.categories import CATEGORIES
from shapepose.data.instances import FLAG_COLUMNS, ROTATION_COLUMNS, default_mask
from shapepose.data.meshes import CadModel, load_off, make_mesh
from shapepose.errors import DataError
from shapepose.geometry.rotations import euler_to_matrix

log = logging.getLogger(__name__)

SOURCES = ("imagenet", "pascal")
VOC_MAIN = Path("PASCAL/VOCdevkit/VOC2012/ImageSets/Main")
IMAGE_EXTENSIONS = (".jpg", ".JPEG", ".jpeg", ".JPG", ".png")
CONTINUOUS_FIELDS = ("azimuth", "elevation", "theta", "distance", "focal", "viewport", "px", "py")
DROP_REASONS = ("no_viewpoint", "coarse_only", "incomplete_viewpoint", "zero_distance",
                "zero_angles", "no_cad_index")
COLUMNS = (["instance_id", "image_path", "annotation_path", "category", "source", "split",
            "image_id", "object_index", "cad_index", "shape_id", "x1", "y1", "x2", "y2", "img_w",
            "img_h", "azimuth", "elevation", "theta", "distance", "focal", "viewport", "px", "py"]
           + ROTATION_COLUMNS + list(FLAG_COLUMNS))


@dataclass
class LoadReport:
    """What the reader read, ignored, dropped (per category and reason) and adjusted."""

    annotation_files: int = 0
    other_class: int = 0
    images_not_in_split: int = 0
    images_without_objects: int = 0
    boxes_clipped: int = 0
    missing_flags: int = 0
    drops: dict[str, Counter] = field(default_factory=dict)

    def drop_totals(self) -> dict[str, int]:
        """Dropped objects per reason, over all categories (every reason listed, zeros included)."""
        totals = Counter()
        for counts in self.drops.values():
            totals.update(counts)
        return {reason: int(totals[reason]) for reason in DROP_REASONS}

    def as_dict(self) -> dict[str, Any]:
        """Plain data for logs and metrics."""
        return {"annotation_files": self.annotation_files, "other_class": self.other_class,
                "images_not_in_split": self.images_not_in_split,
                "images_without_objects": self.images_without_objects,
                "boxes_clipped": self.boxes_clipped, "missing_flags": self.missing_flags,
                "drops": self.drop_totals(),
                "drops_by_category": {c: {r: int(n[r]) for r in DROP_REASONS if n[r]}
                                      for c, n in self.drops.items()}}


# --- loadmat nesting -----------------------------------------------------------------------------

def load_mat(path: Path, variable: str) -> dict[str, Any]:
    """``loadmat`` with attribute access; any failure becomes a one-line DataError naming the file
    and the ``variable`` it was read for."""
    try:
        return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError:
        raise DataError(f"{path}: variable '{variable}': MATLAB v7.3 (HDF5) file; expected a "
                        "MATLAB v5 .mat file") from None
    except Exception as exc:  # scipy raises many types for damaged files; report them all as one
        raise _unreadable_mat(path, variable, exc) from None


def _unreadable_mat(path: Path, variable: str, exc: Exception) -> DataError:
    """The one-line error for a .mat file that scipy cannot read."""
    reason = str(exc).splitlines()[0] if str(exc) else ""
    return DataError(f"{path}: variable '{variable}': not a readable MATLAB v5 .mat file, truncated "
                     f"or damaged ({type(exc).__name__}: {reason})")


def _is_empty(value: Any) -> bool:
    return value is None or (isinstance(value, np.ndarray) and value.size == 0) or (
        isinstance(value, str) and value == "")


def _field(struct: Any, name: str) -> Any:
    """A struct field, or None when the field is absent or empty."""
    value = getattr(struct, name, None) if isinstance(struct, mat_struct) else None
    return None if _is_empty(value) else value


def _elements(value: Any) -> list[Any]:
    """The elements of a struct array (a bare struct when it has one element; [] when empty)."""
    if _is_empty(value):
        return []
    if isinstance(value, mat_struct):
        return [value]
    return list(np.asarray(value, dtype=object).ravel())


def _numbers(value: Any, where: str, size: int | None = None) -> np.ndarray:
    """A field as a flat float64 vector (of ``size`` elements when given)."""
    try:
        out = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected numbers, got {value!r}") from None
    if size is not None and out.size != size:
        raise DataError(f"{where}: expected {size} number(s), got {out.size}")
    return out


def _scalar(value: Any, where: str) -> float:
    return float(_numbers(value, where, 1)[0])


def _text(value: Any) -> str:
    if _is_empty(value):
        return ""
    return value if isinstance(value, str) else str(np.asarray(value).ravel()[0])


# --- split lists ---------------------------------------------------------------------------------

def _read_list(path: Path) -> list[str]:
    """Image ids of an ImageNet list (``<id>``) or a VOC list (``<id> <label>``)."""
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


def _voc_list(root: Path, category: str, split: str) -> tuple[Path, set[str]]:
    """The VOC 2012 ``{cat}_{split}.txt`` list (plain ``{split}.txt`` when the former is absent)."""
    for path in (root / VOC_MAIN / f"{category}_{split}.txt", root / VOC_MAIN / f"{split}.txt"):
        if path.is_file():
            return path, set(_read_list(path))
    raise DataError(f"{root / VOC_MAIN / f'{category}_{split}.txt'}: missing (expected the VOC 2012 "
                    f"'{split}' image list, or {VOC_MAIN / f'{split}.txt'})")


def _annotation_jobs(root: Path, category: str,
                     report: LoadReport) -> list[tuple[str, str, Path, Path]]:
    """(source, split, annotation file, list file) of every image the protocol reads."""
    jobs = []
    pascal_dir = root / "Annotations" / f"{category}_pascal"
    if not pascal_dir.is_dir():
        raise DataError(f"{pascal_dir}: category folder missing (expected the PASCAL VOC "
                        f"annotations of '{category}')")
    present = {p.stem: p for p in pascal_dir.glob("*.mat")}
    (train_list, train_ids), (val_list, val_ids) = (_voc_list(root, category, s)
                                                    for s in ("train", "val"))
    both = sorted(train_ids & val_ids & present.keys())
    if both:
        raise DataError(f"{val_list}: image {both[0]} is also in {train_list} (expected disjoint "
                        "VOC train and val lists)")
    for image_id in sorted(present):
        if image_id in train_ids:
            jobs.append(("pascal", "train", present[image_id], train_list))
        elif image_id in val_ids:
            jobs.append(("pascal", "test", present[image_id], val_list))
        else:
            report.images_not_in_split += 1

    imagenet_dir = root / "Annotations" / f"{category}_imagenet"
    if imagenet_dir.is_dir():
        listed: dict[str, Path] = {}
        for split in ("train", "val"):
            path = root / "Image_sets" / f"{category}_imagenet_{split}.txt"
            if not path.is_file():
                raise DataError(f"{path}: missing (expected the ImageNet '{split}' list of "
                                f"'{category}', since {imagenet_dir} exists)")
            for image_id in _read_list(path):
                listed.setdefault(image_id, path)
        for image_id in sorted(listed):
            annotation = imagenet_dir / f"{image_id}.mat"
            if not annotation.is_file():
                raise DataError(f"{annotation}: missing (image {image_id} is listed in "
                                f"{listed[image_id]})")
            jobs.append(("imagenet", "train", annotation, listed[image_id]))
        report.images_not_in_split += sum(1 for p in imagenet_dir.glob("*.mat")
                                          if p.stem not in listed)
    else:
        log.info("%s: no ImageNet annotations, PASCAL images only", category)
    return jobs


# --- records -------------------------------------------------------------------------------------

def _image_file(root: Path, folder: str, image_id: str, filename: str, annotation: Path,
                list_file: Path) -> Path:
    image_dir = root / "Images" / folder
    candidates = [image_dir / filename] if filename else [image_dir / f"{image_id}{ext}"
                                                         for ext in IMAGE_EXTENSIONS]
    for path in candidates:
        if path.is_file():
            return path
    named = f"field 'record.filename' = {filename!r}" if filename else "no field 'record.filename'"
    raise DataError(f"{candidates[0]}: image file missing (image {image_id} is listed in "
                    f"{list_file}; {annotation}: {named})")


def _image_size(record: Any, image: Path, annotation: Path) -> tuple[int, int]:
    """(width, height) from ``record.imgsize`` ([width, height, depth]) or the image header."""
    size = _field(record, "imgsize")
    if size is None:
        try:
            with Image.open(image) as im:
                return im.size
        except (OSError, ValueError) as exc:
            raise DataError(f"{image}: cannot read the image size ({exc}); {annotation} has no "
                            "field 'record.imgsize' either") from None
    wh = _numbers(size, f"{annotation}: field 'record.imgsize'")
    if wh.size < 2 or np.any(wh[:2] < 1):
        raise DataError(f"{annotation}: field 'record.imgsize' must be [width height depth], "
                        f"got {wh.tolist()}")
    return int(wh[0]), int(wh[1])


def _drop_reason(obj: Any) -> str | None:
    """Why an object has no usable continuous viewpoint or CAD index (None when it has both)."""
    viewpoint = _field(obj, "viewpoint")
    if not isinstance(viewpoint, mat_struct):
        return "no_viewpoint"
    if _field(viewpoint, "azimuth") is None or _field(viewpoint, "elevation") is None:
        return "coarse_only"
    values = {}
    for name in CONTINUOUS_FIELDS:
        raw = _field(viewpoint, name)
        number = np.asarray(raw, dtype=object).ravel() if raw is not None else ()
        try:
            values[name] = float(number[0]) if len(number) == 1 else np.nan
        except (TypeError, ValueError):
            values[name] = np.nan
    if not all(np.isfinite(v) for v in values.values()):
        return "incomplete_viewpoint"
    if values["distance"] == 0:
        return "zero_distance"
    if values["azimuth"] == 0 and values["elevation"] == 0 and values["theta"] == 0:
        return "zero_angles"
    if _field(obj, "cad_index") is None:
        return "no_cad_index"
    return None


def _check_finite_viewpoint(obj: Any, path: Path, index: int) -> None:
    """A viewpoint number that is present but NaN or infinite is bad data (an error), unlike an
    empty field, which marks a viewpoint the annotators did not give (a drop)."""
    viewpoint = _field(obj, "viewpoint")
    if not isinstance(viewpoint, mat_struct):
        return
    for name in ("azimuth_coarse", "elevation_coarse", *CONTINUOUS_FIELDS):
        raw = _field(viewpoint, name)
        if raw is None:
            continue
        try:
            numbers = np.asarray(raw, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            continue  # not a number at all: counted as an incomplete viewpoint
        if not np.isfinite(numbers).all():
            raise DataError(f"{_where(path, index, f'viewpoint.{name}')}: expected a finite number, "
                            f"got {numbers.tolist()}")


def _where(path: Path, index: int, name: str) -> str:
    """How an error names a field of the ``index``-th (0-based) object of an annotation file."""
    return f"{path}: field 'record.objects({index + 1}).{name}'"


def _box(obj: Any, where: str, width: int, height: int,
         report: LoadReport) -> tuple[float, float, float, float]:
    """0-based box with exclusive ``x2``/``y2`` from the 1-based inclusive VOC ``bbox``; clipped
    (and counted) where it overhangs the image, an error where it misses the image."""
    bbox = _field(obj, "bbox")
    if bbox is None:
        raise DataError(f"{where}: missing (expected [xmin ymin xmax ymax], 1-based)")
    values = _numbers(bbox, where, 4)
    xmin, ymin, xmax, ymax = values.tolist()
    x1, y1, x2, y2 = xmin - 1, ymin - 1, xmax, ymax
    if not (x2 > x1 and y2 > y1 and x1 < width and y1 < height and x2 > 0 and y2 > 0):
        raise DataError(f"{where}: expected a box [xmin ymin xmax ymax] (1-based, inclusive) "
                        f"inside the {width}x{height} image, got {values.tolist()}")
    clipped = (max(x1, 0.0), max(y1, 0.0), min(x2, float(width)), min(y2, float(height)))
    if clipped != (x1, y1, x2, y2):
        report.boxes_clipped += 1
    return clipped


def _flag(obj: Any, name: str, where: str, report: LoadReport) -> bool:
    """A truncated/occluded/difficult flag (uint8, bool or double); missing counts as False."""
    value = _field(obj, name)
    if value is None:
        report.missing_flags += 1
        return False
    return bool(_scalar(value, where) != 0)


def _read_record(path: Path, category: str, source: str, split: str, list_file: Path, root: Path,
                 cad_count: int, report: LoadReport) -> list[dict[str, Any]]:
    """The kept objects of one annotation file, as table rows (without shape_id and rotation)."""
    mat = load_mat(path, "record")
    record = mat.get("record")
    if not isinstance(record, mat_struct):
        raise DataError(f"{path}: expected a struct variable 'record', found variables "
                        f"{sorted(k for k in mat if not k.startswith('__'))}")
    if "objects" not in record._fieldnames:
        raise DataError(f"{path}: field 'record.objects' missing (expected the struct array of "
                        "annotated objects)")
    objects = _elements(record.objects)
    if not objects:
        report.images_without_objects += 1
        log.warning("%s: record without objects, skipped", path)
        return []
    image_id = path.stem
    folder = f"{category}_{source}"
    image = _image_file(root, folder, image_id, _text(_field(record, "filename")), path, list_file)
    width, height = _image_size(record, image, path)
    drops = report.drops.setdefault(category, Counter())
    rows = []
    for index, obj in enumerate(objects):
        if not isinstance(obj, mat_struct):
            raise DataError(f"{path}: field 'record.objects' element {index + 1} is not a struct")
        if _text(_field(obj, "class")).strip() != category:
            report.other_class += 1
            continue
        _check_finite_viewpoint(obj, path, index)
        reason = _drop_reason(obj)
        if reason is not None:
            drops[reason] += 1
            continue
        cad_field = _where(path, index, "cad_index")
        cad = _scalar(obj.cad_index, cad_field)
        if cad != int(cad) or not 1 <= cad <= cad_count:
            raise DataError(f"{cad_field}: expected an integer in 1..{cad_count} (the {cad_count} "
                            f"CAD models of '{category}' in {root / 'CAD'}), got {cad:g}")
        x1, y1, x2, y2 = _box(obj, _where(path, index, "bbox"), width, height, report)
        vp = obj.viewpoint
        view = {name: _scalar(getattr(vp, name), _where(path, index, f"viewpoint.{name}"))
                for name in CONTINUOUS_FIELDS}
        rows.append({
            "instance_id": f"{folder}/{image_id}/{index}",
            "image_path": image.relative_to(root).as_posix(),
            "annotation_path": path.relative_to(root).as_posix(),
            "category": category, "source": source, "split": split, "image_id": image_id,
            "object_index": index, "cad_index": int(cad) - 1,
            "x1": x1, "y1": y1, "x2": x2, "y2": y2, "img_w": width, "img_h": height,
            **{k: view[k] for k in ("azimuth", "elevation", "theta", "distance", "focal",
                                    "viewport")},
            "px": view["px"] - 1.0, "py": view["py"] - 1.0,
            **{name: _flag(obj, name, _where(path, index, name), report) for name in FLAG_COLUMNS},
        })
    return rows


# --- CAD -----------------------------------------------------------------------------------------

def _categories(categories: Iterable[str] | None) -> list[str]:
    """The requested categories in the dataset's order (all 12 when None)."""
    wanted = list(CATEGORIES) if categories is None else list(categories)
    unknown = sorted(set(wanted) - set(CATEGORIES))
    if unknown:
        raise ValueError(f"unknown categories {unknown}; expected a subset of {list(CATEGORIES)}")
    return [c for c in CATEGORIES if c in wanted]


def _off_files(root: Path, category: str) -> list[Path] | None:
    """``CAD/{cat}/NN.off`` in index order, checked to be 01..M; None when the folder is absent."""
    folder = root / "CAD" / category
    if not folder.is_dir():
        return None
    files = sorted(folder.glob("*.off"))
    expected = [f"{i:02d}.off" for i in range(1, len(files) + 1)]
    if [p.name for p in files] != expected:
        raise DataError(f"{folder}: expected CAD files {expected[:3]}... numbered 01..{len(files):02d}, "
                        f"got {[p.name for p in files]}")
    return files or None


def _mat_models(root: Path, category: str) -> tuple[Path, list[Any]]:
    path = root / "CAD" / f"{category}.mat"
    if not path.is_file():
        raise DataError(f"{root / 'CAD' / category}: CAD models of '{category}' missing (expected "
                        f"NN.off files there, or {path})")
    mat = load_mat(path, category)
    if category not in mat:
        raise DataError(f"{path}: variable '{category}' missing (expected the struct array of "
                        f"CAD models), found {sorted(k for k in mat if not k.startswith('__'))}")
    models = _elements(mat[category])
    if not models:
        raise DataError(f"{path}: variable '{category}' holds no CAD models")
    return path, models


def cad_counts(root: str | Path, categories: Iterable[str] | None = None) -> dict[str, int]:
    """Number of CAD models of each category found in ``root/CAD`` (OFF folder, else .mat)."""
    root = Path(root)
    counts = {}
    for category in _categories(categories):
        files = _off_files(root, category)
        if files is not None:
            counts[category] = len(files)
            continue
        mat = root / "CAD" / f"{category}.mat"
        if not mat.is_file():
            raise DataError(f"{root / 'CAD' / category}: CAD models of '{category}' missing "
                            f"(expected NN.off files there, or {mat})")
        try:
            shapes = {name: shape for name, shape, _ in scipy.io.whosmat(mat)}
        except Exception as exc:  # same failure modes as loadmat
            raise _unreadable_mat(mat, category, exc) from None
        if category not in shapes or int(np.prod(shapes[category])) == 0:
            raise DataError(f"{mat}: expected a non-empty struct array variable '{category}', "
                            f"found {shapes}")
        counts[category] = int(np.prod(shapes[category]))
    return counts


def shape_offsets(counts: dict[str, int]) -> dict[str, int]:
    """First global ``shape_id`` of each category: category order, then ``cad_index``."""
    offsets, total = {}, 0
    for category in CATEGORIES:
        if category in counts:
            offsets[category] = total
            total += counts[category]
    return offsets


def load_cad_models(root: str | Path, categories: Iterable[str] | None = None) -> list[CadModel]:
    """The CAD models of ``categories`` in ``shape_id`` order, in the PASCAL3D+ model frame."""
    root = Path(root)
    models: list[CadModel] = []
    for category in _categories(categories):
        files = _off_files(root, category)
        if files is not None:
            meshes = [load_off(path) for path in files]
        else:
            path, structs = _mat_models(root, category)
            meshes = []
            for k, struct in enumerate(structs):
                where = f"{path}: {category}({k + 1})"
                vertices, faces = _field(struct, "vertices"), _field(struct, "faces")
                if vertices is None or faces is None:
                    raise DataError(f"{where}: fields 'vertices' and 'faces' must be non-empty")
                meshes.append(make_mesh(_numbers(vertices, f"{where}.vertices"),
                                        _numbers(faces, f"{where}.faces"), where, base=1))
        offset = len(models)
        models.extend(CadModel(shape_id=offset + k, category=category, cad_index=k, mesh=m)
                      for k, m in enumerate(meshes))
    return models


# --- the table -----------------------------------------------------------------------------------

def load_instances_with_report(root: str | Path, categories: Iterable[str] | None = None
                               ) -> tuple[pd.DataFrame, LoadReport]:
    """The instance table of ``categories`` (see the module doc) and what was dropped and why.

    Rows are sorted by category (dataset order), source, image id and object index.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: PASCAL3D+ root not found (expected a directory holding "
                        "Annotations/, Images/, Image_sets/, PASCAL/ and CAD/)")
    wanted = _categories(categories)
    counts = cad_counts(root, wanted)
    offsets = shape_offsets(counts)
    report = LoadReport()
    rows: list[dict[str, Any]] = []
    for category in wanted:
        report.drops.setdefault(category, Counter())
        jobs = _annotation_jobs(root, category, report)
        report.annotation_files += len(jobs)
        for source, split, path, list_file in tqdm(jobs, desc=f"annotations {category}",
                                                   unit="file", disable=None):
            rows.extend(_read_record(path, category, source, split, list_file, root,
                                     counts[category], report))
    table = pd.DataFrame(rows, columns=[c for c in COLUMNS
                                        if c not in ROTATION_COLUMNS and c != "shape_id"])
    rank = {c: i for i, c in enumerate(CATEGORIES)}
    table = (table.assign(_rank=table["category"].map(rank))
             .sort_values(["_rank", "source", "image_id", "object_index"], kind="stable")
             .drop(columns="_rank").reset_index(drop=True))
    table["shape_id"] = (table["category"].map(offsets).astype(np.int64)
                         + table["cad_index"].astype(np.int64))
    R = euler_to_matrix(table["azimuth"].to_numpy(), table["elevation"].to_numpy(),
                        table["theta"].to_numpy()).reshape(-1, 9)
    for k, name in enumerate(ROTATION_COLUMNS):
        table[name] = R[:, k]
    table = table[COLUMNS].astype({"object_index": np.int64, "cad_index": np.int64,
                                   "img_w": np.int64, "img_h": np.int64,
                                   **{f: bool for f in FLAG_COLUMNS}})
    log.info("read %d annotation files under %s: kept %d objects, ignored %d of other classes, "
             "dropped %s, clipped %d boxes", report.annotation_files, root, len(table),
             report.other_class, report.drop_totals(), report.boxes_clipped)
    return table, report


def load_instances(root: str | Path, categories: Iterable[str] | None = None) -> pd.DataFrame:
    """The instance table; ``df.attrs["drops"]`` holds the dropped objects per reason and
    ``df.attrs["report"]`` the full :class:`LoadReport` as plain data."""
    table, report = load_instances_with_report(root, categories)
    table.attrs["drops"] = report.drop_totals()
    table.attrs["report"] = report.as_dict()
    return table


def validate_instances(table: pd.DataFrame, counts: dict[str, int], categories: Sequence[str],
                       root: str | Path) -> None:
    """Check a table before it is used: every category has test instances, every ``cad_index``
    lies within its category's CAD list. Raises DataError naming the file and field."""
    root = Path(root)
    for category in categories:
        test = table[(table["category"] == category) & (table["split"] == "test")]
        if test.empty:
            raise DataError(f"{root / 'Annotations' / f'{category}_pascal'}: field 'objects': no "
                            f"test instance of '{category}' (expected objects of that class with a "
                            f"continuous viewpoint in images of the VOC val list "
                            f"{VOC_MAIN / f'{category}_val.txt'})")
    for row in table.itertuples():
        count = counts.get(row.category, 0)
        if not 0 <= row.cad_index < count:
            raise DataError(f"{_where(root / row.annotation_path, row.object_index, 'cad_index')}: "
                            f"expected 1..{count} (CAD models "
                            f"of '{row.category}'), got {row.cad_index + 1}")


def summarize(table: pd.DataFrame, report: LoadReport, n_shapes: int,
              categories: Iterable[str] | None = None) -> dict[str, Any]:
    """Counts for ``metrics/prepare.json``: instances per category and split (and the test objects
    of the default set, which the main tables use), drops by reason, the number of CAD models."""
    default = default_mask(table)
    per_category = {}
    for category in _categories(categories):
        rows = table["category"] == category
        per_category[category] = {
            "train": int((rows & (table["split"] == "train")).sum()),
            "test": int((rows & (table["split"] == "test")).sum()),
            "test_default": int((rows & (table["split"] == "test") & default).sum()),
        }
    return {"n_instances": int(len(table)), "n_train": int((table["split"] == "train").sum()),
            "n_test": int((table["split"] == "test").sum()),
            "n_test_default": int(((table["split"] == "test") & default).sum()),
            "n_shapes": int(n_shapes), "instances": per_category, **report.as_dict()}
