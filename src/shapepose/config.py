"""Typed schema of ``params.yaml`` and its validation.

``conf/`` (Hydra) is the source of truth and ``params.yaml`` its committed composition. Every stage
starts with :func:`load_params`, which checks keys and types against the dataclasses below and the
values against what the method can run with; the first problem stops the stage with one message
naming the key and what was expected. The dataclasses carry types only, no defaults (every field is
``MISSING``): a default lives in ``conf/`` alone, and a key absent from ``params.yaml`` is an error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from omegaconf import MISSING, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from shapepose.categories import DATASET_CATEGORIES
from shapepose.errors import ConfigError

EMBEDDING_KINDS = ("disentangled", "entangled")
VARIANT_EMBEDDINGS = ("none",) + EMBEDDING_KINDS
BACKBONES = ("resnet8s4", "resnet10", "resnet10s", "resnet10s4", "resnet18", "resnet34", "resnet50")
PRECISIONS = ("fp32", "bf16", "auto")
SCHEDULES = ("constant", "onecycle")        # shapepose.train.schedule
BCE_REDUCTIONS = ("mean", "sum")            # shapepose.losses.rotation_bin_loss
TRAIN_LOOKS = ("default", "randomized")     # shapepose.synth.looks: the training split's look
SHAPE_LOSSES = ("ce", "triplet")            # shapepose.losses: shape_loss | triplet losses
INDEX_KINDS = ("exact", "flat", "ivf", "hnsw", "auto")  # shapepose.retrieval_index
RETRIEVAL_METRICS = ("l2", "mahalanobis")  # shapepose.retrieval_metric


@dataclass
class DataConfig:
    name: str = MISSING
    root: str = MISSING
    categories: list[str] = MISSING
    novel_categories: list[str] = MISSING


@dataclass
class DeviceConfig:
    precision: str = MISSING
    workers: int = MISSING
    nproc: int = MISSING


@dataclass
class SynthConfig:
    train_images: int = MISSING
    test_images: int = MISSING
    width: int = MISSING
    height: int = MISSING
    max_objects: int = MISSING
    cad_scale: int = MISSING
    models_per_category: Optional[int] = MISSING
    train_look: str = MISSING
    shifted_images: int = MISSING


@dataclass
class PrepareConfig:
    crop_size: int = MISSING
    crop_margin: float = MISSING


@dataclass
class BinsConfig:
    sizes: list[int] = MISSING
    method: str = MISSING
    alpha: float = MISSING
    beta_deg: Optional[float] = MISSING
    bce_reduction: str = MISSING


@dataclass
class VoxelizeConfig:
    resolution: int = MISSING


@dataclass
class EmbeddingConfig:
    kinds: list[str] = MISSING
    dim: int = MISSING
    bins: int = MISSING
    lr: float = MISSING
    epochs: int = MISSING
    samples_per_epoch: int = MISSING
    batch_size: int = MISSING
    eval_samples: int = MISSING
    eval_every: int = MISSING
    schedule: str = MISSING
    weight_decay: float = MISSING
    dropout: bool = MISSING
    shape_loss: str = MISSING
    triplet_margin: float = MISSING
    database_rotations: int = MISSING
    pose_hidden: int = MISSING


@dataclass
class PretrainConfig:
    """The shared initialisation of the regression backbone (CAD-model classification); 0 epochs:
    none, the regressors start from ``regressor.pretrained_weights`` or from scratch."""

    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    schedule: str = MISSING
    weight_decay: float = MISSING


@dataclass
class LossWeights:
    """Weights of the six Stage II loss terms (the paper sums them unweighted: all 1)."""

    embed: float = MISSING
    cls: float = MISSING
    bin_r: float = MISSING
    delta_r: float = MISSING
    bin_t: float = MISSING
    delta_t: float = MISSING


@dataclass
class RegressorConfig:
    backbone: str = MISSING
    image_size: int = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    jitter: float = MISSING
    blur_p: float = MISSING
    val_fraction: float = MISSING
    translation_bins: int = MISSING
    pretrained_weights: Optional[str] = MISSING
    schedule: str = MISSING
    weight_decay: float = MISSING
    shape_loss: str = MISSING
    triplet_margin: float = MISSING
    loss_weights: LossWeights = field(default_factory=LossWeights)


@dataclass
class Variant:
    """One row of the Stage II table: ``embedding`` none | entangled | disentangled, ``bins`` N, and
    ``targets``, the DVC dependency that holds its targets (:func:`variant_targets`): it is what
    lets a variant without an embedding start before the embedding networks are trained."""

    embedding: str = MISSING
    bins: int = MISSING
    targets: str = MISSING


@dataclass
class RetrievalConfig:
    """How evaluation searches the shape database (``shapepose.retrieval_index``) and under which
    distance (``shapepose.retrieval_metric``)."""

    index: str = MISSING
    metric: str = MISSING


@dataclass
class ReportConfig:
    qualitative_variant: str = MISSING


@dataclass
class Config:
    profile: str = MISSING
    seed: int = MISSING
    data: DataConfig = field(default_factory=DataConfig)
    device: DeviceConfig = field(default_factory=DeviceConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    prepare: PrepareConfig = field(default_factory=PrepareConfig)
    bins: BinsConfig = field(default_factory=BinsConfig)
    voxelize: VoxelizeConfig = field(default_factory=VoxelizeConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    variants: dict[str, Variant] = MISSING
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    report: ReportConfig = field(default_factory=ReportConfig)


def variant_targets(embedding: str) -> str:
    """The path a variant with ``embedding`` takes its Stage II targets from: the Stage I cache
    ``data/targets/<embedding>`` (``embed_targets``), or for ``none`` the instance table, whose
    labels are all such a variant learns. dvc.yaml cannot derive a path from a value, so each
    variant names it (``variants.<name>.targets``) and :func:`validate` checks it."""
    return "data/prepared/instances.parquet" if embedding == "none" else f"data/targets/{embedding}"


def _check(ok: bool, key: str, expected: str, got: Any) -> None:
    if not ok:
        raise ConfigError(f"params.yaml: '{key}' must be {expected}, got {got!r}")


def validate(cfg: Config, check_root: bool = False) -> None:
    """Check values beyond their types. ``check_root`` also requires ``data.root`` to exist."""
    _check(cfg.data.name in DATASET_CATEGORIES, "data.name", f"one of {list(DATASET_CATEGORIES)}",
           cfg.data.name)
    known = DATASET_CATEGORIES[cfg.data.name]
    unknown = [c for c in cfg.data.categories if c not in known]
    _check(not unknown and len(cfg.data.categories) > 0, "data.categories",
           f"a non-empty subset of the {len(known)} categories of data.name={cfg.data.name!r} "
           f"{list(known) if len(known) <= 12 else f'(unknown: {unknown})'}", cfg.data.categories)
    novel = cfg.data.novel_categories
    _check(set(novel) <= set(cfg.data.categories) and len(set(novel)) < len(set(cfg.data.categories)),
           "data.novel_categories", "a subset of data.categories that leaves a category to train on",
           novel)
    _check(cfg.device.precision in PRECISIONS, "device.precision", f"one of {PRECISIONS}",
           cfg.device.precision)
    _check(cfg.device.workers >= 1, "device.workers", ">= 1", cfg.device.workers)
    _check(cfg.device.nproc >= 1, "device.nproc", ">= 1 (training processes, one per GPU)",
           cfg.device.nproc)
    for name in ("train_images", "test_images", "width", "height", "max_objects", "cad_scale"):
        value = getattr(cfg.synth, name)
        _check(value >= 1, f"synth.{name}", ">= 1", value)
    per_category = cfg.synth.models_per_category
    _check(per_category is None or per_category >= 1, "synth.models_per_category",
           "null (PASCAL3D+'s counts times synth.cad_scale) or >= 1", per_category)
    _check(per_category is None or cfg.synth.cad_scale == 1, "synth.cad_scale",
           "1 when synth.models_per_category is set", cfg.synth.cad_scale)
    _check(cfg.synth.train_look in TRAIN_LOOKS, "synth.train_look", f"one of {TRAIN_LOOKS}",
           cfg.synth.train_look)
    _check(cfg.synth.shifted_images >= 0, "synth.shifted_images", ">= 0", cfg.synth.shifted_images)
    _check(cfg.prepare.crop_size >= 16, "prepare.crop_size", ">= 16", cfg.prepare.crop_size)
    _check(0 <= cfg.prepare.crop_margin < 1, "prepare.crop_margin", "in [0, 1)", cfg.prepare.crop_margin)
    _check(len(cfg.bins.sizes) > 0 and all(n >= 1 for n in cfg.bins.sizes), "bins.sizes",
           "a non-empty list of positive bin counts", cfg.bins.sizes)
    _check(cfg.bins.method in ("hopf", "super_fibonacci"), "bins.method",
           "'hopf' or 'super_fibonacci'", cfg.bins.method)
    _check(0 <= cfg.bins.alpha <= 1, "bins.alpha", "in [0, 1]", cfg.bins.alpha)
    _check(cfg.bins.beta_deg is None or cfg.bins.beta_deg > 0, "bins.beta_deg", "null or > 0",
           cfg.bins.beta_deg)
    _check(cfg.bins.bce_reduction in BCE_REDUCTIONS, "bins.bce_reduction", f"one of {BCE_REDUCTIONS}",
           cfg.bins.bce_reduction)
    _check(cfg.voxelize.resolution == 32, "voxelize.resolution",
           "32 (the embedding network's input size)", cfg.voxelize.resolution)
    _check(all(k in EMBEDDING_KINDS for k in cfg.embedding.kinds), "embedding.kinds",
           f"a subset of {EMBEDDING_KINDS}", cfg.embedding.kinds)
    _check(cfg.embedding.dim >= 2 and cfg.embedding.dim % 2 == 0, "embedding.dim",
           "an even number >= 2", cfg.embedding.dim)
    _check(cfg.embedding.bins in cfg.bins.sizes, "embedding.bins",
           f"one of bins.sizes {list(cfg.bins.sizes)}", cfg.embedding.bins)
    for section, names in (("embedding", ("epochs", "samples_per_epoch", "batch_size", "eval_samples",
                                          "eval_every")),
                           ("pretrain", ("batch_size",)),
                           ("regressor", ("image_size", "epochs", "batch_size", "translation_bins"))):
        for name in names:
            value = getattr(getattr(cfg, section), name)
            _check(value >= 1, f"{section}.{name}", ">= 1", value)
    _check(cfg.pretrain.epochs >= 0, "pretrain.epochs", ">= 0 (0: no shared initialisation)",
           cfg.pretrain.epochs)
    _check(cfg.embedding.database_rotations >= 0, "embedding.database_rotations",
           ">= 0 (0: the canonical pose)", cfg.embedding.database_rotations)
    _check(cfg.embedding.pose_hidden >= 0, "embedding.pose_hidden",
           ">= 0 (0: a linear pose head)", cfg.embedding.pose_hidden)
    for section in ("embedding", "pretrain", "regressor"):
        part = getattr(cfg, section)
        _check(part.lr > 0, f"{section}.lr", "> 0", part.lr)
        _check(part.schedule in SCHEDULES, f"{section}.schedule", f"one of {SCHEDULES}", part.schedule)
        _check(part.weight_decay >= 0, f"{section}.weight_decay", ">= 0", part.weight_decay)
    for section in ("embedding", "regressor"):
        part = getattr(cfg, section)
        _check(part.shape_loss in SHAPE_LOSSES, f"{section}.shape_loss", f"one of {SHAPE_LOSSES}",
               part.shape_loss)
        _check(part.triplet_margin > 0, f"{section}.triplet_margin", "> 0", part.triplet_margin)
    _check(cfg.embedding.shape_loss == "ce" or cfg.device.nproc == 1, "device.nproc",
           "1 with embedding.shape_loss=triplet (the batch-hard triplet loss needs the whole batch "
           "in one process)", cfg.device.nproc)
    _check(cfg.embedding.shape_loss == "ce" or cfg.embedding.batch_size % 2 == 0,
           "embedding.batch_size", "even with embedding.shape_loss=triplet (a batch holds pairs: "
           "each model under two rotations)", cfg.embedding.batch_size)
    _check(cfg.retrieval.index in INDEX_KINDS, "retrieval.index", f"one of {INDEX_KINDS}",
           cfg.retrieval.index)
    _check(cfg.retrieval.metric in RETRIEVAL_METRICS, "retrieval.metric",
           f"one of {RETRIEVAL_METRICS}", cfg.retrieval.metric)
    for name, weight in dataclasses.asdict(cfg.regressor.loss_weights).items():
        _check(weight >= 0, f"regressor.loss_weights.{name}", ">= 0", weight)
    r = cfg.regressor
    _check(r.backbone in BACKBONES, "regressor.backbone", f"one of {BACKBONES}", r.backbone)
    _check(0 <= r.jitter < 0.5, "regressor.jitter", "in [0, 0.5)", r.jitter)
    _check(0 <= r.blur_p <= 1, "regressor.blur_p", "in [0, 1]", r.blur_p)
    _check(0 < r.val_fraction < 0.5, "regressor.val_fraction", "in (0, 0.5)", r.val_fraction)
    _check(r.pretrained_weights is None or Path(r.pretrained_weights).is_file(),
           "regressor.pretrained_weights", "null or an existing file", r.pretrained_weights)
    _check(len(cfg.variants) > 0, "variants", "at least one variant", dict(cfg.variants))
    for name, row in cfg.variants.items():
        _check(row.embedding in VARIANT_EMBEDDINGS, f"variants.{name}.embedding",
               f"one of {VARIANT_EMBEDDINGS}", row.embedding)
        _check(row.embedding == "none" or row.embedding in cfg.embedding.kinds,
               f"variants.{name}.embedding",
               f"an embedding network that is trained (embedding.kinds = {list(cfg.embedding.kinds)})",
               row.embedding)
        _check(row.bins in cfg.bins.sizes, f"variants.{name}.bins",
               f"a bin set that is generated (bins.sizes = {list(cfg.bins.sizes)})", row.bins)
        _check(row.targets == variant_targets(row.embedding), f"variants.{name}.targets",
               f"{variant_targets(row.embedding)!r}, where a {row.embedding!r} variant's targets are",
               row.targets)
    _check(cfg.report.qualitative_variant in cfg.variants, "report.qualitative_variant",
           f"one of the variants {list(cfg.variants)}", cfg.report.qualitative_variant)
    if check_root:
        _check(Path(cfg.data.root).is_dir(), "data.root", "an existing directory", cfg.data.root)


def from_container(raw: Any, source: str = "params.yaml") -> Config:
    """Merge a plain mapping into the typed schema (unknown keys and wrong types are errors)."""
    try:
        merged = OmegaConf.merge(OmegaConf.structured(Config), raw)
        cfg = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or "?"
        reason = str(exc).splitlines()[0]
        if key == "data.root":
            reason += " (set it to the dataset folder: -S data.root=/path/to/PASCAL3D+_release1.1)"
        raise ConfigError(f"{source}: bad key '{key}': {reason}") from None
    assert isinstance(cfg, Config)
    return cfg


def load_params(path: str | Path = "params.yaml", check_root: bool = False) -> Config:
    """Load and validate ``params.yaml``; raises :class:`ConfigError` with a one-line message."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: not found (run from the project root, or compose conf/ first)")
    cfg = from_container(OmegaConf.load(path), str(path))
    validate(cfg, check_root=check_root)
    return cfg


def to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain Python data (for logging and checkpoints)."""
    return dataclasses.asdict(cfg)


def embedding_from_argv(argv: list[str], script: str) -> str:
    """The one argument of a Stage I stage script, checked to be an embedding (one of
    ``EMBEDDING_KINDS``)."""
    if len(argv) != 2 or argv[1] not in EMBEDDING_KINDS:
        raise ConfigError(f"usage: {script} EMBEDDING with EMBEDDING in {EMBEDDING_KINDS}, "
                          f"got {argv[1:]}")
    return argv[1]


def variant_of(cfg: Config, variant: str) -> Variant:
    """The row of ``variant`` in ``variants``, or a ConfigError listing the known variants."""
    if variant not in cfg.variants:
        raise ConfigError(f"params.yaml: 'variants' has no variant {variant!r} "
                          f"(known: {sorted(cfg.variants)})")
    return cfg.variants[variant]
