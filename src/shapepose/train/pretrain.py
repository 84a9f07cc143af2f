"""The shared initialisation of the regression backbone, standing in for the paper's ImageNet
pretraining (which cannot be downloaded here, and whose images would not be SynthPascal's).

It is trained once, on the training images only (the regressors' validation images are held out
here too), on a task that is not pose: which CAD model the crop shows (cross-entropy over all
models, which implies the category). Every variant then starts from the same backbone, so the
ablation stays fair, and the seven regressors share the cost of learning image features instead of
each paying it. Same crops and augmentation as Stage II (:mod:`shapepose.train.batches`); AdamW with
a constant or one-cycle learning rate; resumable after every epoch and data-parallel over ranks
(:mod:`shapepose.distributed`) like the other training stages.

With ``pretrain.epochs = 0`` the stage writes only ``meta.json``; the regressors then start from
``regressor.pretrained_weights`` (e.g. ImageNet weights in the ``paper`` profile) or from scratch.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from shapepose import losses
from shapepose.atomic import atomic_path
from shapepose.checkpoint import load_checkpoint, resume_path, save_checkpoint, try_resume
from shapepose.config import Config
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.distributed import Ranks, weighted
from shapepose.errors import DataError
from shapepose.models.regression import FEATURE_DIMS, build_backbone
from shapepose.runtime import autocast, dtype_name, resolve_dtype, seed_everything
from shapepose.timing import write_timing
from shapepose.train.batches import ImageMaker, split_train_val
from shapepose.train.epoch_log import EpochLog
from shapepose.train.schedule import learning_rate, make_optimizer, set_learning_rate

STAGE = "pretrain"
BACKBONE_FILE = "backbone.pt"
RANDOM_STREAM = 11    # the epochs' order and augmentation, apart from the regressors' (seed, epoch)


class ShapeClassifier(nn.Module):
    """A regression backbone with a linear CAD-model classifier on its pooled feature."""

    def __init__(self, backbone: str, n_shapes: int, pretrained_weights: str | None = None) -> None:
        super().__init__()
        self.backbone = build_backbone(backbone, pretrained_weights)
        self.head = nn.Linear(FEATURE_DIMS[backbone], n_shapes)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(images))


def fingerprint(cfg: Config, data: Prepared) -> str:
    """SHA-256 of everything a shared initialisation's weights depend on: its own settings, the
    seed, the Stage II input settings it trains under, and the data it sees. Two runs with the same
    fingerprint train the same initialisation, so a checkpoint with it can be reused."""
    r = cfg.regressor
    payload = {"pretrain": vars(cfg.pretrain), "seed": cfg.seed, "backbone": r.backbone,
               "image_size": r.image_size, "jitter": r.jitter, "blur_p": r.blur_p,
               "val_fraction": r.val_fraction, "pretrained_weights": r.pretrained_weights,
               "precision": cfg.device.precision, "n": len(data.table), "cad": data.cad_fingerprint}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


@torch.no_grad()
def _top1(model: ShapeClassifier, make: ImageMaker, rows: np.ndarray, batch_size: int,
          dtype: torch.dtype | None) -> float:
    model.eval()
    correct = 0
    for start in range(0, len(rows), batch_size):
        sl = rows[start:start + batch_size]
        with autocast(make.device, dtype):
            logits = model(make(sl, None)[0])
        correct += int((logits.argmax(dim=1) == make.shape_ids(sl)).sum())
    model.train()
    return correct / max(len(rows), 1)


def pretrain_backbone(cfg: Config, prepared_dir: Path, out_dir: Path, live_dir: Path,
                      ranks: Ranks) -> dict[str, float]:
    """Train the shared backbone on ``ranks`` and write (rank 0) ``out_dir`` (``backbone.pt``,
    ``meta.json``) and the DVCLive log ``live_dir``, each as a whole; returns the last validation
    figures (empty on the other ranks)."""
    p, r = cfg.pretrain, cfg.regressor
    meta = {"epochs": p.epochs, "backbone": r.backbone, "image_size": r.image_size}
    if p.epochs == 0:
        if ranks.main:
            with atomic_path(out_dir, directory=True) as tmp:
                (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
            with atomic_path(live_dir, directory=True) as tmp:
                (tmp / "README.txt").write_text("pretrain.epochs = 0: no shared initialisation\n")
        return {}
    seed_everything(cfg.seed)
    device = ranks.device
    dtype = resolve_dtype(cfg.device.precision, device)
    data = load_prepared(prepared_dir)
    train_rows, val_rows = split_train_val(data.table, r.val_fraction, cfg.seed)
    if len(train_rows) == 0:
        raise DataError(f"{prepared_dir / 'instances.parquet'}: no training instances")
    model = ShapeClassifier(r.backbone, data.n_shapes, r.pretrained_weights).to(device).to(
        memory_format=torch.channels_last)
    optimizer = make_optimizer(model, p.lr, p.weight_decay)
    ckpt = resume_path(STAGE, "backbone")
    fp = fingerprint(cfg, data)
    resumed = try_resume(ckpt, model, optimizer, fp)
    start_epoch = int(resumed["epoch"]) if resumed else 0
    net = ranks.wrap(model)
    if ranks.main:
        log = EpochLog(live_dir, ckpt.with_suffix(".live"),
                       resumed["extra"]["history"] if resumed else ())
    make = ImageMaker(data, r.image_size, r.jitter, r.blur_p, device)
    steps = int(np.ceil(len(train_rows) / p.batch_size))
    val: dict[str, float] = {}
    images_per_s = []
    model.train()
    for epoch in range(start_epoch, p.epochs):
        epoch_rng = np.random.default_rng([cfg.seed, RANDOM_STREAM, epoch])
        order = train_rows[epoch_rng.permutation(len(train_rows))]
        total = 0.0
        tic = time.perf_counter()
        for step in tqdm(range(steps), desc=f"pretrain epoch {epoch + 1}/{p.epochs}", leave=False,
                         mininterval=5, disable=not ranks.main):
            set_learning_rate(optimizer, learning_rate(p.schedule, epoch * steps + step, p.epochs * steps, p.lr))
            rows = order[step * p.batch_size:(step + 1) * p.batch_size]
            images, _ = make(rows, epoch_rng, ranks.part)
            with autocast(device, dtype):
                logits = net(images)
            mine = rows[ranks.part]
            share = ranks.weights(torch.tensor([float(len(mine))], device=device))[0]
            loss = weighted(losses.shape_loss(logits, make.shape_ids(mine)), share)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) / ranks.world
        images_per_s.append(len(train_rows) / (time.perf_counter() - tic))
        total = float(ranks.total(torch.tensor(total, dtype=torch.float64, device=device)))
        if ranks.main:
            values = {"train/cls": total / steps}
            if len(val_rows):
                val = {"top1": _top1(model, make, val_rows, p.batch_size, dtype)}
                values["val/top1"] = val["top1"]
            log.log(values)
            save_checkpoint(ckpt, model, optimizer, epoch + 1, {"fingerprint": fp, "history": log.history})
            print(f"pretrain: epoch {epoch + 1}/{p.epochs}: loss {values['train/cls']:.3f}"
                  + "".join(f", {k} {v:.3f}" for k, v in val.items()))
        ranks.barrier()
    if ranks.main:
        if resumed and not val and len(val_rows):  # resumed after the last epoch
            val = {"top1": _top1(model, make, val_rows, p.batch_size, dtype)}
        with atomic_path(out_dir, directory=True) as tmp:
            save_checkpoint(tmp / BACKBONE_FILE, model.backbone, None, p.epochs, {"fingerprint": fp})
            (tmp / "meta.json").write_text(json.dumps({**meta, "val_top1": val.get("top1")}, indent=2) + "\n")
        log.finish()
        write_timing(STAGE, "backbone", {"images_per_s": images_per_s, "precision": dtype_name(dtype),
                                             "resumed_after_epoch": start_epoch})
        ckpt.unlink(missing_ok=True)
    ranks.barrier()
    return val


def load_pretrained_backbone(directory: Path, backbone: str) -> dict[str, torch.Tensor]:
    """The state dict of the shared backbone in ``directory``, checked to be a ``backbone``."""
    meta_path = Path(directory) / "meta.json"
    if not meta_path.is_file():
        raise DataError(f"{meta_path}: missing (run the `pretrain` stage first)")
    meta = json.loads(meta_path.read_text())
    if meta.get("backbone") != backbone or not meta.get("epochs"):
        raise DataError(f"{meta_path}: field 'backbone' is {meta.get('backbone')!r} after "
                        f"{meta.get('epochs')} epochs; expected a trained {backbone!r} (rerun `pretrain`)")
    return load_checkpoint(Path(directory) / BACKBONE_FILE)["model"]
