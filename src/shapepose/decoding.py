"""Turning regression-network outputs into predictions: rotation and translation (bin and delta)
and shape retrieval.

Used by validation during training, by the ``evaluate`` stage and by ``shapepose predict``, so that
all three decode exactly the same way. It sits below both ``train`` and ``evaluation``: an edit here
is an edit to what every regressor is validated and evaluated with.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from shapepose.geometry.bins import RotationCodec, TranslationCodec

TOP_K = 5


def nearest_shapes(query: torch.Tensor, database: torch.Tensor, k: int = TOP_K
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest database rows of each query by L2 distance (the paper's retrieval: the
    nearest canonical-pose shape embedding over the whole database).

    ``query`` (B,d), ``database`` (M,d) -> indices (B,k) and distances (B,k), nearest first.
    """
    dist = torch.cdist(query.float(), database.float())
    k = min(k, database.shape[0])
    d, idx = torch.topk(dist, k, dim=1, largest=False)
    return idx, d


@dataclass
class Decoder:
    """What decoding needs besides the network: codecs and the shape database."""

    rotation: RotationCodec
    translation: TranslationCodec
    shape_db: torch.Tensor | None        # (M, dim) canonical-pose embeddings, None for `none`
    retrieval_slice: tuple[int, int]

    def to(self, device: torch.device) -> "Decoder":
        """Move the codecs and the database to ``device`` (in place); returns self."""
        self.rotation = self.rotation.to(device)
        self.translation = self.translation.to(device)
        if self.shape_db is not None:
            self.shape_db = self.shape_db.to(device)
        return self


@torch.no_grad()
def decode(out: dict[str, torch.Tensor], decoder: Decoder) -> dict[str, torch.Tensor]:
    """Rotation (bin with the highest score, its delta applied), translation, and the retrieved shape
    by the classifier and, when the variant has an embedding, by the nearest shape embedding."""
    R, bin_idx, bin_score = decoder.rotation.decode(out["bin_logits"].float(), out["sixd"].float())
    t = decoder.translation.decode(out["t_logits"].float(), out["t_residual"].float())
    probs = torch.softmax(out["shape_logits"].float(), dim=1)
    cls_scores, cls_idx = torch.topk(probs, min(TOP_K, probs.shape[1]), dim=1)
    result = {"rotation": R, "bin_index": bin_idx, "bin_score": bin_score, "translation": t,
              "classifier_top": cls_idx, "classifier_scores": cls_scores}
    if decoder.shape_db is not None:
        a, b = decoder.retrieval_slice
        idx, dist = nearest_shapes(out["embedding"].float()[:, a:b], decoder.shape_db[:, a:b], TOP_K)
        result["embedding_top"] = idx
        result["embedding_dist"] = dist
        result["shape"] = idx[:, 0]
    else:
        result["shape"] = cls_idx[:, 0]
    return result
