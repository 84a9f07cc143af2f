"""A tiny PASCAL3D+ release written in the real on-disk format, for the reader's tests.

Everything goes through ``scipy.io.savemat`` in the nesting the release has (specs/pascal3d.md §7):
``record`` with a (1, N) struct array of objects, 1-based inclusive boxes and ``px, py``, flags as
uint8 or doubles, viewpoints with all 14 fields or only the coarse ones, empty fields as (0, 0)
arrays; CAD models as ``CAD/{cat}.mat`` (1-based faces, ``pnames`` cell, one field per keypoint,
one missing) and as ``CAD/{cat}/NN.off`` (0-based); images as JPEGs.

:func:`build_fixture` writes two categories (aeroplane with OFF and .mat CAD, PASCAL and ImageNet
images; car with .mat CAD only and PASCAL images only) and returns what a correct reader must find.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import scipy.io
import trimesh

EMPTY = np.zeros((0, 0))
OBJECT_FIELDS = ("class", "view", "bbox", "bndbox", "orglabel", "truncated", "occluded",
                 "difficult", "viewpoint", "cad_index", "anchors", "polygon", "mask")
VOC_MAIN = "PASCAL/VOCdevkit/VOC2012/ImageSets/Main"
KEYPOINTS = {"aeroplane": ["left_wing", "right_wing", "rudder_upper", "noselanding", "tail"],
             "car": ["left_front_wheel", "right_front_wheel", "left_back_wheel",
                     "right_back_wheel"]}
PASCAL_SIZE = (64, 48)
IMAGENET_SIZE = (80, 60)


def viewpoint(azimuth: float, elevation: float, theta: float, distance: float, px: float,
              py: float, focal: float = 1.0, viewport: float = 3000.0) -> dict[str, Any]:
    """A continuous viewpoint with all 14 fields (``px, py`` 1-based, as annotated)."""
    return {"azimuth_coarse": float(round(azimuth / 15) * 15 % 360),
            "elevation_coarse": float(round(elevation / 15) * 15),
            "azimuth": float(azimuth), "elevation": float(elevation), "distance": float(distance),
            "focal": float(focal), "px": float(px), "py": float(py), "theta": float(theta),
            "error": 0.0, "interval_azimuth": 15.0, "interval_elevation": 15.0,
            "num_anchor": 4.0, "viewport": float(viewport)}


def coarse_viewpoint(azimuth: float, elevation: float) -> dict[str, Any]:
    """A viewpoint with only the coarse fields (no continuous pose)."""
    return {"azimuth_coarse": float(azimuth), "elevation_coarse": float(elevation)}


def make_object(cls: str, bbox: tuple[float, float, float, float], view: Any = EMPTY,
                cad_index: Any = EMPTY, truncated: Any = 0.0, occluded: Any = 0.0,
                difficult: Any = 0.0) -> dict[str, Any]:
    """One object of a record; ``bbox`` is [xmin ymin xmax ymax] 1-based inclusive, ``cad_index``
    1-based (or EMPTY)."""
    anchors = EMPTY
    if isinstance(view, dict) and "azimuth" in view:
        anchors = {"left_wing": {"location": np.array([[bbox[0] + 1.0, bbox[1] + 1.0]]),
                                 "status": 1.0},
                   "tail": {"location": EMPTY, "status": 3.0}}
    return {"class": cls, "view": "Frontal", "bbox": np.array([bbox], dtype=np.float64),
            "bndbox": {"xmin": float(bbox[0]), "ymin": float(bbox[1]), "xmax": float(bbox[2]),
                       "ymax": float(bbox[3])},
            "orglabel": 1.0, "truncated": truncated, "occluded": occluded,
            "difficult": difficult, "viewpoint": view,
            "cad_index": float(cad_index) if not isinstance(cad_index, np.ndarray) else cad_index,
            "anchors": anchors, "polygon": EMPTY, "mask": EMPTY}


def write_record(path: Path, filename: str, width: int, height: int,
                 objects: list[dict[str, Any]]) -> None:
    """Write an annotation file with variable ``record`` in the release's nesting."""
    array = np.zeros((1, len(objects)), dtype=[(name, object) for name in OBJECT_FIELDS])
    for k, obj in enumerate(objects):
        array[0, k] = tuple(obj[name] for name in OBJECT_FIELDS)
    record = {"folder": path.parent.name, "filename": filename,
              "source": {"database": "PASCAL3D+", "annotation": "PASCAL3D+", "image": "flickr"},
              "size": {"width": float(width), "height": float(height), "depth": 3.0},
              "segmented": 0.0, "imgsize": np.array([[width, height, 3]], dtype=np.float64),
              "database": "PASCAL3D+", "objects": array}
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {"record": record})


def write_image(path: Path, width: int, height: int, seed: int) -> None:
    """A smooth random colour image as JPEG (or PNG by suffix)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(4, 4, 3), dtype=np.uint8)
    image = cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image)


def cad_meshes(count: int, seed: int) -> list[trimesh.Trimesh]:
    """Boxes of distinct sizes, deliberately off-centre (the reader must not re-centre them)."""
    rng = np.random.default_rng(seed)
    meshes = []
    for k in range(count):
        box = trimesh.creation.box(extents=(0.6 + 0.1 * k, 0.3, 0.2))
        box.apply_translation(rng.uniform(-0.2, 0.2, size=3) + np.array([0.05, 0.0, 0.1]))
        meshes.append(box)
    return meshes


def write_cad_mat(path: Path, category: str, meshes: list[trimesh.Trimesh],
                  missing_keypoint: tuple[int, str] | None = None) -> None:
    """``CAD/{cat}.mat``: a (1, M) struct array with vertices, 1-based faces, pnames, keypoints."""
    names = KEYPOINTS[category]
    array = np.zeros((1, len(meshes)),
                     dtype=[(n, object) for n in ["vertices", "faces", "pnames"] + names])
    for k, mesh in enumerate(meshes):
        points = []
        for j, name in enumerate(names):
            if missing_keypoint == (k, name):
                points.append(EMPTY)
            else:
                points.append(np.asarray(mesh.vertices[j % len(mesh.vertices)])[None, :])
        array[0, k] = (np.asarray(mesh.vertices, np.float64),
                       np.asarray(mesh.faces, np.float64) + 1.0,
                       np.array([names], dtype=object), *points)
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {category: array})


def write_off(path: Path, mesh: trimesh.Trimesh) -> None:
    """Standard OFF with 0-based faces, written by hand as the release's files are laid out."""
    lines = ["OFF", f"{len(mesh.vertices)} {len(mesh.faces)} 0"]
    lines += [" ".join(f"{v:.6f}" for v in vertex) for vertex in mesh.vertices]
    lines += ["3 " + " ".join(str(int(i)) for i in face) for face in mesh.faces]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


@dataclass
class Fixture:
    """A written root and what the reader must find in it."""

    root: Path
    categories: tuple[str, ...]
    cad_counts: dict[str, int]
    cad_meshes: dict[str, list[trimesh.Trimesh]]
    # instance_id -> annotated values (1-based bbox/px/py/cad_index, as written)
    expected: dict[str, dict[str, Any]] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)
    other_class: int = 0
    images_not_in_split: int = 0


def _add(fixture: Fixture, folder: str, image_id: str, split: str, size: tuple[int, int],
         objects: list[dict[str, Any]], seed: int, listed: bool = True) -> None:
    category, source = folder.rsplit("_", 1)
    ext = ".jpg" if source == "pascal" else ".JPEG"
    write_record(fixture.root / "Annotations" / folder / f"{image_id}.mat", image_id + ext,
                 size[0], size[1], objects)
    write_image(fixture.root / "Images" / folder / f"{image_id}{ext}", size[0], size[1], seed)
    if not listed:
        fixture.images_not_in_split += 1
        return
    for index, obj in enumerate(objects):
        view = obj["viewpoint"]
        if obj["class"] != category:
            fixture.other_class += 1
            continue
        if not isinstance(view, dict):
            fixture.drops["no_viewpoint"] = fixture.drops.get("no_viewpoint", 0) + 1
        elif "azimuth" not in view:
            fixture.drops["coarse_only"] = fixture.drops.get("coarse_only", 0) + 1
        elif view["distance"] == 0:
            fixture.drops["zero_distance"] = fixture.drops.get("zero_distance", 0) + 1
        elif view["azimuth"] == view["elevation"] == view["theta"] == 0:
            fixture.drops["zero_angles"] = fixture.drops.get("zero_angles", 0) + 1
        elif isinstance(obj["cad_index"], np.ndarray):
            fixture.drops["no_cad_index"] = fixture.drops.get("no_cad_index", 0) + 1
        else:
            fixture.expected[f"{folder}/{image_id}/{index}"] = {
                "category": category, "source": source, "split": split, "image_id": image_id,
                "object_index": index, "image_path": f"Images/{folder}/{image_id}{ext}",
                "bbox": obj["bbox"][0].tolist(), "img_w": size[0], "img_h": size[1],
                "cad_index": int(obj["cad_index"]),
                **{k: view[k] for k in ("azimuth", "elevation", "theta", "distance", "focal",
                                        "viewport", "px", "py")},
                **{k: bool(float(obj[k])) for k in ("truncated", "occluded", "difficult")}}


def build_fixture(root: Path) -> Fixture:
    """Write the two-category root described in the module doc under ``root``."""
    meshes = {"aeroplane": cad_meshes(3, seed=1), "car": cad_meshes(2, seed=2)}
    fx = Fixture(root=root, categories=("aeroplane", "car"), cad_counts={"aeroplane": 3, "car": 2},
                 cad_meshes=meshes)
    for k, mesh in enumerate(meshes["aeroplane"]):
        write_off(root / "CAD" / "aeroplane" / f"{k + 1:02d}.off", mesh)
    write_cad_mat(root / "CAD" / "aeroplane.mat", "aeroplane", meshes["aeroplane"],
                  missing_keypoint=(1, "tail"))
    write_cad_mat(root / "CAD" / "car.mat", "car", meshes["car"], missing_keypoint=(0, "left_back_wheel"))

    u8 = np.uint8
    shared = [  # image 2008_000003 holds both categories: one file in each folder
        make_object("aeroplane", (3, 4, 30, 20), coarse_viewpoint(30, 15), cad_index=1),
        make_object("aeroplane", (5, 5, 25, 25), viewpoint(10, 10, 0, 0, 12, 12), cad_index=1),
        make_object("aeroplane", (10, 8, 44, 33), viewpoint(350, 20, 0, 5, 20, 20), cad_index=3,
                    occluded=u8(1), truncated=u8(0), difficult=u8(0)),
        make_object("car", (30, 20, 60, 45), viewpoint(120, 8, -4, 5.5, 44, 33), cad_index=2,
                    truncated=1.0)]
    _add(fx, "aeroplane_pascal", "2008_000001", "test", PASCAL_SIZE,
         [make_object("aeroplane", (5, 6, 40, 30), viewpoint(30, 10, 5, 4.5, 33, 25),
                      cad_index=2, truncated=u8(0), occluded=u8(0), difficult=u8(0))], seed=11)
    _add(fx, "aeroplane_pascal", "2008_000002", "train", PASCAL_SIZE,
         [make_object("aeroplane", (1, 1, 64, 48), viewpoint(200, -5, -10, 6, 32.5, 24.5),
                      cad_index=1, truncated=1.0),
          make_object("person", (10, 10, 20, 30))], seed=12)
    _add(fx, "aeroplane_pascal", "2008_000003", "test", PASCAL_SIZE, shared, seed=13)
    _add(fx, "aeroplane_pascal", "2008_000004", "test", PASCAL_SIZE,
         [make_object("aeroplane", (2, 2, 20, 20), viewpoint(0, 0, 0, 5, 10, 10), cad_index=1),
          make_object("aeroplane", (20, 2, 40, 20), viewpoint(60, 5, 1, 5, 30, 10)),
          make_object("aeroplane", (2, 20, 20, 40), cad_index=2)], seed=14)
    _add(fx, "aeroplane_pascal", "2008_000005", "none", PASCAL_SIZE,
         [make_object("aeroplane", (2, 2, 20, 20), viewpoint(40, 5, 0, 5, 10, 10), cad_index=1)],
         seed=15, listed=False)
    _add(fx, "aeroplane_imagenet", "n02690373_1", "train", IMAGENET_SIZE,
         [make_object("aeroplane", (8, 10, 70, 50), viewpoint(90, 30, 15, 3, 41, 31),
                      cad_index=3, difficult=u8(1))], seed=16)
    _add(fx, "aeroplane_imagenet", "n02690373_2", "train", IMAGENET_SIZE,
         [make_object("aeroplane", (2, 3, 50, 40), viewpoint(270, 0.5, -3, 7, 26, 21), cad_index=1),
          make_object("aeroplane", (40, 5, 79, 58), viewpoint(45, 60, 2, 8, 60, 30), cad_index=2)],
         seed=17)
    _add(fx, "car_pascal", "2008_000003", "test", PASCAL_SIZE, shared, seed=13)
    _add(fx, "car_pascal", "2008_000006", "train", PASCAL_SIZE,
         [make_object("car", (4, 6, 58, 44), viewpoint(10, 5, 0, 4, 30, 22), cad_index=1,
                      occluded=u8(0))], seed=18)

    main = root / VOC_MAIN
    main.mkdir(parents=True, exist_ok=True)
    (main / "aeroplane_train.txt").write_text("2008_000002  1\n2008_000010 -1\n")
    (main / "aeroplane_val.txt").write_text("2008_000001  1\n2008_000003  1\n2008_000004  0\n"
                                            "2008_000011 -1\n")
    (main / "car_train.txt").write_text("2008_000006  1\n2008_000002 -1\n")
    (main / "car_val.txt").write_text("2008_000003  1\n2008_000001 -1\n")
    (main / "train.txt").write_text("2008_000002\n2008_000006\n2008_000010\n")
    (main / "val.txt").write_text("2008_000001\n2008_000003\n2008_000004\n2008_000011\n")
    sets = root / "Image_sets"
    sets.mkdir(parents=True, exist_ok=True)
    (sets / "aeroplane_imagenet_train.txt").write_text("n02690373_1\n")
    (sets / "aeroplane_imagenet_val.txt").write_text("n02690373_2\n")
    return fx
