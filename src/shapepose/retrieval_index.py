"""Nearest-neighbour search over the shape database: the one retrieval function of the project.

``exact`` is brute force in torch (the L2 distance to every database vector, then the k smallest):
the default below ``AUTO_EXACT_MAX`` models and for PASCAL3D+'s 79. ``flat`` is the same exact search
through faiss (``IndexFlatL2``); ``ivf`` (``IndexIVFFlat``: k-means cells, ``nprobe`` of them scanned)
and ``hnsw`` (``IndexHNSWFlat``: a navigable small-world graph) are faiss's approximate indices for
large databases. ``auto`` is ``exact`` up to ``AUTO_EXACT_MAX`` vectors and ``hnsw`` above.

Why those sizes (``python benchmarks/bench_retrieval.py``: 100k 512-d clustered vectors, 1,024
queries in batches of 64, two threads on this 2-core machine while other work loaded it): brute
force costs 0.05 ms per query at 1k vectors, 0.31 ms at 5k, 1.2 ms at 20k, 3.7 ms at 50k and 9.6 ms
at 100k, linear in the database size, so it meets the 1 ms/query target up to about 16k vectors: ``AUTO_EXACT_MAX`` is
15,000. At 100k, faiss's flat search took 6.6 ms (the same Top-1 as brute force), IVF 2.5 ms
(recall@1 1.000, but 63 s to train and build) and HNSW 0.31 ms (recall@1 0.999, 42 s to build), so
``auto`` picks HNSW above the threshold. Approximate indices are built once per
:class:`ShapeIndex`; with several threads faiss may build a slightly different HNSW graph from run
to run (exact and flat search are deterministic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

INDEX_KINDS = ("exact", "flat", "ivf", "hnsw", "auto")   # config.py validates retrieval.index against it
TOP_K = 5
AUTO_EXACT_MAX = 15_000       # auto: exact search up to this many vectors, hnsw above
HNSW_NEIGHBOURS = 32          # graph degree M
HNSW_EF_CONSTRUCTION = 40
HNSW_EF_SEARCH = 64           # recall@1 >= 0.99 at 100k vectors (bench_retrieval.py)
IVF_CELLS_PER_SQRT = 4        # nlist = 4 sqrt(M) k-means cells
IVF_PROBE = 16                # cells scanned per query
IVF_TRAIN_PER_CELL = 40       # k-means training points per cell (faiss's advice: 30 to 256)
SEED = 1234                   # k-means initialisation of the IVF cells


def resolve_kind(kind: str, size: int) -> str:
    """The index ``kind`` builds for a database of ``size`` vectors (``auto`` resolved)."""
    if kind not in INDEX_KINDS:
        raise ValueError(f"retrieval index must be one of {INDEX_KINDS}, got {kind!r}")
    if kind == "auto":
        return "exact" if size <= AUTO_EXACT_MAX else "hnsw"
    return kind


@dataclass
class ShapeIndex:
    """A searchable shape database: ``kind`` (resolved), the vectors ``(M, d)`` (float32) and, for
    the faiss kinds, the faiss index built over them."""

    kind: str
    database: torch.Tensor
    faiss_index: Any = None

    def __len__(self) -> int:
        return int(self.database.shape[0])

    def to(self, device: torch.device) -> "ShapeIndex":
        """The same index with its vectors on ``device`` (a faiss index stays on the CPU)."""
        return ShapeIndex(self.kind, self.database.to(device), self.faiss_index)


def _faiss_index(kind: str, vectors: np.ndarray) -> Any:
    import faiss

    faiss.omp_set_num_threads(torch.get_num_threads())
    m, d = vectors.shape
    if kind == "flat":
        index = faiss.IndexFlatL2(d)
    elif kind == "hnsw":
        index = faiss.IndexHNSWFlat(d, HNSW_NEIGHBOURS)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.hnsw.efSearch = HNSW_EF_SEARCH
    else:
        cells = max(1, min(m // IVF_TRAIN_PER_CELL, int(round(IVF_CELLS_PER_SQRT * math.sqrt(m)))))
        index = faiss.IndexIVFFlat(faiss.IndexFlatL2(d), d, cells)
        index.cp.seed = SEED
        sample = np.random.default_rng(SEED).permutation(m)[: cells * IVF_TRAIN_PER_CELL]
        index.train(vectors[np.sort(sample)])
        index.nprobe = min(IVF_PROBE, cells)
    index.add(vectors)
    return index


def build_index(database: torch.Tensor | np.ndarray, kind: str = "auto") -> ShapeIndex:
    """An index of the rows of ``database`` ``(M, d)``; faiss uses as many threads as torch."""
    vectors = torch.as_tensor(database).float()
    if vectors.ndim != 2 or len(vectors) == 0:
        raise ValueError(f"shape database must be a non-empty (M, d) array, got {tuple(vectors.shape)}")
    resolved = resolve_kind(kind, len(vectors))
    if resolved == "exact":
        return ShapeIndex(resolved, vectors)
    host = np.ascontiguousarray(vectors.detach().cpu().numpy(), dtype=np.float32)
    return ShapeIndex(resolved, vectors, _faiss_index(resolved, host))


def nearest_shapes(query: torch.Tensor, index: ShapeIndex | torch.Tensor, k: int = TOP_K
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest database rows of each query by L2 distance (the paper's retrieval: the
    nearest canonical-pose shape embedding over the whole database).

    ``query`` (B,d); ``index`` a :class:`ShapeIndex` or a database tensor (M,d), searched exactly
    -> indices (B,k) int64 and distances (B,k) float32 on the query's device, nearest first.
    Approximate indices may miss a true neighbour; a slot they cannot fill holds index -1.
    """
    if not isinstance(index, ShapeIndex):
        index = ShapeIndex("exact", index)
    k = min(k, len(index))
    if index.faiss_index is None:
        dist = torch.cdist(query.float(), index.database.float())
        d, idx = torch.topk(dist, k, dim=1, largest=False)
        return idx, d
    host = np.ascontiguousarray(query.detach().float().cpu().numpy())
    square, idx = index.faiss_index.search(host, k)
    d = torch.from_numpy(np.sqrt(np.maximum(square, 0.0))).to(query.device)
    return torch.from_numpy(idx).to(query.device), d
