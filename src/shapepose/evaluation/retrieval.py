"""Shape retrieval: the nearest canonical-pose shape embedding (L2) over the whole database."""

from __future__ import annotations

import torch


def nearest_shapes(query: torch.Tensor, database: torch.Tensor, k: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest database rows of each query by L2 distance.

    ``query`` (B,d), ``database`` (M,d) -> indices (B,k) and distances (B,k), nearest first.
    """
    dist = torch.cdist(query.float(), database.float())
    k = min(k, database.shape[0])
    d, idx = torch.topk(dist, k, dim=1, largest=False)
    return idx, d
