"""A tiny ObjectNet3D release written in the real on-disk format, for the reader's tests.

Annotations go through ``scipy.io.savemat`` in the nesting the toolbox reads (``record.objects`` a
(1, N) struct array; ``viewpoint`` a struct with every field, with empty (0, 0) fields, or with
only the coarse angles; ``cad_index`` 1-based; ``bbox`` 1-based inclusive), one of them as MATLAB
v7.3 (HDF5, the layout MATLAB writes: reversed dimensions, struct arrays as groups of reference
arrays, ``#refs#``, a 512-byte header). CAD models: ``CAD/cads.mat`` (``cads`` cell of struct
arrays, ``class_names`` in a non-alphabetical order), ``CAD/off/aeroplane/NN.off`` with a keypoint
file beside them and ``CAD/mat/car.mat``.

:func:`build_fixture` writes three categories (aeroplane, bed, car) and returns what a correct
reader must find: per kept object the annotated values with the toolbox's fills applied
(1-based ``bbox``, ``px``, ``py`` and ``cad_index``, as written), and the drop and fill counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import scipy.io
import trimesh
import fixtures_pascal3d
from fixtures_pascal3d import EMPTY, cad_meshes, write_image, write_off

CATEGORIES = ("aeroplane", "bed", "car")
OBJECT_FIELDS = ("class", "bbox", "truncated", "occluded", "difficult", "viewpoint", "cad_index",
                 "anchors")
VIEW_FIELDS = ("azimuth_coarse", "elevation_coarse", "azimuth", "elevation", "distance", "focal",
               "px", "py", "theta", "error", "interval_azimuth", "interval_elevation", "num_anchor",
               "viewport")
SIZE = (96, 72)
CAD_COUNTS = {"aeroplane": 3, "bed": 2, "car": 2}
MAT73_HEADER = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2018 HDF5 schema 1.00 ."


class Cell(list):
    """A MATLAB cell array (a plain list of dicts is a struct array)."""


def viewpoint(azimuth: Any = EMPTY, elevation: Any = EMPTY, theta: Any = EMPTY,
              distance: Any = EMPTY, px: Any = EMPTY, py: Any = EMPTY, focal: Any = EMPTY,
              viewport: Any = EMPTY, coarse: tuple[float, float] = (15.0, 15.0)
              ) -> dict[str, Any]:
    """A viewpoint with all 14 fields; a field left out is empty, as in the release."""
    given = {"azimuth": azimuth, "elevation": elevation, "distance": distance, "focal": focal,
             "px": px, "py": py, "theta": theta, "viewport": viewport}
    values = {"azimuth_coarse": coarse[0], "elevation_coarse": coarse[1], "error": 0.0,
              "interval_azimuth": 15.0, "interval_elevation": 15.0, "num_anchor": 0.0}
    values.update(given)
    return {name: values[name] if isinstance(values[name], np.ndarray) else float(values[name])
            for name in VIEW_FIELDS}


def coarse_viewpoint(azimuth: float, elevation: float) -> dict[str, Any]:
    """A viewpoint with only the coarse angles (the fields ``azimuth``/``elevation`` absent)."""
    return {"azimuth_coarse": float(azimuth), "elevation_coarse": float(elevation),
            "distance": 4.0, "theta": 2.0}


def make_object(cls: str, bbox: tuple[float, float, float, float], view: Any = EMPTY,
                cad_index: Any = EMPTY, truncated: Any = 0.0, occluded: Any = 0.0,
                difficult: Any = 0.0) -> dict[str, Any]:
    """One object; ``bbox`` is [xmin ymin xmax ymax] 1-based inclusive, ``cad_index`` 1-based."""
    return {"class": cls, "bbox": np.array([bbox], dtype=np.float64), "truncated": truncated,
            "occluded": occluded, "difficult": difficult, "viewpoint": view,
            "cad_index": cad_index if isinstance(cad_index, np.ndarray) else float(cad_index),
            "anchors": EMPTY}


def write_record(path: Path, image_id: str, objects: list[dict[str, Any]]) -> None:
    """``Annotations/<id>.mat`` with variable ``record`` (MATLAB v5)."""
    array = np.zeros((1, len(objects)), dtype=[(name, object) for name in OBJECT_FIELDS])
    for k, obj in enumerate(objects):
        array[0, k] = tuple(obj[name] for name in OBJECT_FIELDS)
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {"record": {"filename": f"{image_id}.JPEG", "database": "ObjectNet3D",
                                       "objects": array}})


# --- MATLAB v7.3 ---------------------------------------------------------------------------------

def _mat73_node(parent: h5py.Group, name: str, value: Any, f: h5py.File) -> None:
    """Write ``value`` as MATLAB v7.3 does under ``parent[name]``."""
    if isinstance(value, dict):
        group = parent.create_group(name)
        group.attrs["MATLAB_class"] = np.bytes_("struct")
        for key, item in value.items():
            _mat73_node(group, key, item, f)
    elif isinstance(value, Cell):
        refs = np.array([[_mat73_ref(item, f)] for item in value], dtype=h5py.ref_dtype)
        parent.create_dataset(name, data=refs).attrs["MATLAB_class"] = np.bytes_("cell")
    elif isinstance(value, list):  # struct array: one reference array per field
        group = parent.create_group(name)
        group.attrs["MATLAB_class"] = np.bytes_("struct")
        for key in value[0]:
            refs = np.array([[_mat73_ref(item[key], f)] for item in value], dtype=h5py.ref_dtype)
            group.create_dataset(key, data=refs)
    elif isinstance(value, str):
        codes = np.array([[ord(c)] for c in value], dtype=np.uint16)
        ds = parent.create_dataset(name, data=codes if value else np.array([0, 0], np.uint64))
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        if not value:
            ds.attrs["MATLAB_empty"] = np.uint8(1)
    else:
        array = np.atleast_2d(np.asarray(value, dtype=np.float64))
        empty = array.size == 0
        ds = parent.create_dataset(name, data=np.array(array.shape, np.uint64) if empty
                                   else array.T)
        ds.attrs["MATLAB_class"] = np.bytes_("double")
        if empty:
            ds.attrs["MATLAB_empty"] = np.uint8(1)


def _mat73_ref(value: Any, f: h5py.File) -> h5py.Reference:
    refs = f.require_group("#refs#")
    count = int(refs.attrs.get("count", 0))  # reserved before recursing: nested values add more
    refs.attrs["count"] = count + 1
    name = f"r{count}"
    _mat73_node(refs, name, value, f)
    return refs[name].ref


def write_mat73(path: Path, variables: dict[str, Any]) -> None:
    """A MATLAB v7.3 (HDF5) file of ``variables``, header included (scipy then refuses it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            _mat73_node(f, name, value, f)
    with open(path, "r+b") as out:
        out.write(MAT73_HEADER.ljust(116) + b" " * 8 + b"\x00\x02IM")


def record_as_mat73(objects: list[dict[str, Any]], image_id: str) -> dict[str, Any]:
    """The ``record`` of :func:`write_record` as the nested data :func:`write_mat73` takes."""
    def plain(value: Any) -> Any:
        return {k: plain(v) for k, v in value.items()} if isinstance(value, dict) else value
    return {"filename": f"{image_id}.JPEG", "objects": [plain(o) for o in objects]}


# --- CAD -----------------------------------------------------------------------------------------

def cad_struct_array(meshes: list[trimesh.Trimesh]) -> np.ndarray:
    """A (1, M) struct array of CAD models: vertices, 1-based faces, pnames and one keypoint."""
    array = np.zeros((1, len(meshes)), dtype=[(n, object) for n in
                                              ("vertices", "faces", "pnames", "top")])
    for k, mesh in enumerate(meshes):
        array[0, k] = (np.asarray(mesh.vertices, np.float64),
                       np.asarray(mesh.faces, np.float64) + 1.0,
                       np.array([["top"]], dtype=object), np.asarray(mesh.vertices[0])[None, :])
    return array


def write_cads_mat(path: Path, meshes: dict[str, list[trimesh.Trimesh]],
                   order: tuple[str, ...]) -> None:
    """``CAD/cads.mat``: ``cads`` (a cell of struct arrays) and ``class_names``, in ``order``."""
    cads = np.empty((1, len(order)), dtype=object)
    for k, name in enumerate(order):
        cads[0, k] = cad_struct_array(meshes[name])
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {"cads": cads, "class_names": np.array([list(order)], dtype=object)})


# --- the root ------------------------------------------------------------------------------------

@dataclass
class Fixture(fixtures_pascal3d.Fixture):
    """A written root and what the reader must find in it; ``expected`` holds the annotated values
    after the toolbox's fills (bbox, px, py and cad_index 1-based)."""

    fills: dict[str, int] = field(default_factory=dict)
    images_missing: int = 0


def _expect(fx: Fixture, image_id: str, index: int, split: str, obj: dict[str, Any],
            view: dict[str, float], fills: tuple[str, ...] = ()) -> None:
    fx.expected[f"{image_id}/{index}"] = {
        "category": obj["class"], "split": split, "image_id": image_id, "object_index": index,
        "image_path": f"Images/{image_id}.JPEG", "bbox": obj["bbox"][0].tolist(),
        "cad_index": int(obj["cad_index"]), **view,
        **{k: bool(float(obj[k])) for k in ("truncated", "occluded", "difficult")}}
    for name in fills:
        fx.fills[name] = fx.fills.get(name, 0) + 1


def _drop(fx: Fixture, reason: str) -> None:
    fx.drops[reason] = fx.drops.get(reason, 0) + 1


def _image(fx: Fixture, image_id: str, seed: int) -> None:
    write_image(fx.root / "Images" / f"{image_id}.JPEG", *SIZE, seed=seed)


def build_fixture(root: Path) -> Fixture:
    """Write the three-category root described in the module doc under ``root``."""
    meshes = {"aeroplane": cad_meshes(3, seed=3), "bed": cad_meshes(2, seed=4),
              "car": cad_meshes(2, seed=5)}
    fx = Fixture(root=root, categories=CATEGORIES, cad_counts=dict(CAD_COUNTS), cad_meshes=meshes)
    write_cads_mat(root / "CAD" / "cads.mat", meshes, ("car", "bed", "aeroplane"))
    for k, mesh in enumerate(meshes["aeroplane"]):
        write_off(root / "CAD" / "off" / "aeroplane" / f"{k + 1:02d}.off", mesh)
    write_off(root / "CAD" / "off" / "aeroplane" / "01_nose.off",
              trimesh.Trimesh(vertices=[[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]], faces=[[0, 1, 2]]))
    (root / "CAD" / "mat").mkdir(parents=True)
    scipy.io.savemat(root / "CAD" / "mat" / "car.mat", {"car": cad_struct_array(meshes["car"])})
    annotations, u8 = root / "Annotations", np.uint8
    full = dict(focal=1.0, viewport=2000.0)

    # n0001 (train): two classes, every field annotated
    objs = [make_object("aeroplane", (5, 6, 60, 40), viewpoint(30, 10, 5, 4.5, 33, 25, **full), 2),
            make_object("car", (40, 30, 96, 72), viewpoint(200, -5, -10, 6, 70, 50, **full), 1,
                        truncated=u8(1))]
    write_record(annotations / "n0001.mat", "n0001", objs)
    _image(fx, "n0001", 1)
    _expect(fx, "n0001", 0, "train", objs[0], dict(azimuth=30, elevation=10, theta=5, distance=4.5,
                                                    px=33, py=25, **full))
    _expect(fx, "n0001", 1, "train", objs[1], dict(azimuth=200, elevation=-5, theta=-10,
                                                    distance=6, px=70, py=50, **full))
    # n0002 (train): empty theta/distance/focal/viewport/px/py filled; an unrequested class
    objs = [make_object("bed", (11, 21, 51, 61), viewpoint(120, 20), 2, occluded=u8(1)),
            make_object("chair", (2, 2, 10, 10), viewpoint(10, 10, 0, 3, 5, 5, **full), 1)]
    write_record(annotations / "n0002.mat", "n0002", objs)
    _image(fx, "n0002", 2)
    _expect(fx, "n0002", 0, "train", objs[0],
            dict(azimuth=120, elevation=20, theta=0, distance=5, focal=1, viewport=2000, px=31,
                 py=41), fills=("theta", "distance", "focal", "viewport", "px", "py"))
    fx.other_class += 1
    # n0003 (train): coarse-only viewpoint (no azimuth/elevation fields); an empty viewpoint
    objs = [make_object("bed", (3, 4, 43, 34), coarse_viewpoint(45, 30), 1),
            make_object("aeroplane", (50, 10, 90, 50))]
    write_record(annotations / "n0003.mat", "n0003", objs)
    _image(fx, "n0003", 3)
    _expect(fx, "n0003", 0, "train", objs[0],
            dict(azimuth=45, elevation=30, theta=2, distance=4, focal=1, viewport=2000, px=23,
                 py=19), fills=("azimuth", "elevation", "focal", "viewport", "px", "py"))
    _drop(fx, "no_viewpoint")
    # n0004 (train): annotated and listed, but its image file is missing
    write_record(annotations / "n0004.mat", "n0004",
                 [make_object("car", (5, 5, 50, 50), viewpoint(10, 5, 0, 4, 20, 20, **full), 1)])
    fx.images_missing += 1

    # n0101 (val): three objects, one at distance 0 (no projection)
    objs = [make_object("aeroplane", (8, 10, 70, 50), viewpoint(90, 30, 15, 3, 41, 31, **full), 3,
                        difficult=u8(1)),
            make_object("bed", (20, 5, 90, 60), viewpoint(300, 15, 3, 7, 50, 30, **full), 1,
                        occluded=1.0),
            make_object("car", (2, 2, 30, 30), viewpoint(10, 10, 0, 0, 15, 15, **full), 2)]
    write_record(annotations / "n0101.mat", "n0101", objs)
    _image(fx, "n0101", 4)
    _expect(fx, "n0101", 0, "test", objs[0], dict(azimuth=90, elevation=30, theta=15, distance=3,
                                                   px=41, py=31, **full))
    _expect(fx, "n0101", 1, "test", objs[1], dict(azimuth=300, elevation=15, theta=3, distance=7,
                                                   px=50, py=30, **full))
    _drop(fx, "zero_distance")
    # n0102 (val): a negative azimuth (stored modulo 360), no cad_index, an empty azimuth field
    objs = [make_object("car", (10, 12, 80, 66), viewpoint(-30, 5, 1, 8, 45, 39, **full), 2),
            make_object("aeroplane", (1, 1, 30, 30), viewpoint(40, 5, 0, 5, 15, 15, **full)),
            make_object("aeroplane", (30, 20, 60, 50),
                        viewpoint(elevation=-10, theta=4, distance=5.5, px=45, py=35,
                                  coarse=(75, 0), **full), 1)]
    write_record(annotations / "n0102.mat", "n0102", objs)
    _image(fx, "n0102", 5)
    _expect(fx, "n0102", 0, "test", objs[0], dict(azimuth=330, elevation=5, theta=1, distance=8,
                                                   px=45, py=39, **full))
    _drop(fx, "no_cad_index")
    _expect(fx, "n0102", 2, "test", objs[2], dict(azimuth=75, elevation=-10, theta=4,
                                                   distance=5.5, px=45, py=35, **full),
            fills=("azimuth",))
    # n0103 (val): a single-object record (loadmat returns a bare struct)
    objs = [make_object("car", (6, 6, 60, 50), viewpoint(150, 25, -6, 4, 30, 25, **full), 1)]
    write_record(annotations / "n0103.mat", "n0103", objs)
    _image(fx, "n0103", 6)
    _expect(fx, "n0103", 0, "test", objs[0], dict(azimuth=150, elevation=25, theta=-6, distance=4,
                                                   px=30, py=25, **full))
    # n0104 (val): a MATLAB v7.3 (HDF5) file, two objects, one with empty fields
    objs = [make_object("aeroplane", (4, 8, 64, 58), viewpoint(250, 12, -3, 6, 30, 30, **full), 1,
                        truncated=1.0),
            make_object("bed", (40, 20, 80, 60), viewpoint(20, 40), 2)]
    write_mat73(annotations / "n0104.mat", {"record": record_as_mat73(objs, "n0104")})
    _image(fx, "n0104", 7)
    _expect(fx, "n0104", 0, "test", objs[0], dict(azimuth=250, elevation=12, theta=-3, distance=6,
                                                   px=30, py=30, **full))
    _expect(fx, "n0104", 1, "test", objs[1],
            dict(azimuth=20, elevation=40, theta=0, distance=5, focal=1, viewport=2000, px=60,
                 py=40), fills=("theta", "distance", "focal", "viewport", "px", "py"))
    # n0900: annotated but only in the (unannotated) test list
    write_record(annotations / "n0900.mat", "n0900",
                 [make_object("car", (5, 5, 50, 50), viewpoint(10, 5, 0, 4, 20, 20, **full), 1)])
    _image(fx, "n0900", 9)
    fx.images_not_in_split += 1

    sets = root / "Image_sets"
    sets.mkdir(parents=True)
    (sets / "train.txt").write_text("n0001\nn0002\nn0003\nn0004\n")
    (sets / "val.txt").write_text("n0101\nn0102\nn0103\nn0104\n")
    (sets / "test.txt").write_text("n0900\n")
    (sets / "classes.txt").write_text("\n".join(CATEGORIES) + "\n")
    return fx
