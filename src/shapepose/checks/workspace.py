"""What the checks share: the committed workspace they read (params, device, prepared data, the
training and validation rows of Stage II), the committed variants with an embedding, their
predictions without augmentation and the exact searches of their shape database."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from shapepose.config import Config, load_params
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.data.targets import Targets, read_targets
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.models.regression import RegressionNet
from shapepose.retrieval_index import nearest_shapes
from shapepose.retrieval_metric import ResidualWhitening
from shapepose.runtime import autocast, resolve_dtype, select_device, set_threads
from shapepose.train.batches import ImageMaker, split_train_val

MODELS = Path("models/regressor")
EVAL = Path("metrics/eval")
TARGETS = Path("data/targets")


class CheckError(ValueError):
    """A request a check cannot serve (an unknown variant, one without an embedding); the command
    line prints it in one line and exits with status 2."""


@dataclass
class Workspace:
    """What a check of the committed models reads: params, device and precision, the prepared
    data, and the rows the regressors were trained and validated on."""

    cfg: Config
    device: torch.device
    dtype: torch.dtype | None
    data: Prepared
    train_rows: np.ndarray
    val_rows: np.ndarray

    def split_rows(self, split: str) -> np.ndarray:
        """The rows of ``split`` of the instance table (every object, not only the default subset)."""
        return np.flatnonzero((self.data.table["split"] == split).to_numpy())


def committed_workspace() -> Workspace:
    """The :class:`Workspace` of the project in the working directory (after ``dvc repro``)."""
    cfg = load_params(Path("params.yaml"))
    set_threads(cfg.device.workers)
    device = select_device()
    data = load_prepared(Path("data/prepared"))
    train_rows, val_rows = split_train_val(data.table, cfg.regressor.val_fraction, cfg.seed)
    return Workspace(cfg, device, resolve_dtype(cfg.device.precision, device), data, train_rows,
                     val_rows)


def checked_variants(cfg: Config, names: list[str], embedding: bool = False) -> list[str]:
    """``names`` if each is a variant of ``params.yaml`` (with an embedding, where ``embedding``),
    else a :class:`CheckError` naming the first that is not and the ones that would do."""
    allowed = sorted(v for v, row in cfg.variants.items() if not embedding or row.embedding != "none")
    for name in names:
        if name not in cfg.variants:
            raise CheckError(f"--variants {name}: not a variant of params.yaml (one of {allowed})")
        if name not in allowed:
            raise CheckError(f"--variants {name}: has no embedding (embedding: none); this check "
                             f"searches the regressed embedding (one of {allowed})")
    return names


@dataclass
class Predictions:
    """What the network says about a set of rows: the retrieval slice of its predicted embedding,
    its classifier's probabilities (None without a classifier) and its backbone features."""

    vectors: torch.Tensor
    probs: torch.Tensor | None
    features: torch.Tensor


@torch.no_grad()
def predicted(model: RegressionNet, make: ImageMaker, rows: np.ndarray, part: slice,
              batch_size: int, dtype: torch.dtype | None) -> Predictions:
    """The :class:`Predictions` of ``rows`` (no augmentation), the features taken by a hook on the
    backbone so that the network runs once."""
    vectors, probs, features = [], [], []
    hook = model.backbone.register_forward_hook(lambda _m, _i, out: features.append(out.float().cpu()))
    try:
        for start in range(0, len(rows), batch_size):
            images, _ = make(rows[start:start + batch_size], None)
            with autocast(make.device, dtype):
                out = model(images)
            vectors.append(out["embedding"].float().cpu()[:, part])
            if "shape_logits" in out:
                probs.append(out["shape_logits"].float().softmax(1).cpu())
    finally:
        hook.remove()
    return Predictions(torch.cat(vectors), torch.cat(probs) if probs else None, torch.cat(features))


def nearest(queries: torch.Tensor, database: torch.Tensor, cosine: bool = False,
            whitening: ResidualWhitening | None = None) -> np.ndarray:
    """The nearest database row of each query by exact L2 search (:func:`nearest_shapes`), by cosine
    distance (the same search on unit vectors) or under a fitted ``whitening``."""
    if cosine:
        queries, database = F.normalize(queries, dim=1), F.normalize(database, dim=1)
    if whitening is not None:
        queries, database = whitening.queries(queries), whitening.database(database)
    return nearest_shapes(queries, database, k=1)[0][:, 0].numpy()


def top1(queries: torch.Tensor, database: torch.Tensor, truth: np.ndarray, cosine: bool = False,
         whitening: ResidualWhitening | None = None) -> float:
    """Fraction of queries whose nearest database row (:func:`nearest`) is their own model."""
    return float((nearest(queries, database, cosine, whitening) == truth).mean())


@dataclass
class EmbeddingVariant:
    """A committed variant with an embedding, loaded for the checks: its Stage I targets, model,
    un-augmented crop maker and the retrieval slice of its shape database."""

    embedding: str
    targets: Targets
    model_dir: Path
    trained: TrainedRegressor
    make: ImageMaker
    database: torch.Tensor

    @property
    def part(self) -> slice:
        """The retrieval slice of an embedding."""
        return self.targets.shape_slice

    def predicted(self, ws: Workspace, rows: np.ndarray) -> Predictions:
        """The :class:`Predictions` of ``rows``, in batches of ``regressor.batch_size``."""
        return predicted(self.trained.model, self.make, rows, self.part, ws.cfg.regressor.batch_size,
                         ws.dtype)


def read_embedding_targets(ws: Workspace, embedding: str) -> Targets:
    """``data/targets/<embedding>``, checked against the instance table and the CAD database."""
    return read_targets(TARGETS / embedding, len(ws.data.table), ws.data.n_shapes)


def load_variant(ws: Workspace, variant: str, targets: Targets | None = None) -> EmbeddingVariant:
    """``variant``'s committed model (``models/regressor/<variant>``) and targets (``targets``, else
    read from ``data/targets``)."""
    embedding = ws.cfg.variants[variant].embedding
    targets = targets if targets is not None else read_embedding_targets(ws, embedding)
    model_dir = MODELS / variant
    trained = load_regressor(model_dir, ws.device)
    return EmbeddingVariant(embedding, targets, model_dir, trained,
                            ImageMaker(ws.data, trained.image_size, 0.0, 0.0, ws.device),
                            torch.from_numpy(targets.shape_db[:, targets.shape_slice]))
