"""Turning regression-network outputs into predictions: rotation and translation (bin and delta)
and shape retrieval (by the classifier, when the network has one, and by the nearest shape
embedding through :mod:`shapepose.retrieval_index`, under the metric of
:mod:`shapepose.retrieval_metric`).

Used by validation during training, by the ``evaluate`` stage and by ``shapepose predict``, so that
all three decode exactly the same way. It sits below both ``train`` and ``evaluation``: an edit here
is an edit to what every regressor is validated and evaluated with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.retrieval_index import TOP_K, ShapeIndex, build_index, nearest_shapes
from shapepose.retrieval_metric import ResidualWhitening


@dataclass
class Decoder:
    """What decoding needs besides the network: codecs, the shape database and how to search it
    (``index``: a kind of :mod:`shapepose.retrieval_index`, built once over the retrieval slice;
    ``whitening``: the Mahalanobis metric, applied to the database and every query, None for L2)."""

    rotation: RotationCodec
    translation: TranslationCodec
    shape_db: torch.Tensor | None        # (M, dim) canonical-pose embeddings, None for `none`
    retrieval_slice: tuple[int, int]
    index: str = "exact"
    whitening: ResidualWhitening | None = None
    shape_index: ShapeIndex | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.shape_db is not None:
            a, b = self.retrieval_slice
            database = self.shape_db[:, a:b]
            if self.whitening is not None:
                database = self.whitening.database(database)
            self.shape_index = build_index(database, self.index)

    def under(self, whitening: ResidualWhitening | None) -> "Decoder":
        """The same codecs, database and index kind, searched under ``whitening`` (None: L2)."""
        return Decoder(self.rotation, self.translation, self.shape_db, self.retrieval_slice,
                       self.index, whitening)

    def to(self, device: torch.device) -> "Decoder":
        """Move the codecs and the database to ``device`` (in place); returns self."""
        self.rotation = self.rotation.to(device)
        self.translation = self.translation.to(device)
        if self.shape_db is not None and self.shape_index is not None:
            self.shape_db = self.shape_db.to(device)
            self.shape_index = self.shape_index.to(device)
        if self.whitening is not None:
            self.whitening = self.whitening.to(device)
        return self


@torch.no_grad()
def decode(out: dict[str, torch.Tensor], decoder: Decoder) -> dict[str, torch.Tensor]:
    """Rotation (bin with the highest score, its delta applied), translation, and the retrieved shape
    by the classifier (when the network has one: ``classifier_top``) and, when the variant has an
    embedding, by the nearest shape embedding (``embedding_top``, the primary ``shape`` then)."""
    R, bin_idx, bin_score = decoder.rotation.decode(out["bin_logits"].float(), out["sixd"].float())
    t = decoder.translation.decode(out["t_logits"].float(), out["t_residual"].float())
    result = {"rotation": R, "bin_index": bin_idx, "bin_score": bin_score, "translation": t}
    if "shape_logits" in out:
        probs = torch.softmax(out["shape_logits"].float(), dim=1)
        cls_scores, cls_idx = torch.topk(probs, min(TOP_K, probs.shape[1]), dim=1)
        result.update(classifier_top=cls_idx, classifier_scores=cls_scores, shape=cls_idx[:, 0])
    if decoder.shape_index is not None:
        a, b = decoder.retrieval_slice
        query = out["embedding"].float()[:, a:b]
        if decoder.whitening is not None:
            query = decoder.whitening.queries(query)
        idx, dist = nearest_shapes(query, decoder.shape_index, TOP_K)
        result.update(embedding_top=idx, embedding_dist=dist, shape=idx[:, 0])
    if "shape" not in result:
        raise ValueError("decode: the network has no shape classifier and the decoder no shape "
                         "database: nothing to retrieve with")
    return result
