"""Stage II training: the regression network of one variant (paper §3.2).

Loss = L_embed (L1 to the cached Stage I target; absent for ``none``) + L_cls (the shape term: CE
over CAD models, or with ``regressor.shape_loss = triplet`` for a variant with an embedding the
triplet ranking loss of the predicted shape vector against the Stage I shape database, hardest
negative over the whole database; the network then has no classifier) + L_bin_r (BCE, soft labels) + L_delta_r (geodesic over activated bins) + L_bin_t (CE over cubes)
+ L_delta_t (Huber on the residual), each term weighted by ``regressor.loss_weights`` (the paper: all
1). Box jitter and blur as in the paper; AdamW with a constant or one-cycle learning rate
(:mod:`shapepose.train.schedule`), the backbone initialised from the shared ``pretrain`` stage when
it ran. After the last epoch, for a variant with an embedding, the metric of
:mod:`shapepose.retrieval_metric` is fitted on the training images' predictions (no augmentation)
and written beside the model. Validation on a held-out part of the training split after every epoch, logged with DVCLive
(:class:`EpochLog`); resumable checkpoints: the augmentation of epoch ``e`` depends on (seed, e)
only, so a resumed run ends with the weights and logs of an uninterrupted one. Throughput goes to
the timing log only. Data-parallel over the ranks of :mod:`shapepose.distributed`: each trains on
its shard of every batch; rank 0 validates, logs and writes.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from shapepose import losses
from shapepose.atomic import atomic_path
from shapepose.checkpoint import resume_path, save_checkpoint, try_resume
from shapepose.config import Config, LossWeights, RegressorConfig, to_dict
from shapepose.data.augment import object_boxes, translation_targets
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.data.targets import Targets, read_targets
from shapepose.decoding import Decoder, decode
from shapepose.distributed import Ranks, weighted
from shapepose.errors import DataError
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.pose_error import pose_figures
from shapepose.geometry.rotations import geodesic_deg
from shapepose.geometry.so3_grid import read_bins
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.retrieval_metric import FILE as METRIC_FILE, ResidualWhitening, fit_whitening
from shapepose.runtime import autocast, dtype_name, resolve_dtype, seed_everything
from shapepose.timing import write_timing
from shapepose.train.batches import BatchMaker, ImageMaker, split_train_val
from shapepose.train.epoch_log import EpochLog
from shapepose.train.pretrain import load_pretrained_backbone
from shapepose.train.schedule import learning_rate, make_optimizer, set_learning_rate

STAGE = "train_regressor"

LOSS_NAMES = ("embed", "cls", "bin_r", "delta_r", "bin_t", "delta_t")


@dataclass
class ShapeRanking:
    """What the triplet shape term ranks the predicted shape vector against."""

    database: torch.Tensor   # (M, d) the retrieval slice of the canonical-pose shape database
    part: slice              # the same slice of the predicted embedding
    margin: float            # absolute (L2) margin

    @classmethod
    def from_targets(cls, targets: Targets, relative_margin: float, device: torch.device
                     ) -> "ShapeRanking":
        """The ranking over ``targets``' database; the margin is ``relative_margin`` times the
        median distance from a database vector to its nearest other one, so that one setting
        serves any embedding scale and database size."""
        database = torch.from_numpy(targets.shape_db[:, targets.shape_slice]).float()
        dist = losses.pairwise_distances(database, database).fill_diagonal_(float("inf"))
        scale = float(dist.min(dim=1).values.median()) if len(database) > 1 else 1.0
        return cls(database.to(device), targets.shape_slice, relative_margin * scale)


def compute_losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                   use_embedding: bool, bce_reduction: str = "mean",
                   ranking: ShapeRanking | None = None) -> dict[str, torch.Tensor]:
    """The six loss terms (``embed`` is zero for variants without an embedding; ``cls`` is the
    triplet ranking loss when ``ranking`` is given, else the classifier's cross-entropy)."""
    t_ce, t_huber = losses.translation_losses(out["t_logits"], out["t_residual"], batch["t_index"],
                                              batch["t_residual"])
    terms = {
        "embed": (losses.embedding_loss(out["embedding"], batch["target"]) if use_embedding
                  else torch.zeros((), device=out["embedding"].device)),
        "cls": (losses.shape_loss(out["shape_logits"], batch["shape_id"]) if ranking is None
                else losses.database_triplet_loss(out["embedding"][:, ranking.part], ranking.database,
                                                  batch["shape_id"], ranking.margin)),
        "bin_r": losses.rotation_bin_loss(out["bin_logits"], batch["labels"], bce_reduction),
        "delta_r": losses.rotation_delta_loss(out["sixd"], batch["deltas"], batch["labels"]),
        "bin_t": t_ce,
        "delta_t": t_huber,
    }
    return terms


def total_loss(terms: dict[str, torch.Tensor], weights: LossWeights) -> torch.Tensor:
    """The training objective: the weighted sum of the terms (the paper: every weight 1)."""
    return sum(getattr(weights, name) * term for name, term in terms.items())


def shard_terms(terms: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                ranks: Ranks) -> dict[str, torch.Tensor]:
    """Each term as this rank's share of the global batch's term under DDP's gradient average
    (:meth:`Ranks.weights`): ``delta_r`` is a mean over the active (instance, bin) pairs, the
    others over the instances. The terms themselves for one process."""
    counts = torch.stack([torch.tensor(float(len(batch["shape_id"])), device=ranks.device),
                          (batch["labels"] > 0).sum().float()])
    instances, pairs = ranks.weights(counts)
    return {name: weighted(term, pairs if name == "delta_r" else instances)
            for name, term in terms.items()}


@torch.no_grad()
def validate(model: RegressionNet, make: BatchMaker, decoder: Decoder, rows: np.ndarray,
             batch_size: int, dtype: torch.dtype | None,
             under_metric: Decoder | None = None) -> dict[str, float]:
    """MedErr, Acc_pi/6 and Top-1 retrieval on held-out training rows (no augmentation); with
    ``under_metric`` (the same codecs and database, searched under the fitted metric), also its
    Top-1 (``top1_mahalanobis``) from the same forward pass."""
    model.eval()
    errs, correct, correct_metric = [], [], []
    for start in range(0, len(rows), batch_size):
        batch = make(rows[start:start + batch_size], None)
        with autocast(make.device, dtype):
            out = model(batch["images"])
        pred = decode(out, decoder)
        errs.append(geodesic_deg(pred["rotation"].cpu().numpy(), batch["R"].cpu().numpy()))
        correct.append((pred["shape"] == batch["shape_id"]).cpu().numpy())
        if under_metric is not None:
            correct_metric.append((decode(out, under_metric)["shape"] == batch["shape_id"]).cpu().numpy())
    model.train()
    err, ok = np.concatenate(errs), np.concatenate(correct)
    figures = {**pose_figures(err), "top1": float(ok.mean())}
    if under_metric is not None:
        figures["top1_mahalanobis"] = float(np.concatenate(correct_metric).mean())
    return figures


@torch.no_grad()
def fit_retrieval_metric(model: RegressionNet, data: Prepared, targets: Targets, rows: np.ndarray,
                         image_size: int, batch_size: int, dtype: torch.dtype | None,
                         device: torch.device) -> ResidualWhitening:
    """The Mahalanobis metric of the trained ``model``'s retrieval vectors on ``rows`` (the
    training rows, no augmentation) against their models' database vectors."""
    make = ImageMaker(data, image_size, 0.0, 0.0, device)
    part = slice(*targets.retrieval_slice)
    model.eval()
    vectors = []
    for start in range(0, len(rows), batch_size):
        images, _ = make(rows[start:start + batch_size], None)
        with autocast(device, dtype):
            vectors.append(model(images)["embedding"].float()[:, part].cpu())
    model.train()
    ids = torch.from_numpy(data.table["shape_id"].to_numpy(np.int64)[rows])
    return fit_whitening(torch.cat(vectors), ids, torch.from_numpy(targets.shape_db[:, part]))


def last_validation(model: RegressionNet, make: BatchMaker, decoder: Decoder, targets: Targets | None,
                    train_rows: np.ndarray, val_rows: np.ndarray, rc: RegressorConfig,
                    dtype: torch.dtype | None) -> tuple[ResidualWhitening | None, dict[str, float],
                                                      float | None]:
    """After the last epoch: the retrieval metric fitted on the training rows (a variant with an
    embedding; else None), the validation figures, and the validation Top-1 under that metric from
    the same forward pass (None without a metric or validation rows)."""
    whitening = (fit_retrieval_metric(model, make.data, targets, train_rows, rc.image_size,
                                      rc.batch_size, dtype, make.device)
                 if targets is not None else None)
    if not len(val_rows):
        return whitening, {}, None
    val = validate(model, make, decoder, val_rows, rc.batch_size, dtype,
                   None if whitening is None else decoder.under(whitening.to(make.device)))
    return whitening, val, val.pop("top1_mahalanobis", None)


def fingerprint(cfg: Config, variant: str, data: Prepared) -> str:
    """A digest of everything a resumed run must share with the interrupted one."""
    payload = json.dumps({"cfg": to_dict(cfg), "variant": variant, "n": len(data.table),
                          "cad": data.cad_fingerprint}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


def train_regressor(cfg: Config, variant: str, prepared_dir: Path, bins_dir: Path,
                    targets_root: Path, pretrain_dir: Path, out_dir: Path,
                    live_dir: Path, ranks: Ranks) -> dict[str, float]:
    """Train ``variant`` on ``ranks`` and write (rank 0) ``out_dir`` (model.pt, bins.npy,
    shape_db.npy, meta.json) and the DVCLive log ``live_dir``, each as a whole; returns the last
    validation figures (empty on the other ranks). The backbone starts from ``pretrain_dir`` when the
    ``pretrain`` stage trained one, else from ``regressor.pretrained_weights`` or from scratch.

    A checkpoint (``checkpoints/train_regressor/<variant>.pt``, outside DVC's outs) is written after
    every epoch, with the epochs' logged values, and resumed from when the settings and data match.
    """
    row = cfg.variants[variant]
    rc = cfg.regressor
    seed_everything(cfg.seed)
    device = ranks.device
    dtype = resolve_dtype(cfg.device.precision, device)
    data = load_prepared(prepared_dir)
    bins = read_bins(bins_dir, row.bins)
    rotation = RotationCodec(bins, cfg.bins.alpha, cfg.bins.beta_deg).to(device)
    targets = None
    if row.embedding != "none":
        targets = read_targets(targets_root / row.embedding, len(data.table), data.n_shapes)
    dim = targets.vectors.shape[1] if targets is not None else cfg.embedding.dim
    train_rows, val_rows = split_train_val(data.table, rc.val_fraction, cfg.seed)
    if len(train_rows) == 0:
        raise DataError(f"{prepared_dir / 'instances.parquet'}: no training instances")
    boxes = object_boxes(data.table)
    translation = TranslationCodec.fit(translation_targets(data.table.iloc[train_rows],
                                                           boxes[train_rows]),
                                       rc.translation_bins).to(device)
    ranking = (ShapeRanking.from_targets(targets, rc.triplet_margin, device)
               if targets is not None and rc.shape_loss == "triplet" else None)
    spec = RegressorSpec(backbone=rc.backbone, embedding=row.embedding, n_shapes=data.n_shapes,
                         n_bins=rotation.n, n_translation_bins=translation.n, dim=dim,
                         classifier=ranking is None)
    backbone = load_pretrained_backbone(pretrain_dir, rc.backbone) if cfg.pretrain.epochs else None
    model = RegressionNet(spec, None if backbone is not None else rc.pretrained_weights)
    if backbone is not None:
        model.backbone.load_state_dict(backbone)
    model = model.to(device).to(memory_format=torch.channels_last)
    optimizer = make_optimizer(model, rc.lr, rc.weight_decay)
    ckpt = resume_path(STAGE, variant)
    fp = fingerprint(cfg, variant, data)
    resumed = try_resume(ckpt, model, optimizer, fp)
    start_epoch = int(resumed["epoch"]) if resumed else 0
    net = ranks.wrap(model)
    if ranks.main:
        log = EpochLog(live_dir, ckpt.with_suffix(".live"),
                       resumed["extra"]["history"] if resumed else ())
    make = BatchMaker(data, rotation, translation, targets, rc.image_size, rc.jitter, rc.blur_p, device)
    decoder = Decoder(rotation, translation,
                      torch.from_numpy(targets.shape_db).to(device) if targets is not None else None,
                      targets.retrieval_slice if targets is not None else (0, dim))
    steps_per_epoch = int(np.ceil(len(train_rows) / rc.batch_size))
    total_steps = rc.epochs * steps_per_epoch
    model.train()
    val: dict[str, float] = {}
    whitening, metric_top1 = None, None
    images_per_s = []
    for epoch in range(start_epoch, rc.epochs):
        epoch_rng = np.random.default_rng([cfg.seed, epoch])
        order = train_rows[epoch_rng.permutation(len(train_rows))]
        sums = dict.fromkeys(LOSS_NAMES, 0.0)
        objective = 0.0
        tic = time.perf_counter()
        for step in tqdm(range(steps_per_epoch), desc=f"{variant} epoch {epoch + 1}/{rc.epochs}",
                         leave=False, mininterval=5, disable=not ranks.main):
            set_learning_rate(optimizer, learning_rate(rc.schedule, epoch * steps_per_epoch + step,
                                                       total_steps, rc.lr))
            batch = make(order[step * rc.batch_size:(step + 1) * rc.batch_size], epoch_rng, ranks.part)
            with autocast(device, dtype):
                out = net(batch["images"])
            terms = shard_terms(compute_losses(out, batch, targets is not None, cfg.bins.bce_reduction,
                                               ranking), batch, ranks)
            loss = total_loss(terms, rc.loss_weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            for k, v in terms.items():
                sums[k] += float(v.detach()) / ranks.world
            objective += float(loss.detach()) / ranks.world
        images_per_s.append(len(train_rows) / (time.perf_counter() - tic))
        totals = ranks.total(torch.tensor([sums[k] for k in LOSS_NAMES] + [objective],
                                          dtype=torch.float64, device=device)).tolist()
        if ranks.main:
            values = {f"train/{k}": totals[i] / steps_per_epoch for i, k in enumerate(LOSS_NAMES)}
            values["train/loss"] = totals[-1] / steps_per_epoch
            if epoch + 1 == rc.epochs:
                whitening, val, metric_top1 = last_validation(model, make, decoder, targets, train_rows,
                                                              val_rows, rc, dtype)
            elif len(val_rows):
                val = validate(model, make, decoder, val_rows, rc.batch_size, dtype)
            values.update({f"val/{k}": v for k, v in val.items()})
            log.log(values)
            save_checkpoint(ckpt, model, optimizer, epoch + 1, {"fingerprint": fp, "history": log.history})
            print(f"{variant}: epoch {epoch + 1}/{rc.epochs}: loss {values['train/loss']:.3f}"
                  + "".join(f", {k} {v:.3f}" for k, v in val.items()))
        ranks.barrier()
    if ranks.main:
        if start_epoch == rc.epochs:  # resumed after the last epoch
            whitening, val, metric_top1 = last_validation(model, make, decoder, targets, train_rows,
                                                          val_rows, rc, dtype)
        fitted = {}
        if whitening is not None:
            fitted = {"fitted_on": len(train_rows)}
            if metric_top1 is not None:
                fitted["val_top1"] = {"l2": val["top1"], "mahalanobis": metric_top1}
            print(f"{variant}: retrieval metric fitted on {len(train_rows)} training objects"
                  + (f", validation Top-1 {val['top1']:.3f} (L2) -> {metric_top1:.3f} (Mahalanobis)"
                     if metric_top1 is not None else ""))
        write_model(out_dir, model, spec, cfg, variant, bins, translation, targets, data, rc.image_size,
                    whitening, fitted)
        log.finish()
        write_timing(STAGE, variant, {"images_per_s": images_per_s, "precision": dtype_name(dtype),
                                         "resumed_after_epoch": start_epoch})
        ckpt.unlink(missing_ok=True)
    ranks.barrier()
    return val


def write_model(out_dir: Path, model: RegressionNet, spec: RegressorSpec, cfg: Config, variant: str,
                bins: np.ndarray, translation: TranslationCodec, targets: Targets | None,
                data: Prepared, image_size: int, whitening: ResidualWhitening | None = None,
                fitted: dict | None = None) -> None:
    """Write a self-contained model directory (what ``evaluate`` and ``predict`` load); with a
    ``whitening``, its retrieval metric and (``fitted``) what it was fitted on, in ``meta.json``."""
    meta = {
        "variant": variant, "spec": spec.to_dict(), "image_size": image_size,
        "alpha": cfg.bins.alpha, "beta_deg": cfg.bins.beta_deg,
        "translation": translation.to_dict(),
        "retrieval_slice": list(targets.retrieval_slice) if targets is not None else [0, spec.dim],
        "cad_fingerprint": data.cad_fingerprint, "data": cfg.data.name, "profile": cfg.profile,
        "crop_size": cfg.prepare.crop_size, "crop_margin": cfg.prepare.crop_margin,
        "precision": cfg.device.precision, "shape_loss": "ce" if spec.classifier else "triplet",
    }
    if fitted:
        meta["retrieval_metric"] = fitted
    with atomic_path(out_dir, directory=True) as tmp:
        save_checkpoint(tmp / "model.pt", model, None, cfg.regressor.epochs)
        np.save(tmp / "bins.npy", bins)
        if targets is not None:
            np.save(tmp / "shape_db.npy", targets.shape_db)
        if whitening is not None:
            whitening.save(tmp / METRIC_FILE)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
