"""Stage I training: the embedding network on online randomly rotated CAD volumes, its held-out
evaluation, and the target embeddings that Stage II regresses.

Every sample is a CAD model (balanced over models) rotated by a rotation drawn uniformly on SO(3);
the volumes are made on the fly by :class:`shapepose.data.voxels.VolumeRotator`, so training never
waits for data. Loss = shape term + rotation bin BCE (mean or sum over the bins) + rotation delta
geodesic (the bin and delta targets from :class:`shapepose.geometry.bins.RotationCodec`). The shape
term is the cross-entropy of the shape classifier (``shape_loss="ce"``, the paper) or a triplet
ranking loss on the shape vector (``"triplet"``, paper §3.1 for large databases): the samples then
come in pairs, one model under two independent rotations, so that every anchor has its positive in
the batch, and the negative is the nearest vector of another model in the batch (the hardest, not
FaceNet's semi-hard: with 32 models per batch a semi-hard negative is often missing, and the nearest
other model is exactly the one that steals a retrieval);
AdamW with a constant or one-cycle learning rate (:mod:`shapepose.train.schedule`). The network and
its volumes are channels-last 3D (:data:`LAYOUT`).

Reproducibility: the samples and the dropout of epoch ``e`` depend on (seed, e) only, so a run
resumed from its checkpoint ends with the same weights as an uninterrupted one; the evaluation set is
a fixed draw from the seed. Data-parallel over the ranks of :mod:`shapepose.distributed`: each rank
trains on its shard of every batch of the epoch's samples (its dropout drawn from (seed, e, rank):
with dropout on, W ranks train like one process statistically, not to float rounding); rank 0
evaluates, logs and writes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from tqdm import tqdm

from shapepose.atomic import atomic_path
from shapepose.categories import ROTATIONALLY_SYMMETRIC
from shapepose.checkpoint import load_checkpoint, resume_path, save_checkpoint, try_resume
from shapepose.data.voxels import VolumeRotator
from shapepose.distributed import Ranks, weighted
from shapepose.errors import DataError
from shapepose.geometry.bins import RotationCodec
from shapepose.geometry.pose_error import ACC_THRESHOLD_DEG, error_cdf, pose_figures
from shapepose.geometry.rotations import geodesic_deg, random_rotations
from shapepose.losses import batch_triplet_loss, rotation_bin_loss, rotation_delta_loss, shape_loss
from shapepose.models.embedding import EmbeddingNet
from shapepose.runtime import autocast, dtype_name
from shapepose.timing import write_timing
from shapepose.train.epoch_log import EpochLog
from shapepose.train.schedule import learning_rate, make_optimizer, set_learning_rate

STAGE = "train_embedding"
_EVAL_STREAM = 7919  # the evaluation set's random stream, apart from the training epochs'
DATABASE_STREAM = 104729  # the shape database's rotations
# The network's and its volumes' memory layout: oneDNN's 3D convolutions run channels-last about
# 1.16x faster in fp32 training and 1.18x in the fp32 forward pass of embed_targets on CPU; bf16
# training, with the space-to-depth first layer, runs as fast in either layout
# (python benchmarks/bench_voxel_rotation.py).
LAYOUT = torch.channels_last_3d


@dataclass
class EmbeddingSettings:
    """What a training run depends on (a checkpoint resumes only a run with the same settings)."""

    embedding: str
    seed: int
    dim: int
    lr: float
    epochs: int
    samples_per_epoch: int
    batch_size: int
    eval_samples: int
    alpha: float
    beta_deg: float | None
    precision: str
    schedule: str
    weight_decay: float
    dropout: bool
    bce_reduction: str
    shape_loss: str
    triplet_margin: float
    database_rotations: int
    eval_every: int = 1     # held-out evaluation after every this many epochs, and after the last
    pose_hidden: int = 0    # the pose head's hidden layer (0: linear), models.embedding.EmbeddingNet

    def fingerprint(self, n_shapes: int, bins: np.ndarray) -> str:
        payload = json.dumps({**asdict(self), "n_shapes": n_shapes}, sort_keys=True).encode()
        return hashlib.sha256(payload + np.ascontiguousarray(bins, np.float64).tobytes()).hexdigest()[:16]


def epoch_samples(n_shapes: int, count: int, seed: int, epoch: int, pairs: bool = False
                  ) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Shape ids (balanced: concatenated permutations), uniform rotations and a dropout seed for
    one epoch, from (seed, epoch) alone. ``pairs``: every id twice in a row (samples 2k and 2k+1
    are the same model under two independent rotations: the triplet loss's anchor and positive)."""
    rng = np.random.default_rng([seed, epoch])
    draws = -(-count // 2) if pairs else count
    ids = np.concatenate([rng.permutation(n_shapes) for _ in range(-(-draws // n_shapes))])[:draws]
    if pairs:
        ids = np.repeat(ids, 2)[:count]
    R = random_rotations(count, rng)
    return torch.as_tensor(ids), torch.as_tensor(R, dtype=torch.float32), int(rng.integers(2**62))


def evaluation_samples(n_shapes: int, count: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The fixed held-out set: every model in turn, each with its own uniform random rotation."""
    rng = np.random.default_rng([seed, _EVAL_STREAM])
    ids = np.arange(count) % n_shapes
    return torch.as_tensor(ids), torch.as_tensor(random_rotations(count, rng), dtype=torch.float32)


def _volumes(rotator: VolumeRotator, ids: torch.Tensor, R: torch.Tensor,
             device: torch.device) -> torch.Tensor:
    """The rotated volumes on ``device``, channels-last 3D like the network (:data:`LAYOUT`)."""
    return rotator(ids, R).to(device).contiguous(memory_format=LAYOUT)


@torch.no_grad()
def run_network(model: EmbeddingNet, rotator: VolumeRotator, ids: torch.Tensor, R: torch.Tensor,
                device: torch.device, dtype: torch.dtype | None, batch_size: int = 256
                ) -> dict[str, torch.Tensor]:
    """All outputs of ``model`` (eval mode, float32 on CPU) for the volumes (ids, R)."""
    model.eval()
    parts: dict[str, list[torch.Tensor]] = {}
    for start in range(0, len(ids), batch_size):
        sl = slice(start, start + batch_size)
        volume = _volumes(rotator, ids[sl], R[sl], device)
        with autocast(device, dtype):
            out = model(volume)
        for key, value in out.items():
            parts.setdefault(key, []).append(value.float().cpu())
    return {key: torch.cat(values) for key, values in parts.items()}


def _nearest(queries: torch.Tensor, database: torch.Tensor,
             exclude: torch.Tensor | None = None) -> torch.Tensor:
    """Index of the L2-nearest database row for each query (``exclude`` (Q,D) bool masks pairs)."""
    dist = torch.cdist(queries.double(), database.double())
    if exclude is not None:
        dist = dist.masked_fill(exclude, float("inf"))
    return dist.argmin(dim=1)


@torch.no_grad()
def shape_database(model: EmbeddingNet, rotator: VolumeRotator, rotations: int, seed: int,
                   device: torch.device, dtype: torch.dtype | None, batch_size: int = 256) -> torch.Tensor:
    """The embedding every model is retrieved by, ``(n_shapes, dim)``: with ``rotations = 0`` the
    model in its canonical pose (the paper's database), else the mean over ``rotations`` uniform
    random rotations (the same for every model, drawn from ``seed``). The paper notes the database
    may be embedded "under any pose" since the shape vector is meant to be pose-free; the mean over
    poses is the estimate of that pose-free vector with the least pose left in it."""
    n = rotator.n_shapes
    if rotations == 0:
        return run_network(model, rotator, torch.arange(n), torch.eye(3).expand(n, 3, 3), device,
                           dtype, batch_size)["embedding"]
    R = torch.as_tensor(random_rotations(rotations, np.random.default_rng([seed, DATABASE_STREAM])),
                        dtype=torch.float32)
    ids = torch.arange(n).repeat_interleave(rotations)
    out = run_network(model, rotator, ids, R.repeat(n, 1, 1), device, dtype, batch_size)["embedding"]
    return out.view(n, rotations, -1).mean(dim=1)


def cross_model_pose_errors(vectors: torch.Tensor, ids: torch.Tensor, R: torch.Tensor) -> np.ndarray:
    """For each volume, the rotation error (degrees) to the volume of another model whose vector is
    nearest: small when the vector encodes pose in the same way for every shape."""
    same = ids[:, None] == ids[None, :]
    match = _nearest(vectors, vectors, exclude=same)
    return geodesic_deg(R.double().numpy(), R[match].double().numpy())


def evaluate_embedding(model: EmbeddingNet, rotator: VolumeRotator, codec: RotationCodec,
                       ids: torch.Tensor, R: torch.Tensor, device: torch.device,
                       dtype: torch.dtype | None, database: torch.Tensor,
                       categories: Sequence[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Held-out metrics on rotated volumes (retrieval against ``database``, see
    :func:`shape_database`; the pose head per category of ``categories[shape_id]`` too), and the
    per-sample errors behind the figure."""
    out = run_network(model, rotator, ids, R, device, dtype)
    retrieved = _nearest(model.shape_vector(out["embedding"]), model.shape_vector(database))
    where = codec.bins.device
    R_pred = codec.decode(out["bin_logits"].to(where), out["sixd"].to(where))[0].cpu()
    pose_err = geodesic_deg(R_pred.double().numpy(), R.double().numpy())
    pose_cross = cross_model_pose_errors(model.pose_vector(out["embedding"]), ids, R)
    shape_cross = cross_model_pose_errors(model.shape_vector(out["embedding"]), ids, R)
    shuffled = torch.as_tensor(np.random.default_rng(0).permutation(len(R)))
    chance = geodesic_deg(R.double().numpy(), R[shuffled].double().numpy())
    pose, pose_cross_figures = pose_figures(pose_err), pose_figures(pose_cross)
    classifier = {"shape_acc_rotated": float((out["shape_logits"].argmax(1) == ids).float().mean())
                  } if "shape_logits" in out else {}
    metrics = {
        **classifier,
        "shape_retrieval_rotated_top1": float((retrieved == ids).float().mean()),
        "pose_med_err_deg": pose["med_err_deg"],
        "pose_acc_pi6": pose["acc_pi6"],
        "pose_vector_cross_model_med_err_deg": pose_cross_figures["med_err_deg"],
        "pose_vector_cross_model_acc_pi6": pose_cross_figures["acc_pi6"],
        "shape_vector_cross_model_med_err_deg": float(np.median(shape_cross)),
        "random_pair_med_err_deg": float(np.median(chance)),
        "eval_samples": int(len(ids)),
        "n_shapes": int(rotator.n_shapes),
        "pose_per_category": _per_category(pose_err, ids.numpy(), categories),
    }
    asymmetric = [c for c in metrics["pose_per_category"] if c not in ROTATIONALLY_SYMMETRIC]
    metrics["pose_med_err_deg_asymmetric_mean"] = float(np.mean(
        [metrics["pose_per_category"][c]["med_err_deg"] for c in asymmetric])) if asymmetric else None
    return metrics, {"pose_vector": pose_cross, "shape_vector": shape_cross, "random pair": chance,
                     "pose head": pose_err}


def _per_category(err: np.ndarray, ids: np.ndarray, categories: Sequence[str]) -> dict[str, dict]:
    """MedErr and Acc_pi/6 of the pose head per category (in the order the models list them)."""
    names = np.asarray(categories)[ids]
    return {c: pose_figures(err[names == c]) for c in dict.fromkeys(categories)}


def pose_independence_figure(errors: dict[str, np.ndarray], embedding: str) -> Figure:
    """CDFs of the cross-model pose retrieval error by pose vector and by shape vector, beside the
    pose head's error and random pairs.

    Each curve is the exact fraction of errors at or below every whole degree (:func:`error_cdf`),
    not the raw sorted errors: the pixels then change only when an error crosses a degree, never
    with the last bits of a float, and the same errors give the same PNG bytes.
    """
    fig = Figure(figsize=(5.5, 3.8))
    ax = fig.add_subplot()
    for label, err in errors.items():
        cdf = error_cdf(err)
        ax.step(cdf["error_deg"], cdf["fraction"], where="post",
                label=f"{label} (median {np.median(err):.0f}°)")
    ax.axvline(ACC_THRESHOLD_DEG, color="grey", lw=0.8, ls=":")
    ax.set_xlim(0, 180)
    ax.set_xlabel("rotation error (degrees)")
    ax.set_ylabel("fraction of rotated volumes")
    ax.set_title(f"{embedding}: pose from the nearest volume of another model", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def write_pose_independence(errors: dict[str, np.ndarray], embedding: str, path: str | Path) -> None:
    """The figure of :func:`pose_independence_figure` as PNG, atomically, without the matplotlib
    version in its metadata."""
    with atomic_path(path) as tmp:
        pose_independence_figure(errors, embedding).savefig(tmp, format="png", dpi=110,
                                                            metadata={"Software": None})


def shape_term(model: EmbeddingNet, out: dict[str, torch.Tensor], shape_id: torch.Tensor,
               settings: EmbeddingSettings) -> torch.Tensor:
    """The shape loss of one batch: cross-entropy of the classifier, or the batch-hard triplet loss
    on the shape vectors (the batch holds pairs, :func:`epoch_samples`)."""
    if settings.shape_loss == "triplet":
        return batch_triplet_loss(model.shape_vector(out["embedding"]), shape_id,
                                  settings.triplet_margin)
    return shape_loss(out["shape_logits"], shape_id)


def _evaluate(model: EmbeddingNet, rotator: VolumeRotator, codec: RotationCodec, ids: torch.Tensor,
              R: torch.Tensor, device: torch.device, dtype: torch.dtype | None,
              settings: EmbeddingSettings, categories: Sequence[str]) -> tuple[dict[str, Any], dict]:
    database = shape_database(model, rotator, settings.database_rotations, settings.seed, device, dtype)
    return evaluate_embedding(model, rotator, codec, ids, R, device, dtype, database, categories)


def train_embedding(settings: EmbeddingSettings, rotator: VolumeRotator, bins: np.ndarray,
                    categories: Sequence[str], model_dir: str | Path, live_dir: str | Path,
                    ranks: Ranks, dtype: torch.dtype | None) -> tuple[EmbeddingNet, dict[str, float],
                                                         dict[str, np.ndarray]]:
    """Train (or resume) the embedding network on ``ranks``; returns it, its held-out metrics and
    errors (empty on the ranks other than 0).

    A checkpoint (``checkpoints/train_embedding/<embedding>.pt``, outside DVC's outs, which DVC
    clears before a stage runs) is written after every epoch, with the epochs' logged values, and
    resumed from when its settings match; it is removed at the end. ``model_dir`` (written as a
    whole) holds ``model.pt``, the final network (weights plus constructor args in ``extra``);
    ``live_dir`` the DVCLive log (:class:`EpochLog`). Throughput goes to the timing log only.
    """
    n_shapes, device = rotator.n_shapes, ranks.device
    torch.manual_seed(settings.seed)
    model = EmbeddingNet(settings.embedding, n_shapes, len(bins), settings.dim,
                         settings.dropout, classifier=settings.shape_loss == "ce",
                         pose_hidden=settings.pose_hidden).to(device, memory_format=LAYOUT)
    optimizer = make_optimizer(model, settings.lr, settings.weight_decay)
    codec = RotationCodec(bins, settings.alpha, settings.beta_deg).to(device)
    fingerprint = settings.fingerprint(n_shapes, bins)
    checkpoint = resume_path(STAGE, settings.embedding)
    resumed = try_resume(checkpoint, model, optimizer, fingerprint)
    start = int(resumed["epoch"]) if resumed else 0
    net = ranks.wrap(model)
    if ranks.main:
        log = EpochLog(live_dir, checkpoint.with_suffix(".live"),
                       resumed["extra"]["history"] if resumed else ())
    eval_ids, eval_R = evaluation_samples(n_shapes, settings.eval_samples, settings.seed)
    metrics, errors = {}, {}
    samples_per_s = []
    batches = range(0, settings.samples_per_epoch, settings.batch_size)
    total_steps = settings.epochs * len(batches)
    for epoch in range(start, settings.epochs):
        ids, R, torch_seed = epoch_samples(n_shapes, settings.samples_per_epoch, settings.seed, epoch,
                                           pairs=settings.shape_loss == "triplet")
        torch.manual_seed(torch_seed + ranks.rank)
        model.train()
        sums = np.zeros(4)
        tic = time.perf_counter()
        for step, first in enumerate(tqdm(batches, desc=f"{settings.embedding} epoch {epoch + 1}/"
                                          f"{settings.epochs}", unit="batch",
                                          disable=not (ranks.main and os.isatty(2)))):
            set_learning_rate(optimizer, learning_rate(settings.schedule, epoch * len(batches) + step,
                                                       total_steps, settings.lr))
            batch_ids, batch_R = ids[first:first + settings.batch_size], R[first:first + settings.batch_size]
            volume = _volumes(rotator, batch_ids[ranks.part], batch_R[ranks.part], device)
            shape_id, rot = batch_ids[ranks.part].to(device), batch_R[ranks.part].to(device)
            labels, deltas = codec.encode(rot)
            with autocast(device, dtype):
                out = net(volume)
            instances, pairs = ranks.weights(torch.stack([
                torch.tensor(float(len(shape_id)), device=device), (labels > 0).sum().float()]))
            losses = (weighted(shape_term(model, out, shape_id, settings), instances),
                      weighted(rotation_bin_loss(out["bin_logits"], labels, settings.bce_reduction),
                               instances),
                      weighted(rotation_delta_loss(out["sixd"], deltas, labels), pairs))
            loss = losses[0] + losses[1] + losses[2]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            sums += len(batch_ids) * np.array([loss.item()] + [x.item() for x in losses]) / ranks.world
        samples_per_s.append(len(ids) / (time.perf_counter() - tic))
        means = ranks.total(torch.from_numpy(sums).to(device)).cpu().numpy() / len(ids)
        if ranks.main:
            values = {"train/loss": means[0], "train/cls": means[1], "train/bin_r": means[2],
                      "train/delta_r": means[3]}
            report = f"train_embedding: {settings.embedding} epoch {epoch + 1}: loss {means[0]:.3f}"
            if (epoch + 1) % settings.eval_every == 0 or epoch + 1 == settings.epochs:
                metrics, errors = _evaluate(model, rotator, codec, eval_ids, eval_R, device, dtype,
                                            settings, categories)
                values.update({f"val/{k}": v for k, v in metrics.items() if isinstance(v, float)})
                accuracy = metrics.get("shape_acc_rotated")
                report += (f", shape acc {'-' if accuracy is None else f'{accuracy:.3f}'}, retrieval "
                           f"{metrics['shape_retrieval_rotated_top1']:.3f}, pose med "
                           f"{metrics['pose_med_err_deg']:.1f} deg")
            log.log(values)
            save_checkpoint(checkpoint, model, optimizer, epoch + 1,
                            extra={"fingerprint": fingerprint, "history": log.history})
            print(report)
        ranks.barrier()
    if ranks.main:
        if not metrics:  # resumed after the last epoch: evaluate the finished network
            metrics, errors = _evaluate(model, rotator, codec, eval_ids, eval_R, device, dtype,
                                        settings, categories)
        with atomic_path(model_dir, directory=True) as tmp:
            save_checkpoint(tmp / "model.pt", model, None, settings.epochs,
                            extra={"constructor": model.constructor_args(), "fingerprint": fingerprint})
        log.finish()
        write_timing(STAGE, settings.embedding, {"samples_per_s": samples_per_s,
                                                 "precision": dtype_name(dtype),
                                                 "resumed_after_epoch": start})
        checkpoint.unlink(missing_ok=True)
    ranks.barrier()
    return model, metrics, errors


def load_embedding_net(path: str | Path, device: torch.device) -> EmbeddingNet:
    """The trained network saved by :func:`train_embedding`, in eval mode."""
    state = load_checkpoint(path, map_location=device)
    args = state["extra"].get("constructor")
    if not isinstance(args, dict):
        raise DataError(f"{path}: field 'extra.constructor' missing; expected a model.pt written "
                         "by the train_embedding stage")
    model = EmbeddingNet(**args).to(device, memory_format=LAYOUT)
    model.load_state_dict(state["model"])
    return model.eval()


def embed_targets(model: EmbeddingNet, rotator: VolumeRotator, shape_ids: np.ndarray,
                  rotations: np.ndarray, device: torch.device, database_rotations: int, seed: int,
                  batch_size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Target embeddings (N, dim) float32 of the models ``shape_ids`` rotated by ``rotations``
    (N,3,3), and the database (n_shapes, dim) of :func:`shape_database`: the network in fp32 (the
    targets are regression targets; bf16 would round them to 3 significant digits)."""
    ids = torch.as_tensor(np.asarray(shape_ids, dtype=np.int64))
    R = torch.as_tensor(np.array(rotations, dtype=np.float32))
    targets = run_network(model, rotator, ids, R, device, None, batch_size)["embedding"]
    db = shape_database(model, rotator, database_rotations, seed, device, None, batch_size)
    return targets.numpy().astype(np.float32), db.numpy().astype(np.float32)
