"""Turning regression-network outputs into predictions, and loading a trained regressor.

Used by validation during training, by the ``evaluate`` stage and by ``shapepose predict``, so that
all three decode exactly the same way.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from shapepose.evaluation.retrieval import nearest_shapes
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.train.checkpoint import load_checkpoint

TOP_K = 5


@dataclass
class Decoder:
    """What decoding needs besides the network: codecs and the shape database."""

    rotation: RotationCodec
    translation: TranslationCodec
    shape_db: torch.Tensor | None        # (M, dim) canonical-pose embeddings, None for `none`
    retrieval_slice: tuple[int, int]

    def to(self, device: torch.device) -> "Decoder":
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


@dataclass
class TrainedRegressor:
    """A regressor loaded from its model directory."""

    model: RegressionNet
    decoder: Decoder
    image_size: int
    variant: str
    cad_fingerprint: str
    n_shapes: int


def load_regressor(model_dir: str | Path, device: torch.device) -> TrainedRegressor:
    """Load ``model_dir/model.pt`` (+ ``bins.npy``, ``shape_db.npy``, ``meta.json``)."""
    model_dir = Path(model_dir)
    meta_path = model_dir / "meta.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{model_dir}: not a trained regressor (no meta.json); run "
                                "`dvc repro` or pass --model pointing at models/regressor/<variant>")
    meta = json.loads(meta_path.read_text())
    spec = RegressorSpec(**meta["spec"])
    model = RegressionNet(spec)
    load_checkpoint(model_dir / "model.pt", model)
    model.eval().to(device)
    shape_db = None
    if (model_dir / "shape_db.npy").is_file():
        shape_db = torch.from_numpy(np.load(model_dir / "shape_db.npy"))
    decoder = Decoder(
        rotation=RotationCodec(np.load(model_dir / "bins.npy"), meta["alpha"], meta["beta_deg"]),
        translation=TranslationCodec.from_dict(meta["translation"]),
        shape_db=shape_db,
        retrieval_slice=tuple(meta["retrieval_slice"]),
    ).to(device)
    return TrainedRegressor(model=model, decoder=decoder, image_size=int(meta["image_size"]),
                            variant=meta["variant"], cad_fingerprint=meta["cad_fingerprint"],
                            n_shapes=spec.n_shapes)
