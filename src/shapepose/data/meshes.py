"""CAD models and the normalised CAD store written by the ``prepare`` stage.

The store (``data/prepared/cad/``) holds one OFF file per model, named
``{shape_id:03d}_{category}_{cad_index + 1:02d}.off``, and ``models.json`` listing ``shape_id``,
``category``, ``cad_index``, ``file``, ``n_vertices`` and ``n_faces``. "Normalised" means: exactly
the PASCAL3D+ model frame (z up, front towards -y, origin = the point the pose refers to; nothing is
re-centred or rescaled), 0-based triangle faces, float64 vertices. Later stages read it with
:func:`read_cad_models` only.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from trimesh.exchange.off import export_off

from shapepose.data.matfile import field_of, numbers
from shapepose.errors import DataError

INDEX_FILE = "models.json"
INDEX_KEYS = ("shape_id", "category", "cad_index", "file", "n_vertices", "n_faces")
# Fixed decimals in the OFF text: 17 keep every float64 of a CAD model (|x| < 10) to < 1e-17.
OFF_DIGITS = 17


@dataclass
class CadModel:
    """One CAD model: its global ``shape_id`` (category order, then ``cad_index``), its category,
    its 0-based index in the category's CAD list and the mesh in the PASCAL3D+ model frame."""

    shape_id: int
    category: str
    cad_index: int
    mesh: trimesh.Trimesh


def store_file_name(model: CadModel) -> str:
    """The store's file name of a model, e.g. ``012_car_03.off``."""
    return f"{model.shape_id:03d}_{model.category}_{model.cad_index + 1:02d}.off"


def make_mesh(vertices: np.ndarray, faces: np.ndarray, source: str,
              base: int = 0) -> trimesh.Trimesh:
    """A mesh from raw arrays, unprocessed so that vertices keep their order and values.

    ``faces`` index the vertices from ``base`` (0 in OFF files, 1 in MATLAB files); ``source`` names
    the file in the error for non-finite vertices or face indices outside the vertex list."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.float64).reshape(-1, 3) - base
    if vertices.size == 0 or faces.size == 0:
        raise DataError(f"{source}: expected a mesh with vertices and faces, got "
                        f"{len(vertices)} vertices and {len(faces)} faces")
    if not np.isfinite(vertices).all():
        raise DataError(f"{source}: field 'vertices' must be finite numbers")
    if not np.all(np.mod(faces, 1) == 0) or faces.min() < 0 or faces.max() >= len(vertices):
        raise DataError(f"{source}: field 'faces' must hold integer vertex indices in "
                        f"{base}..{len(vertices) - 1 + base} ({base}-based, {len(vertices)} "
                        f"vertices), got range {faces.min() + base:g}..{faces.max() + base:g}")
    return trimesh.Trimesh(vertices=vertices, faces=faces.astype(np.int64), process=False)


def load_off(path: Path) -> trimesh.Trimesh:
    """Read an OFF mesh exactly as stored (no merging, no reordering)."""
    try:
        loaded = trimesh.load(path, file_type="off", process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for malformed text; name the file once
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "face index" in reason:  # trimesh checks the face indices itself
            raise DataError(f"{path}: field 'faces' must hold vertex indices in 0..n_vertices - 1 "
                            f"(0-based): {reason}") from None
        raise DataError(f"{path}: not a readable OFF mesh ({type(exc).__name__}: {reason})") from None
    return make_mesh(loaded.vertices, loaded.faces, str(path))


def numbered_off_files(folder: Path) -> list[Path] | None:
    """The ``NN.off`` files of a category's CAD folder in index order, checked to be numbered
    01..M (other ``.off`` files, such as ObjectNet3D's keypoint files ``NN_<name>.off``, are not
    models); None when the folder is absent or holds none."""
    if not folder.is_dir():
        return None
    files = sorted((p for p in folder.glob("*.off") if re.fullmatch(r"\d+\.off", p.name)),
                   key=lambda p: (int(p.stem), p.name))   # 99.off before 100.off
    expected = [f"{i:02d}.off" for i in range(1, len(files) + 1)]
    if [p.name for p in files] != expected:
        raise DataError(f"{folder}: expected CAD files {expected[:3]}... numbered 01..{len(files):02d}, "
                        f"got {[p.name for p in files]}")
    return files or None


def mesh_from_struct(struct: Any, where: str) -> trimesh.Trimesh:
    """The mesh of a MATLAB CAD struct: ``vertices`` (Nv x 3) and ``faces`` (Nf x 3, 1-based)."""
    vertices, faces = field_of(struct, "vertices"), field_of(struct, "faces")
    if vertices is None or faces is None:
        raise DataError(f"{where}: fields 'vertices' and 'faces' must be non-empty")
    return make_mesh(numbers(vertices, f"{where}.vertices"), numbers(faces, f"{where}.faces"), where,
                     base=1)


def write_cad_models(models: list[CadModel], out_dir: str | Path) -> None:
    """Write the store into ``out_dir`` (created if needed; the caller makes it atomic)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    index = []
    for model in sorted(models, key=lambda m: m.shape_id):
        name = store_file_name(model)
        (out_dir / name).write_text(export_off(model.mesh, digits=OFF_DIGITS))
        index.append({"shape_id": int(model.shape_id), "category": model.category,
                      "cad_index": int(model.cad_index), "file": name,
                      "n_vertices": int(len(model.mesh.vertices)),
                      "n_faces": int(len(model.mesh.faces))})
    (out_dir / INDEX_FILE).write_text(json.dumps(index, indent=2) + "\n")


def read_cad_models(directory: str | Path) -> list[CadModel]:
    """Read the store written by :func:`write_cad_models`, in ``shape_id`` order, checking that
    the index is complete (shape ids 0..n-1) and that each mesh matches its listed sizes."""
    directory = Path(directory)
    index_path = directory / INDEX_FILE
    if not index_path.is_file():
        raise DataError(f"{index_path}: missing (run the `prepare` stage first)")
    try:
        index = json.loads(index_path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{index_path}: not valid JSON ({exc})") from None
    if not isinstance(index, list):
        raise DataError(f"{index_path}: expected a JSON list of models, got {type(index).__name__}")
    models = []
    for position, entry in enumerate(index):
        missing = [k for k in INDEX_KEYS if not isinstance(entry, dict) or k not in entry]
        if missing:
            raise DataError(f"{index_path}: entry {position} lacks field(s) {missing}")
        if entry["shape_id"] != position:
            raise DataError(f"{index_path}: entry {position} field 'shape_id' must be {position} "
                            f"(consecutive, sorted), got {entry['shape_id']!r}")
        path = directory / entry["file"]
        if not path.is_file():
            raise DataError(f"{path}: missing (listed in {index_path})")
        mesh = load_off(path)
        if (len(mesh.vertices), len(mesh.faces)) != (entry["n_vertices"], entry["n_faces"]):
            raise DataError(f"{path}: expected {entry['n_vertices']} vertices and "
                            f"{entry['n_faces']} faces as listed in {index_path}, got "
                            f"{len(mesh.vertices)} and {len(mesh.faces)}")
        models.append(CadModel(shape_id=position, category=str(entry["category"]),
                               cad_index=int(entry["cad_index"]), mesh=mesh))
    return models
