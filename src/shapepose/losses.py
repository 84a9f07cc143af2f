"""The training losses of both networks (paper §3.1, §3.2).

L = L_embed + L_cls + L_bin_r + L_delta_r + L_bin_t + L_delta_t, where the shape term L_cls is the
cross-entropy of a classifier over the CAD models or, for large databases, a triplet ranking loss on
the shape vector (paper §3.1, after FaceNet) with hard negatives. Every loss is computed in fp32 with
autocast disabled, whatever precision the network ran in: its inputs are cast with ``.float()``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import torch
import torch.nn.functional as F

from shapepose.geometry.rotations import geodesic_torch, sixd_to_matrix

# Huber threshold of the translation residual loss. Residual targets lie in [0, 1] (fraction of a
# cube), so with delta = 1 (PyTorch's default) the loss is 0.5 * error^2 for every prediction inside
# the cube and grows linearly only for gross errors beyond a whole cube.
HUBER_DELTA = 1.0

F_ = TypeVar("F_", bound=Callable[..., object])


def _fp32(fn: F_) -> F_:
    """Run ``fn`` with autocast disabled on CPU and CUDA, so that its ops stay in fp32."""
    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> object:
        with torch.autocast("cpu", enabled=False), torch.autocast("cuda", enabled=False):
            return fn(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


BCE_REDUCTIONS = ("mean", "sum")


@_fp32
def rotation_bin_loss(logits: torch.Tensor, labels: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Binary cross-entropy of the bin logits ``(B, N)`` against soft labels ``(B, N)``, mean over
    B; over the N bins the mean (``reduction="mean"``, paper Eq. 2's 1/N) or the sum (``"sum"``:
    every bin's classifier weighs the same whatever N, so the term does not shrink next to the
    other losses as N grows)."""
    if reduction not in BCE_REDUCTIONS:
        raise ValueError(f"reduction must be one of {BCE_REDUCTIONS}, got {reduction!r}")
    loss = F.binary_cross_entropy_with_logits(logits.float(), labels.float())
    return loss * logits.shape[1] if reduction == "sum" else loss


@_fp32
def rotation_delta_loss(sixd: torch.Tensor, deltas: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean geodesic distance (radians) between the predicted 6D deltas ``(B, N, 6)`` and the delta
    targets ``(B, N, 3, 3)`` over the entries with label > 0 (paper Eq. 6). Only those entries'
    6D are orthonormalised, which keeps memory flat at large N."""
    active = labels > 0
    if not bool(active.any()):
        return sixd.float().sum() * 0.0
    predicted = sixd_to_matrix(sixd[active].float())
    return geodesic_torch(predicted, deltas[active].float()).mean()


@_fp32
def translation_losses(logits: torch.Tensor, residual_pred: torch.Tensor, index: torch.Tensor,
                       residual_gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation bin and delta losses: cross-entropy of the cube logits ``(B, K)`` against the
    cube index ``(B,)``, and the Huber loss (``HUBER_DELTA``) of the ground-truth cube's predicted
    residual (taken from ``(B, K, 3)``) against ``residual_gt`` ``(B, 3)``, mean over B and 3."""
    bin_loss = F.cross_entropy(logits.float(), index)
    rows = torch.arange(len(index), device=index.device)
    delta_loss = F.huber_loss(residual_pred[rows, index].float(), residual_gt.float(), delta=HUBER_DELTA)
    return bin_loss, delta_loss


@_fp32
def embedding_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 distance of the predicted embedding to the cached target embedding, mean over all entries."""
    return F.l1_loss(pred.float(), target.float())


@_fp32
def shape_loss(logits: torch.Tensor, shape_id: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the shape classifier's logits ``(B, S)`` against the CAD model id ``(B,)``."""
    return F.cross_entropy(logits.float(), shape_id)


def pairwise_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(A, B)`` between the rows of ``a`` ``(A, d)`` and ``b`` ``(B, d)``,
    with a gradient that stays finite where two rows coincide (the square is clamped above 0)."""
    square = (a * a).sum(1, keepdim=True) + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return square.clamp_min(1e-12).sqrt()


def hardest_negatives(distances: torch.Tensor, query_ids: torch.Tensor,
                      candidate_ids: torch.Tensor) -> torch.Tensor:
    """For each query (row of ``distances`` ``(Q, C)``), the column of the nearest candidate of
    another model (``candidate_ids != query_ids``); a query with none gets column 0 and infinite
    distance in :func:`batch_triplet_loss`."""
    same = query_ids[:, None] == candidate_ids[None, :]
    return distances.masked_fill(same, float("inf")).argmin(dim=1)


def _hinge(positive: torch.Tensor, negative: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean over the anchors of max(0, d(a, p) - d(a, n) + margin)."""
    return F.relu(positive - negative + margin).mean()


@_fp32
def batch_triplet_loss(vectors: torch.Tensor, ids: torch.Tensor, margin: float) -> torch.Tensor:
    """Triplet ranking loss within a batch (Stage I): every vector ``(B, d)`` is an anchor, its
    positive the farthest other vector of the same model, its negative the nearest vector of another
    model ("batch hard", Hermans et al. 2017). Anchors without a positive in the batch are left out
    (the loss is 0 when none has one). L2 distances, as retrieval compares them."""
    v = vectors.float()
    dist = pairwise_distances(v, v)
    rows = torch.arange(len(ids), device=ids.device)
    same = ids[:, None] == ids[None, :]
    positive_mask = same & (rows[:, None] != rows[None, :])
    has_positive = positive_mask.any(dim=1)
    if not bool(has_positive.any()):
        return v.sum() * 0.0
    positive = dist.masked_fill(~positive_mask, float("-inf")).amax(dim=1)
    negative = dist[rows, hardest_negatives(dist, ids, ids)].masked_fill(same.all(dim=1), float("inf"))
    return _hinge(positive[has_positive], negative[has_positive], margin)


@_fp32
def database_triplet_loss(pred: torch.Tensor, database: torch.Tensor, shape_id: torch.Tensor,
                          margin: float) -> torch.Tensor:
    """Triplet ranking loss against the shape database (Stage II): the predicted shape vector
    ``(B, d)`` is the anchor, its model's database vector (``database`` ``(M, d)``, fixed) the
    positive, the nearest database vector of another model the negative. Ranking against the whole
    database, not the batch, is what retrieval does: a test object is missed exactly when another
    model's vector is nearer than its own."""
    dist = pairwise_distances(pred.float(), database.float())
    rows = torch.arange(len(shape_id), device=shape_id.device)
    models = torch.arange(len(database), device=shape_id.device)
    negative = hardest_negatives(dist, shape_id, models)
    return _hinge(dist[rows, shape_id], dist[rows, negative], margin)
