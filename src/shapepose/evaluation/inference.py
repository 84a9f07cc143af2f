"""Loading a trained regressor (the model directory ``train_regressor`` writes) for inference.

Used by the ``evaluate`` stage and by ``shapepose predict``; decoding itself is
:mod:`shapepose.decoding`, shared with validation during training.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from shapepose.checkpoint import load_checkpoint
from shapepose.decoding import Decoder
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.retrieval_metric import FILE as METRIC_FILE, METRICS, load_metric


@dataclass
class TrainedRegressor:
    """A regressor loaded from its model directory."""

    model: RegressionNet
    decoder: Decoder
    image_size: int
    variant: str
    cad_fingerprint: str
    n_shapes: int


def load_regressor(model_dir: str | Path, device: torch.device, index: str = "exact",
                   metric: str = "l2") -> TrainedRegressor:
    """Load ``model_dir/model.pt`` (+ ``bins.npy``, ``shape_db.npy``, ``meta.json``, and for the
    ``mahalanobis`` metric ``retrieval_metric.npz``); its shape database is searched through a
    retrieval index of kind ``index`` (:mod:`shapepose.retrieval_index`) under ``metric``
    (:mod:`shapepose.retrieval_metric`; a variant without an embedding has nothing to search)."""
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
    shape_db, whitening = None, None
    if (model_dir / "shape_db.npy").is_file():
        shape_db = torch.from_numpy(np.load(model_dir / "shape_db.npy"))
        whitening = load_metric(model_dir, metric)
    decoder = Decoder(
        rotation=RotationCodec(np.load(model_dir / "bins.npy"), meta["alpha"], meta["beta_deg"]),
        translation=TranslationCodec.from_dict(meta["translation"]),
        shape_db=shape_db,
        retrieval_slice=tuple(meta["retrieval_slice"]),
        index=index,
        whitening=whitening,
    ).to(device)
    return TrainedRegressor(model=model, decoder=decoder, image_size=int(meta["image_size"]),
                            variant=meta["variant"], cad_fingerprint=meta["cad_fingerprint"],
                            n_shapes=spec.n_shapes)


def other_searches(trained: TrainedRegressor, model_dir: str | Path, metric: str,
                   device: torch.device) -> dict[str, Decoder]:
    """``trained``'s shape database under every metric but ``metric`` that ``model_dir`` serves:
    L2 always, ``mahalanobis`` where ``train_regressor`` fitted it (none without an embedding)."""
    if trained.decoder.shape_db is None:
        return {}
    fitted = (Path(model_dir) / METRIC_FILE).is_file()
    searches = {}
    for name in METRICS:
        if name != metric and (name == "l2" or fitted):
            whitening = load_metric(Path(model_dir), name)
            searches[name] = trained.decoder.under(None if whitening is None else whitening.to(device))
    return searches
