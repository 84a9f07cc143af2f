"""The Stage II regression targets, ``data/targets/<embedding>/``, written by ``embed_targets``.

``targets.npy`` (N_inst, dim) float32, row-aligned with the instance table: the Stage I embedding of
each object's ground-truth CAD model at its ground-truth rotation; ``shape_db.npy`` (n_shapes, dim)
float32: every CAD model in its canonical pose; ``meta.json``: ``embedding``, ``dim``,
``retrieval_slice`` (the part of a vector that retrieval compares), ``n_instances``, ``n_shapes``.
Read by ``train_regressor`` and by the report's embedding-space figure.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapepose.atomic import atomic_path
from shapepose.errors import DataError

META_KEYS = ("embedding", "dim", "retrieval_slice")


@dataclass(frozen=True)
class Targets:
    """One embedding's target vectors and shape database."""

    embedding: str                # disentangled | entangled
    vectors: np.ndarray           # (N_inst, dim) aligned with the instance table
    shape_db: np.ndarray          # (n_shapes, dim)
    retrieval_slice: tuple[int, int]

    @property
    def shape_slice(self) -> slice:
        """The part of a vector that retrieval compares (the retrieval slice)."""
        return slice(*self.retrieval_slice)

    @property
    def pose_slice(self) -> slice:
        """The part of a vector that the pose head reads (disentangled: the second half)."""
        dim = self.vectors.shape[1]
        return slice(dim // 2, dim) if self.embedding == "disentangled" else slice(0, dim)


def write_targets(directory: str | Path, embedding: str, vectors: np.ndarray, shape_db: np.ndarray,
                  retrieval_slice: tuple[int, int]) -> None:
    """Write the three files into ``directory``, atomically as a whole."""
    with atomic_path(directory, directory=True) as tmp:
        np.save(tmp / "targets.npy", np.asarray(vectors, np.float32))
        np.save(tmp / "shape_db.npy", np.asarray(shape_db, np.float32))
        (tmp / "meta.json").write_text(json.dumps(
            {"embedding": embedding, "dim": int(vectors.shape[1]),
             "retrieval_slice": list(retrieval_slice), "n_instances": int(len(vectors)),
             "n_shapes": int(len(shape_db))}, indent=2) + "\n")


def read_targets(directory: str | Path, n_instances: int, n_shapes: int | None = None) -> Targets:
    """Read ``directory`` and check it matches the instance table (``n_instances`` rows) and, when
    given, the CAD database (``n_shapes`` models); a mismatch is a DataError naming the file."""
    directory = Path(directory)
    meta_path = directory / "meta.json"
    if not meta_path.is_file():
        raise DataError(f"{meta_path}: missing (run embed_targets@{directory.name}; a variant's "
                        "embedding must be listed in embedding.kinds)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{meta_path}: not valid JSON ({exc})") from None
    missing = [key for key in META_KEYS if key not in meta]
    if missing:
        raise DataError(f"{meta_path}: field(s) {missing} missing; expected {list(META_KEYS)}")
    dim = meta["dim"]
    vectors, shape_db = np.load(directory / "targets.npy"), np.load(directory / "shape_db.npy")
    if vectors.shape != (n_instances, dim):
        raise DataError(f"{directory / 'targets.npy'}: expected shape ({n_instances}, {dim}) (one row "
                        f"per instance of instances.parquet), got {vectors.shape}; rerun embed_targets")
    if shape_db.ndim != 2 or shape_db.shape[1] != dim or (n_shapes is not None
                                                          and len(shape_db) != n_shapes):
        expected = n_shapes if n_shapes is not None else "n_shapes"
        raise DataError(f"{directory / 'shape_db.npy'}: expected shape ({expected}, {dim}), got "
                        f"{shape_db.shape}")
    start, end = meta["retrieval_slice"]
    return Targets(meta["embedding"], vectors.astype(np.float32), shape_db.astype(np.float32),
                   (int(start), int(end)))
