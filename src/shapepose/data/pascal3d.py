"""Reader of the PASCAL3D+ release 1.1 on-disk format (real data and SynthPascal alike).

``load_instances`` turns the per-image annotation records into the instance table
(:mod:`shapepose.data.instances`) with the standard protocol's split (train = ImageNet train + val
lists and VOC train; test = VOC val). Objects without a continuous viewpoint or a CAD index are
dropped and counted by reason; the truncated/occluded/difficult flags are kept as columns
(evaluation filters on them). ``load_cad_models`` reads the CAD models (``CAD/{cat}/NN.off``, else
``CAD/{cat}.mat``). ``.mat`` files are read by :mod:`shapepose.data.matfile`.
"""

from __future__ import annotations

import functools
import logging
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.io.matlab import mat_struct

from shapepose.categories import CATEGORIES
from shapepose.data.instances import (ROTATION_COLUMNS, LoadReport, find_image, finish_table,
                                      image_size, object_rows, object_where, ordered_categories,
                                      read_annotations, read_image_list, read_objects,
                                      validate_table, with_report)
from shapepose.data.matfile import elements, field_of, load_mat, scalar, text, variable_sizes
from shapepose.data.meshes import CadModel, load_off, mesh_from_struct, numbered_off_files
from shapepose.errors import DataError

log = logging.getLogger(__name__)

SOURCES = ("imagenet", "pascal")
VOC_MAIN = Path("PASCAL/VOCdevkit/VOC2012/ImageSets/Main")
CONTINUOUS_FIELDS = ("azimuth", "elevation", "theta", "distance", "focal", "viewport", "px", "py")
DROP_REASONS = ("no_viewpoint", "coarse_only", "incomplete_viewpoint", "zero_distance",
                "zero_angles", "no_cad_index")
__all__ = ["DROP_REASONS", "ROTATION_COLUMNS", "VOC_MAIN", "cad_counts", "load_cad_models",
           "load_instances", "load_instances_with_report", "validate_instances"]


# --- split lists ---------------------------------------------------------------------------------

def _voc_list(root: Path, category: str, split: str) -> tuple[Path, set[str]]:
    """The VOC 2012 ``{cat}_{split}.txt`` list (plain ``{split}.txt`` when the former is absent)."""
    for path in (root / VOC_MAIN / f"{category}_{split}.txt", root / VOC_MAIN / f"{split}.txt"):
        if path.is_file():
            return path, set(read_image_list(path))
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
            for image_id in read_image_list(path):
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
    image = find_image(root / "Images" / folder, image_id, filename)
    if image is None:
        named = f"field 'record.filename' = {filename!r}" if filename else "no field 'record.filename'"
        raise DataError(f"{root / 'Images' / folder / (filename or image_id + '.jpg')}: image file "
                        f"missing (image {image_id} is listed in {list_file}; {annotation}: {named})")
    return image


def _check_finite_viewpoint(obj: Any, path: Path, index: int) -> None:
    """A viewpoint number that is present but NaN or infinite is bad data (an error), unlike an
    empty field, which marks a viewpoint the annotators did not give (a drop)."""
    viewpoint = field_of(obj, "viewpoint")
    if not isinstance(viewpoint, mat_struct):
        return
    for name in ("azimuth_coarse", "elevation_coarse", *CONTINUOUS_FIELDS):
        raw = field_of(viewpoint, name)
        if raw is None:
            continue
        try:
            values = np.asarray(raw, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            continue  # not a number at all: counted as an incomplete viewpoint
        if not np.isfinite(values).all():
            raise DataError(f"{object_where(path, index, f'viewpoint.{name}')}: expected a finite "
                            f"number, got {values.tolist()}")


def _drop_reason(obj: Any) -> str | None:
    """Why an object has no usable continuous viewpoint or CAD index (None when it has both)."""
    viewpoint = field_of(obj, "viewpoint")
    if not isinstance(viewpoint, mat_struct):
        return "no_viewpoint"
    if field_of(viewpoint, "azimuth") is None or field_of(viewpoint, "elevation") is None:
        return "coarse_only"
    values = {}
    for name in CONTINUOUS_FIELDS:
        raw = field_of(viewpoint, name)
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
    if field_of(obj, "cad_index") is None:
        return "no_cad_index"
    return None


def _read_record(path: Path, category: str, source: str, split: str, list_file: Path, root: Path,
                 cad_count: int, report: LoadReport) -> list[dict[str, Any]]:
    """The kept objects of one annotation file, as table rows (without shape_id and rotation)."""
    record, objects = read_objects(path, report)
    if not objects:
        return []
    folder = f"{category}_{source}"
    image = _image_file(root, folder, path.stem, text(field_of(record, "filename")), path,
                        list_file)

    def viewpoint(obj: Any, index: int, bbox: np.ndarray) -> dict[str, float]:
        return {name: scalar(getattr(obj.viewpoint, name),
                             object_where(path, index, f"viewpoint.{name}"))
                for name in CONTINUOUS_FIELDS}

    return object_rows(path, objects, image, image_size(record, image, path), root=root,
                       split=split, source=source, id_prefix=f"{folder}/{path.stem}",
                       counts={category: cad_count},
                       drop_reason=lambda obj, index: (_check_finite_viewpoint(obj, path, index)
                                                       or _drop_reason(obj)),
                       viewpoint=viewpoint, report=report)


# --- CAD -----------------------------------------------------------------------------------------

def _categories(categories: Iterable[str] | None) -> list[str]:
    """The requested categories in the dataset's order (all 12 when None)."""
    return ordered_categories(None if categories is None else list(categories), CATEGORIES,
                              "PASCAL3D+")


def _mat_path(root: Path, category: str) -> Path:
    path = root / "CAD" / f"{category}.mat"
    if not path.is_file():
        raise DataError(f"{root / 'CAD' / category}: CAD models of '{category}' missing (expected "
                        f"NN.off files there, or {path})")
    return path


def _mat_models(root: Path, category: str) -> tuple[Path, list[Any]]:
    path = _mat_path(root, category)
    mat = load_mat(path, category)
    if category not in mat:
        raise DataError(f"{path}: variable '{category}' missing (expected the struct array of "
                        f"CAD models), found {sorted(k for k in mat if not k.startswith('__'))}")
    models = elements(mat[category])
    if not models:
        raise DataError(f"{path}: variable '{category}' holds no CAD models")
    return path, models


def cad_counts(root: str | Path, categories: Iterable[str] | None = None) -> dict[str, int]:
    """Number of CAD models of each category found in ``root/CAD`` (OFF folder, else .mat)."""
    root = Path(root)
    counts = {}
    for category in _categories(categories):
        files = numbered_off_files(root / "CAD" / category)
        if files is not None:
            counts[category] = len(files)
            continue
        mat = _mat_path(root, category)
        sizes = variable_sizes(mat, category)
        if not sizes.get(category):
            raise DataError(f"{mat}: expected a non-empty struct array variable '{category}', "
                            f"found {sizes}")
        counts[category] = sizes[category]
    return counts


def load_cad_models(root: str | Path, categories: Iterable[str] | None = None) -> list[CadModel]:
    """The CAD models of ``categories`` in ``shape_id`` order, in the PASCAL3D+ model frame."""
    root = Path(root)
    models: list[CadModel] = []
    for category in _categories(categories):
        files = numbered_off_files(root / "CAD" / category)
        if files is not None:
            meshes = [load_off(path) for path in files]
        else:
            path, structs = _mat_models(root, category)
            meshes = [mesh_from_struct(struct, f"{path}: {category}({k + 1})")
                      for k, struct in enumerate(structs)]
        offset = len(models)
        models.extend(CadModel(shape_id=offset + k, category=category, cad_index=k, mesh=m)
                      for k, m in enumerate(meshes))
    return models


# --- the table -----------------------------------------------------------------------------------

def _read_files(jobs: list[tuple[str, str, str, Path, Path]], root: Path, counts: dict[str, int]
                ) -> tuple[list[dict[str, Any]], LoadReport]:
    """The rows of some annotation files, each job (category, source, split, annotation file,
    list file), and what reading them counted."""
    report = LoadReport(DROP_REASONS, drops={c: Counter() for c in counts})
    rows: list[dict[str, Any]] = []
    for category, source, split, path, list_file in jobs:
        rows.extend(_read_record(path, category, source, split, list_file, root, counts[category],
                                 report))
    return rows, report


def load_instances_with_report(root: str | Path, categories: Iterable[str] | None = None,
                               workers: int = 1) -> tuple[pd.DataFrame, LoadReport]:
    """The instance table of ``categories`` (see the module doc) and what was dropped and why,
    the annotation files read on ``workers`` processes (the result does not depend on how many).

    Rows are sorted by category (dataset order), source, image id and object index.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: PASCAL3D+ root not found (expected a directory holding "
                        "Annotations/, Images/, Image_sets/, PASCAL/ and CAD/)")
    wanted = _categories(categories)
    counts = cad_counts(root, wanted)
    report = LoadReport(DROP_REASONS, drops={c: Counter() for c in wanted})
    jobs = []
    for category in wanted:
        found = _annotation_jobs(root, category, report)
        report.annotation_files += len(found)
        jobs += [(category, *job) for job in found]
    rows = read_annotations(functools.partial(_read_files, root=root, counts=counts), jobs, report,
                            workers)
    table = finish_table(rows, CATEGORIES, counts)
    log.info("read %d annotation files under %s: kept %d objects, ignored %d of other classes, "
             "dropped %s, clipped %d boxes", report.annotation_files, root, len(table),
             report.other_class, report.drop_totals(), report.boxes_clipped)
    return table, report


def load_instances(root: str | Path, categories: Iterable[str] | None = None) -> pd.DataFrame:
    """The instance table; ``df.attrs["drops"]`` holds the dropped objects per reason and
    ``df.attrs["report"]`` the full :class:`LoadReport` as plain data."""
    return with_report(*load_instances_with_report(root, categories))


def validate_instances(table: pd.DataFrame, counts: dict[str, int], categories: Sequence[str],
                       root: str | Path) -> None:
    """Check a table before it is used: every category has test instances, every ``cad_index``
    lies within its category's CAD list. Raises DataError naming the file and field."""
    root = Path(root)
    validate_table(table, counts, categories, root, lambda category: (
        f"{root / 'Annotations' / f'{category}_pascal'}: field 'objects': no test instance of "
        f"'{category}' (expected objects of that class with a continuous viewpoint in images of "
        f"the VOC val list {VOC_MAIN / f'{category}_val.txt'})"))
