"""Shape retrieval through the retrieval index: brute force against faiss's flat, IVF and HNSW
indices, side by side on this machine (``shapepose.retrieval_index``).

For a database of ``--size`` ``--dim``-d vectors and ``--queries`` queries in batches of ``--batch``:
the build time, the search time per query, and how often each index's nearest neighbour is the
exact one (Top-1 agreement: must be 1 for flat; recall@1 for the approximate ones). Then the
brute-force cost against the database size, which places ``AUTO_EXACT_MAX``.

Data (``--data``): ``clustered`` (default) stands in for shape embeddings: vectors around
``size / 50`` centres (fine-grained models of a sub-type), queries near database rows (a predicted
embedding near its model's vector); ``gaussian`` is i.i.d. noise, the worst case of every
approximate index (no neighbour is much nearer than the others).

Run: ``python benchmarks/bench_retrieval.py [--size 100000] [--threads 2] [--data clustered]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from shapepose.retrieval_index import INDEX_KINDS, ShapeIndex, build_index, nearest_shapes


def make_data(size: int, dim: int, queries: int, kind: str, seed: int = 0
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """The database ``(size, dim)`` and the queries ``(queries, dim)``, float32."""
    rng = np.random.default_rng(seed)
    if kind == "gaussian":
        db, q = rng.standard_normal((size, dim)), rng.standard_normal((queries, dim))
    else:
        centres = rng.standard_normal((max(8, size // 50), dim))
        db = centres[rng.integers(0, len(centres), size)] + 0.5 * rng.standard_normal((size, dim))
        q = db[rng.integers(0, size, queries)] + 0.3 * rng.standard_normal((queries, dim))
    return torch.tensor(db, dtype=torch.float32), torch.tensor(q, dtype=torch.float32)


def search_all(index: ShapeIndex, queries: torch.Tensor, batch: int) -> tuple[float, torch.Tensor]:
    """Milliseconds per query (best of 2, after a warm-up batch) and the top-5 indices."""
    nearest_shapes(queries[:batch], index, 5)
    best, found = float("inf"), None
    for _ in range(2):
        tic = time.perf_counter()
        found = torch.cat([nearest_shapes(queries[s:s + batch], index, 5)[0]
                           for s in range(0, len(queries), batch)])
        best = min(best, time.perf_counter() - tic)
    return best / len(queries) * 1e3, found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=100_000)
    parser.add_argument("--dim", type=int, default=512)
    parser.add_argument("--queries", type=int, default=1024)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--data", choices=("clustered", "gaussian"), default="clustered")
    parser.add_argument("--sizes", type=int, nargs="*", default=[1_000, 5_000, 20_000, 50_000],
                        help="database sizes of the brute-force scan (empty: skip it)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)      # build_index gives faiss as many threads as torch
    db, queries = make_data(args.size, args.dim, args.queries, args.data)
    print(f"{args.size} x {args.dim}-d vectors ({args.data}), {args.queries} queries in batches of "
          f"{args.batch}, {args.threads} thread(s)")
    print(f"  {'index':6} {'build (s)':>10} {'ms/query':>9} {'x exact':>8} {'top-1 = exact':>14}")
    exact_ms, exact = None, None
    for kind in [k for k in INDEX_KINDS if k != "auto"]:
        tic = time.perf_counter()
        index = build_index(db, kind)
        build = time.perf_counter() - tic
        ms, found = search_all(index, queries, args.batch)
        if exact is None:
            exact_ms, exact = ms, found
        agree = (found[:, 0] == exact[:, 0]).float().mean().item()
        print(f"  {kind:6} {build:10.2f} {ms:9.3f} {ms / exact_ms:8.2f} {agree:14.4f}")
    if args.sizes:
        print("brute force (exact) against the database size:")
        for size in args.sizes:
            small, q = make_data(size, args.dim, args.queries, args.data)
            ms, _ = search_all(build_index(small, "exact"), q, args.batch)
            print(f"  {size:>7} vectors: {ms:7.3f} ms/query")


if __name__ == "__main__":
    main()
