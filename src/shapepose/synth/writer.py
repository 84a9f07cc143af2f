"""Writing SynthPascal in the PASCAL3D+ release 1.1 on-disk format (``specs/pascal3d.md``).

Annotations are MATLAB v5 files holding a ``record`` struct in the real nesting (a (1, N)
object-field structured array of objects, spec section 7), encoded by ``shapepose.synth.mat5`` into
the bytes ``scipy.io.savemat`` would write. In memory everything is
0-based (boxes x2/y2 exclusive, ``px``/``py`` 0-based pixels, ``cad_index`` 0-based); this module is
the one place that converts to the file's MATLAB conventions (1-based inclusive boxes, 1-based
``px``/``py`` and ``cad_index``, 1-based faces in ``CAD/{cat}.mat``).

Where savemat stamps the current time into the MAT header, a fixed text stands, so that the same
dataset is byte-identical on every run.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from shapepose.synth import mat5
from shapepose.synth.cad import KEYPOINT_NAMES, CadModel

VOC_SUBDIR = Path("PASCAL/VOCdevkit/VOC2012/ImageSets/Main")
MAT_HEADER = b"MATLAB 5.0 MAT-file, Platform: posix, Created by: shapepose.synth (SynthPascal)"
OBJECT_FIELDS = ("class", "view", "bbox", "bndbox", "orglabel", "truncated", "occluded", "difficult",
                 "viewpoint", "cad_index", "anchors")
COARSE_STEP_DEG = 15.0


@dataclass
class Viewpoint:
    """A continuous viewpoint; ``px``/``py`` 0-based pixels of the projected CAD origin."""

    azimuth: float
    elevation: float
    theta: float
    distance: float
    px: float
    py: float
    focal: float = 1.0
    viewport: float = 3000.0


@dataclass
class ObjectAnnotation:
    """One object of an image, 0-based: ``bbox`` = (x1, y1, x2, y2) with x2/y2 exclusive."""

    category: str
    bbox: tuple[int, int, int, int]
    truncated: bool = False
    occluded: bool = False
    difficult: bool = False
    viewpoint: Viewpoint | None = None
    cad_index: int | None = None
    keypoints: dict[str, tuple[float, float, int]] = field(default_factory=dict)  # name -> (x, y, status)


def _empty() -> np.ndarray:
    return np.zeros((0, 0))


def _viewpoint_struct(vp: Viewpoint, num_anchor: int) -> dict:
    coarse_az = float(np.mod(np.round(vp.azimuth / COARSE_STEP_DEG) * COARSE_STEP_DEG, 360.0))
    coarse_el = float(np.round(vp.elevation / COARSE_STEP_DEG) * COARSE_STEP_DEG)
    return {
        "azimuth_coarse": coarse_az, "elevation_coarse": coarse_el,
        "azimuth": float(vp.azimuth), "elevation": float(vp.elevation),
        "distance": float(vp.distance), "focal": float(vp.focal),
        "px": float(vp.px) + 1.0, "py": float(vp.py) + 1.0,
        "theta": float(vp.theta), "error": 0.0,
        "interval_azimuth": COARSE_STEP_DEG, "interval_elevation": COARSE_STEP_DEG,
        "num_anchor": float(num_anchor), "viewport": float(vp.viewport),
    }


def _anchors(obj: ObjectAnnotation) -> dict | np.ndarray:
    if obj.viewpoint is None or obj.category not in KEYPOINT_NAMES:
        return _empty()
    out = {}
    for name in KEYPOINT_NAMES[obj.category]:
        if name in obj.keypoints:
            x, y, status = obj.keypoints[name]
            out[name] = {"location": np.array([[x + 1.0, y + 1.0]]), "status": float(status)}
        else:
            out[name] = {"location": _empty(), "status": 0.0}
    return out


def annotation_record(filename: str, folder: str, width: int, height: int,
                      objects: Sequence[ObjectAnnotation]) -> dict:
    """The ``record`` struct of one image, in the real PASCAL3D+ nesting (as savemat input)."""
    arr = np.empty((1, len(objects)), dtype=[(name, object) for name in OBJECT_FIELDS])
    for i, obj in enumerate(objects):
        x1, y1, x2, y2 = obj.bbox
        bbox = np.array([[x1 + 1.0, y1 + 1.0, float(x2), float(y2)]])
        arr[0, i]["class"] = obj.category
        arr[0, i]["view"] = "Unspecified" if obj.viewpoint is None else "Frontal"
        arr[0, i]["bbox"] = bbox
        arr[0, i]["bndbox"] = {"xmin": bbox[0, 0], "ymin": bbox[0, 1], "xmax": bbox[0, 2], "ymax": bbox[0, 3]}
        arr[0, i]["orglabel"] = 1.0
        arr[0, i]["truncated"] = float(obj.truncated)
        arr[0, i]["occluded"] = float(obj.occluded)
        arr[0, i]["difficult"] = float(obj.difficult)
        visible = sum(1 for _, _, s in obj.keypoints.values() if s == 1)
        arr[0, i]["viewpoint"] = _empty() if obj.viewpoint is None else _viewpoint_struct(obj.viewpoint, visible)
        arr[0, i]["cad_index"] = _empty() if obj.cad_index is None else float(obj.cad_index + 1)
        arr[0, i]["anchors"] = _anchors(obj)
    return {
        "folder": folder, "filename": filename, "source": {"database": "SynthPascal"},
        "size": {"width": float(width), "height": float(height), "depth": 3.0},
        "segmented": 0.0, "imgname": filename, "imgsize": np.array([[float(width), float(height), 3.0]]),
        "database": "SynthPascal", "objects": arr,
    }


def write_mat(path: Path, variables: dict) -> None:
    """A MATLAB v5 file of ``variables``, with the fixed header text ``MAT_HEADER``."""
    Path(path).write_bytes(mat5.encode(variables, MAT_HEADER))


def write_annotation(path: Path, filename: str, folder: str, width: int, height: int,
                     objects: Sequence[ObjectAnnotation]) -> None:
    """``Annotations/{folder}/{id}.mat`` holding ``record``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_mat(path, {"record": annotation_record(filename, folder, width, height, objects)})


def write_cad(root: Path, category: str, models: Sequence[CadModel]) -> None:
    """``CAD/{cat}/NN.off`` (0-based faces) and ``CAD/{cat}.mat`` (1-based faces, keypoints)."""
    folder = root / "CAD" / category
    folder.mkdir(parents=True, exist_ok=True)
    names = KEYPOINT_NAMES[category]
    dtype = [("vertices", object), ("faces", object), ("pnames", object)] + [(n, object) for n in names]
    arr = np.empty((1, len(models)), dtype=dtype)
    for i, model in enumerate(models):
        mesh = model.mesh()
        (folder / f"{i + 1:02d}.off").write_text(trimesh.exchange.off.export_off(mesh, digits=8))
        arr[0, i]["vertices"] = np.asarray(mesh.vertices, np.float64)
        arr[0, i]["faces"] = np.asarray(mesh.faces, np.float64) + 1.0
        pnames = np.empty((1, len(names)), dtype=object)
        pnames[0, :] = list(names)
        arr[0, i]["pnames"] = pnames
        for name in names:
            point = model.keypoints.get(name)
            arr[0, i][name] = _empty() if point is None else np.asarray(point, np.float64).reshape(1, 3)
    write_mat(root / "CAD" / f"{category}.mat", {category: arr})


def write_lines(path: Path, lines: Iterable[str]) -> None:
    """A text list, one entry per line (image sets)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{line}\n" for line in lines))


def write_image_sets(root: Path, categories: Sequence[str], imagenet: dict[str, dict[str, list[str]]],
                     voc: dict[str, list[tuple[str, set[str], set[str]]]]) -> None:
    """The split lists.

    ``imagenet[cat][split]``: ids for ``Image_sets/{cat}_imagenet_{split}.txt``.
    ``voc[split]``: (id, categories present, categories present only as difficult objects) for
    ``ImageSets/Main/{split}.txt`` and ``{cat}_{split}.txt`` (label 1 present, 0 difficult only, -1).
    """
    for cat in categories:
        for split in ("train", "val"):
            write_lines(root / "Image_sets" / f"{cat}_imagenet_{split}.txt", imagenet.get(cat, {}).get(split, []))
    main = root / VOC_SUBDIR
    for split in ("train", "val"):
        entries = sorted(voc.get(split, []))
        write_lines(main / f"{split}.txt", [image_id for image_id, _, _ in entries])
        for cat in categories:
            lines = []
            for image_id, present, difficult_only in entries:
                label = 0 if cat in difficult_only else (1 if cat in present else -1)
                lines.append(f"{image_id} {label:2d}")
            write_lines(main / f"{cat}_{split}.txt", lines)
