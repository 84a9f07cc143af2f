"""Reader of the ObjectNet3D release (Xiang et al., ECCV 2016) into the instance table.

The layout and rules come from the dataset's toolbox (yuxng/ObjectNet3D_toolbox); the file that
shows each is named where it is used, and "unverified" marks what no toolbox file settles:

- ``Images/<id>.JPEG`` and ``Annotations/<id>.mat`` holding ``record.objects``, a struct array with
  ``class``, ``bbox`` (1-based, inclusive), ``viewpoint`` and ``cad_index`` (1-based)
  (show_pose_annotations.m); ``Image_sets/train.txt`` and ``val.txt``, one id per line
  (VOCevaldetview_validation.m reads val.txt so).
- CAD models as ``CAD/off/<class>/NN.off`` (draw_cad_off_file.m; 0-based faces: load_off_file.m
  adds 1), ``CAD/mat/<class>.mat`` holding a struct array named after the class (draw_cad.m), or
  ``CAD/cads.mat`` holding ``cads{k}(cad_index).vertices/faces`` and ``class_names``
  (show_pose_annotations.m, count_objects.m). This order is the order they are tried in.
- Viewpoint (show_pose_annotations.m): an empty ``viewpoint`` has no pose; an absent or empty
  ``azimuth``/``elevation`` falls back to ``azimuth_coarse``/``elevation_coarse``; empty fields are
  filled with theta 0, distance 5, focal 1, viewport 2000 and the box centre as principal point.
  Every fill is counted. ``distance == 0`` has no projection (project_3d.m), so no pose.
- The camera is PASCAL3D+'s: project_3d_msid.m is the OpenCV form of project_3d.m (the tests project
  CAD vertices both ways).
- Unverified: the ``truncated``/``occluded``/``difficult`` fields (no toolbox file reads them;
  PoseContrast's ObjectNet3D script does), ``record.imgsize`` (the image header is read when it
  is absent) and objects without ``cad_index`` (dropped and counted). Azimuths are stored modulo
  360 (PoseContrast maps ObjectNet3D's to [0, 360) the same way); the rotation is unchanged.

Protocol: train = ``train.txt``, test = ``val.txt`` (the peers' protocol; ``test.txt`` has no
public annotations and is not read). A listed image whose file is missing is skipped and counted.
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

from shapepose.categories import OBJECTNET3D_CATEGORIES
from shapepose.data.instances import (LoadReport, find_image, finish_table, image_size,
                                      object_rows, object_where, ordered_categories,
                                      read_annotations, read_image_list, read_objects, validate_table,
                                      with_report)
from shapepose.data.matfile import (elements, field_of, load_mat, numbers, scalar, text,
                                    variable_sizes)
from shapepose.data.meshes import CadModel, load_off, mesh_from_struct, numbered_off_files
from shapepose.errors import DataError

log = logging.getLogger(__name__)

SOURCE = "objectnet3d"
SPLITS = (("train", "train"), ("val", "test"))  # (list in Image_sets/, table split)
DROP_REASONS = ("no_viewpoint", "no_angles", "zero_distance", "no_cad_index")
# Fields filled when empty, with show_pose_annotations.m's defaults (px, py: the box centre).
DEFAULTS = {"theta": 0.0, "distance": 5.0, "focal": 1.0, "viewport": 2000.0}
__all__ = ["DROP_REASONS", "cad_counts", "load_cad_models", "load_instances",
           "load_instances_with_report", "validate_instances"]


# --- CAD -----------------------------------------------------------------------------------------

def _categories(categories: Iterable[str] | None) -> list[str]:
    """The requested categories in the dataset's order (all 100 when None)."""
    return ordered_categories(None if categories is None else list(categories),
                              OBJECTNET3D_CATEGORIES, "ObjectNet3D")


def _missing_cad(root: Path, category: str) -> DataError:
    return DataError(f"{root / 'CAD' / 'off' / category}: CAD models of '{category}' missing "
                     f"(expected NN.off files there, {root / 'CAD' / 'mat' / f'{category}.mat'} "
                     f"or {root / 'CAD' / 'cads.mat'})")


def _cads_mat(root: Path) -> tuple[Path, dict[str, list[Any]]]:
    """``CAD/cads.mat``: the CAD structs of every class, by name (``cads{k}`` is the struct
    array of ``class_names{k}``)."""
    path = root / "CAD" / "cads.mat"
    mat = load_mat(path, "cads")
    missing = [name for name in ("cads", "class_names") if name not in mat]
    if missing:
        raise DataError(f"{path}: variable(s) {missing} missing (expected the cell 'cads' of CAD "
                        "struct arrays and the cell 'class_names')")
    names = [text(n) for n in elements(mat["class_names"])]
    # squeeze_me unwraps a one-element cell: its one entry is then the struct array itself
    cads = [mat["cads"]] if len(names) == 1 else elements(mat["cads"])
    if len(cads) != len(names):
        raise DataError(f"{path}: variable 'cads' has {len(cads)} entries but 'class_names' "
                        f"{len(names)} (expected one CAD struct array per class)")
    return path, {name: elements(structs) for name, structs in zip(names, cads)}


def _mat_structs(root: Path, category: str) -> tuple[Path, list[Any]] | None:
    """The CAD structs of ``category`` from ``CAD/mat/<class>.mat``, else ``CAD/cads.mat``;
    None when neither file exists."""
    path = root / "CAD" / "mat" / f"{category}.mat"
    if path.is_file():
        mat = load_mat(path, category)
        structs = elements(mat.get(category))
        if not structs:
            raise DataError(f"{path}: variable '{category}' missing or empty (expected the struct "
                            f"array of CAD models), found "
                            f"{sorted(k for k in mat if not k.startswith('__'))}")
        return path, structs
    if not (root / "CAD" / "cads.mat").is_file():
        return None
    path, by_class = _cads_mat(root)
    if not by_class.get(category):
        raise DataError(f"{path}: class '{category}' has no CAD models in variable 'cads' (its "
                        f"'class_names' are {sorted(by_class)[:5]}...)")
    return path, by_class[category]


def cad_counts(root: str | Path, categories: Iterable[str] | None = None) -> dict[str, int]:
    """Number of CAD models of each category (OFF folder, else per-class .mat, else cads.mat)."""
    root = Path(root)
    counts: dict[str, int] = {}
    by_class: dict[str, list[Any]] | None = None
    for category in _categories(categories):
        files = numbered_off_files(root / "CAD" / "off" / category)
        mat = root / "CAD" / "mat" / f"{category}.mat"
        if files is not None:
            counts[category] = len(files)
        elif mat.is_file():
            counts[category] = variable_sizes(mat, category).get(category, 0)
            if not counts[category]:
                raise DataError(f"{mat}: variable '{category}' missing or empty (expected the "
                                "struct array of CAD models)")
        elif (root / "CAD" / "cads.mat").is_file():
            if by_class is None:
                by_class = _cads_mat(root)[1]
            counts[category] = len(by_class.get(category, []))
            if not counts[category]:
                raise DataError(f"{root / 'CAD' / 'cads.mat'}: class '{category}' has no CAD "
                                "models in variable 'cads'")
        else:
            raise _missing_cad(root, category)
    return counts


def load_cad_models(root: str | Path, categories: Iterable[str] | None = None) -> list[CadModel]:
    """The CAD models of ``categories`` in ``shape_id`` order, in the model frame the poses refer
    to (PASCAL3D+'s)."""
    root = Path(root)
    models: list[CadModel] = []
    for category in _categories(categories):
        files = numbered_off_files(root / "CAD" / "off" / category)
        if files is not None:
            meshes = [load_off(path) for path in files]
        else:
            found = _mat_structs(root, category)
            if found is None:
                raise _missing_cad(root, category)
            path, structs = found
            meshes = [mesh_from_struct(struct, f"{path}: {category}({k + 1})")
                      for k, struct in enumerate(structs)]
        offset = len(models)
        models.extend(CadModel(shape_id=offset + k, category=category, cad_index=k, mesh=m)
                      for k, m in enumerate(meshes))
    return models


# --- records -------------------------------------------------------------------------------------

def _drop_reason(obj: Any, path: Path, index: int) -> str | None:
    """Why an object has no pose to learn from (None when it has one)."""
    viewpoint = field_of(obj, "viewpoint")
    if not isinstance(viewpoint, mat_struct):
        return "no_viewpoint"
    for name in ("azimuth", "elevation"):
        if field_of(viewpoint, name) is None and field_of(viewpoint, f"{name}_coarse") is None:
            return "no_angles"
    distance = field_of(viewpoint, "distance")
    if distance is not None and scalar(distance,
                                       object_where(path, index, "viewpoint.distance")) == 0:
        return "zero_distance"
    if field_of(obj, "cad_index") is None:
        return "no_cad_index"
    return None


def _view(obj: Any, bbox: np.ndarray, path: Path, index: int,
          report: LoadReport) -> dict[str, float]:
    """The viewpoint with the toolbox's fallbacks and fills (counted), checked to be finite;
    ``px, py`` still 1-based."""
    vp = obj.viewpoint
    defaults = {**DEFAULTS, "px": (bbox[0] + bbox[2]) / 2, "py": (bbox[1] + bbox[3]) / 2}
    view = {}
    for name in ("azimuth", "elevation", *defaults):
        where = object_where(path, index, f"viewpoint.{name}")
        raw = field_of(vp, name)
        if raw is None and name in ("azimuth", "elevation"):
            raw, where = field_of(vp, f"{name}_coarse"), f"{where}_coarse"
            report.fills[name] += 1
        if raw is None:
            report.fills[name] += 1
            view[name] = float(defaults[name])
            continue
        value = numbers(raw, where, 1)[0]
        if not np.isfinite(value):
            raise DataError(f"{where}: expected a finite number, got {value}")
        view[name] = float(value)
    view["azimuth"] %= 360.0
    return view


def _read_record(path: Path, split: str, list_file: Path, root: Path, counts: dict[str, int],
                 report: LoadReport) -> list[dict[str, Any]]:
    """The kept objects of one annotation file, as table rows (without shape_id and rotation);
    none when the image file is missing (counted)."""
    record, objects = read_objects(path, report)
    if not objects:
        return []
    image = find_image(root / "Images", path.stem, text(field_of(record, "filename")))
    if image is None:
        report.images_missing += 1
        log.warning("%s: image file missing (image %s is listed in %s), its objects skipped",
                    root / "Images" / f"{path.stem}.JPEG", path.stem, list_file)
        return []
    return object_rows(path, objects, image, image_size(record, image, path), root=root,
                       split=split, source=SOURCE, id_prefix=path.stem, counts=counts,
                       drop_reason=lambda obj, index: _drop_reason(obj, path, index),
                       viewpoint=lambda obj, index, bbox: _view(obj, bbox, path, index, report),
                       report=report)


def _annotation_jobs(root: Path, report: LoadReport) -> list[tuple[str, Path, Path]]:
    """(split, annotation file, list file) of every image the protocol reads."""
    jobs, listed = [], set()
    for list_name, split in SPLITS:
        list_file = root / "Image_sets" / f"{list_name}.txt"
        if not list_file.is_file():
            raise DataError(f"{list_file}: missing (expected the '{list_name}' image list of "
                            "ObjectNet3D, one image id per line)")
        for image_id in read_image_list(list_file):
            if image_id in listed:
                raise DataError(f"{list_file}: image {image_id} is listed twice (expected "
                                "disjoint train and val lists)")
            listed.add(image_id)
            annotation = root / "Annotations" / f"{image_id}.mat"
            if not annotation.is_file():
                raise DataError(f"{annotation}: missing (image {image_id} is listed in "
                                f"{list_file})")
            jobs.append((split, annotation, list_file))
    report.images_not_in_split += sum(1 for p in (root / "Annotations").glob("*.mat")
                                      if p.stem not in listed)
    return jobs


# --- the table -----------------------------------------------------------------------------------

def _read_files(jobs: list[tuple[str, Path, Path]], root: Path, counts: dict[str, int]
                ) -> tuple[list[dict[str, Any]], LoadReport]:
    """The rows of some annotation files, each job (split, annotation file, list file), and what
    reading them counted."""
    report = LoadReport(DROP_REASONS, drops={c: Counter() for c in counts})
    rows: list[dict[str, Any]] = []
    for split, path, list_file in jobs:
        rows.extend(_read_record(path, split, list_file, root, counts, report))
    return rows, report


def load_instances_with_report(root: str | Path, categories: Iterable[str] | None = None,
                               workers: int = 1) -> tuple[pd.DataFrame, LoadReport]:
    """The instance table of ``categories`` (see the module doc) and what was dropped, filled
    and skipped, the annotation files read on ``workers`` processes (the result does not depend
    on how many). Rows are sorted by category (dataset order), image id and object index."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: ObjectNet3D root not found (expected a directory holding "
                        "Annotations/, Images/, Image_sets/ and CAD/)")
    wanted = _categories(categories)
    counts = cad_counts(root, wanted)
    report = LoadReport(DROP_REASONS, drops={c: Counter() for c in wanted})
    jobs = _annotation_jobs(root, report)
    report.annotation_files = len(jobs)
    rows = read_annotations(functools.partial(_read_files, root=root, counts=counts), jobs, report,
                            workers)
    table = finish_table(rows, OBJECTNET3D_CATEGORIES, counts)
    log.info("read %d annotation files under %s: kept %d objects, ignored %d of other classes, "
             "dropped %s, filled %s, skipped %d images without their file, clipped %d boxes",
             report.annotation_files, root, len(table), report.other_class, report.drop_totals(),
             dict(report.fills), report.images_missing, report.boxes_clipped)
    return table, report


def load_instances(root: str | Path, categories: Iterable[str] | None = None) -> pd.DataFrame:
    """The instance table (the contract of :func:`shapepose.data.pascal3d.load_instances`);
    ``df.attrs["drops"]`` and ``df.attrs["report"]`` hold what was dropped and filled."""
    return with_report(*load_instances_with_report(root, categories))


def validate_instances(table: pd.DataFrame, counts: dict[str, int], categories: Sequence[str],
                       root: str | Path) -> None:
    """Check a table before it is used: every category has test instances, every ``cad_index``
    lies within its category's CAD list. Raises DataError naming the file and field."""
    root = Path(root)
    validate_table(table, counts, categories, root, lambda category: (
        f"{root / 'Image_sets' / 'val.txt'}: no test instance of '{category}' (expected objects "
        "of that class with a viewpoint and a CAD index in the images of the val list)"))
