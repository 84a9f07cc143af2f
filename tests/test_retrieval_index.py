"""The retrieval function: exact search, faiss's flat index (identical Top-1) and its approximate
indices (recall@1 >= 0.99 on a seeded clustered set), the ``auto`` switch, and bad kinds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapepose import config
from shapepose.retrieval_index import (AUTO_EXACT_MAX, INDEX_KINDS, build_index, nearest_shapes,
                                       resolve_kind)


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _clustered(n: int = 4000, d: int = 32, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A database of ``n`` vectors around 200 centres, and 256 queries near database rows (as
    predicted embeddings lie near their model's vector)."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((200, d))
    db = centres[rng.integers(0, 200, n)] + 0.5 * rng.standard_normal((n, d))
    queries = db[rng.integers(0, n, 256)] + 0.2 * rng.standard_normal((256, d))
    return torch.tensor(db, dtype=torch.float32), torch.tensor(queries, dtype=torch.float32)


def test_flat_index_returns_the_exact_neighbours_and_distances() -> None:
    generator = torch.Generator().manual_seed(0)
    db, queries = torch.randn(3000, 64, generator=generator), torch.randn(200, 64, generator=generator)
    exact_idx, exact_dist = nearest_shapes(queries, build_index(db, "exact"), 5)
    flat_idx, flat_dist = nearest_shapes(queries, build_index(db, "flat"), 5)
    assert torch.equal(flat_idx[:, 0], exact_idx[:, 0])
    assert torch.allclose(flat_dist, exact_dist, atol=1e-3)
    assert torch.equal(nearest_shapes(queries, db, 5)[0], exact_idx)   # a bare tensor: exact


@pytest.mark.parametrize("kind", ["ivf", "hnsw"])
def test_approximate_indices_recall_the_exact_neighbour(kind: str) -> None:
    db, queries = _clustered()
    exact = nearest_shapes(queries, build_index(db, "exact"), 1)[0][:, 0]
    index = build_index(db, kind)
    assert index.kind == kind and index.faiss_index is not None
    found = nearest_shapes(queries, index, 1)[0][:, 0]
    assert float((found == exact).float().mean()) >= 0.99


def test_auto_is_exact_for_small_databases_and_hnsw_beyond_the_measured_size() -> None:
    assert resolve_kind("auto", 79) == "exact"
    assert resolve_kind("auto", AUTO_EXACT_MAX) == "exact"
    assert resolve_kind("auto", AUTO_EXACT_MAX + 1) == "hnsw"
    assert resolve_kind("flat", 79) == "flat"
    assert build_index(torch.zeros(79, 8)).kind == "exact"


def test_bad_kinds_and_databases_are_errors() -> None:
    with pytest.raises(ValueError, match="retrieval index must be one of"):
        build_index(torch.zeros(4, 2), "annoy")
    with pytest.raises(ValueError, match=r"non-empty \(M, d\)"):
        build_index(torch.zeros(0, 2), "exact")
    assert INDEX_KINDS == config.INDEX_KINDS


def test_k_larger_than_the_database_is_clipped() -> None:
    idx, dist = nearest_shapes(torch.zeros(2, 3), build_index(torch.eye(3), "flat"), 5)
    assert idx.shape == (2, 3) and dist.shape == (2, 3)
