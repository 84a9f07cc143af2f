"""Which loss terms shape the shared backbone, and do their gradients pull together?

Every Stage II term but the translation pair reaches the backbone through the predicted embedding
and the linear layer before it; all six meet at the pooled backbone feature, the one layer the
embedding, the classifier and the pose heads share, and whatever the embedding term does to pose
it does through the gradient it sends into the backbone. For each variant (default: every one in
`models/regressor/`) this check takes `--n` training objects (drawn seeded, in random order, no
augmentation, in batches of `regressor.batch_size` as a training step sees them, the network in
eval mode) and differentiates each weighted term
(`regressor.loss_weights`) separately at two places: the backbone feature (``feature``) and the
backbone's weights, all of them as one vector (``weights``, what the optimiser moves). It does so
twice: at the initialisation `train_regressor` starts from (the seeded heads on the `pretrain`
backbone) and for the committed trained model.

Printed, each a mean over the batches (g_t: a batch's gradient of term t, what one optimiser step
sees):

1. each term's value and its share of the gradient, ‖g_t‖ over the sum of the six norms;
2. cosines between the terms' gradients, ± their standard error over batches: the embedding term
   against the rotation terms (bin + delta) and against the shape term, and the shape term
   against the rotation terms.

A term whose share is small moves the backbone little whatever its loss says; a cosine near 0
means the term neither helps nor hinders the other, a negative one that it pulls against it.

`--json PATH` also writes them, ``{"objects", "variants": {variant: {state: {at: {"values",
"shares", "cosines"}}}}}`` (what `scripts/regime_study.py gradients` reads).

Run after `dvc repro`: `shapepose check gradients [--variants full-b32 noemb-b32] [--n 512]
[--json gradients.json]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from shapepose.atomic import atomic_path
from shapepose.checks.workspace import (MODELS, CheckError, Workspace, checked_variants,
                                        committed_workspace, read_embedding_targets)
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.models.regression import RegressionNet
from shapepose.runtime import seed_everything
from shapepose.train.batches import BatchMaker
from shapepose.train.pretrain import load_pretrained_backbone
from shapepose.train.regressor import LOSS_NAMES, ShapeRanking, compute_losses

PRETRAIN = Path("models/pretrain")
ROTATION = ("bin_r", "delta_r")
PAIRS = (("embed", "rotation"), ("embed", "cls"), ("cls", "rotation"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variants", nargs="+", help="default: every variant in models/regressor/")
    parser.add_argument("--n", type=int, default=512, help="training objects to differentiate on")
    parser.add_argument("--json", type=Path, help="also write the measurements to this file")


def initial_model(ws: Workspace, trained: TrainedRegressor) -> RegressionNet:
    """The network ``train_regressor`` starts from: heads drawn under ``seed``, the backbone of the
    ``pretrain`` stage (or ``regressor.pretrained_weights``, or none, as the params say)."""
    cfg = ws.cfg
    seed_everything(cfg.seed)
    backbone = load_pretrained_backbone(PRETRAIN, cfg.regressor.backbone) if cfg.pretrain.epochs else None
    model = RegressionNet(trained.model.spec, None if backbone is not None else cfg.regressor.pretrained_weights)
    if backbone is not None:
        model.backbone.load_state_dict(backbone)
    return model.to(ws.device).to(memory_format=torch.channels_last)


class BatchGradients:
    """Over batches, what one optimiser step sees: each term's value, its share of the six terms'
    gradient norms and the cosines of :data:`PAIRS` (``rotation``: the sum of the two rotation
    terms), one value a batch."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {name: [] for name in LOSS_NAMES}
        self.shares: dict[str, list[float]] = {name: [] for name in LOSS_NAMES}
        self.cosines: dict[tuple[str, str], list[float]] = {pair: [] for pair in PAIRS}

    def add(self, terms: dict[str, torch.Tensor], grads: dict[str, torch.Tensor]) -> None:
        grads = {**grads, "rotation": sum(grads[name] for name in ROTATION)}
        norms = {name: float(g.norm()) for name, g in grads.items()}
        total = sum(norms[name] for name in LOSS_NAMES)
        for name in LOSS_NAMES:
            self.values[name].append(float(terms[name].detach()))
            self.shares[name].append(norms[name] / total if total else 0.0)
        for a, b in PAIRS:
            scale = norms[a] * norms[b]
            self.cosines[a, b].append(float((grads[a] * grads[b]).sum()) / scale if scale else np.nan)


def mean_se(values: list[float]) -> list[float | None] | None:
    """``[mean, standard error]`` over batches (SE None for one batch; None where a term is
    absent, its cosines NaN)."""
    v = np.asarray(values, dtype=float)
    if not len(v) or np.isnan(v).any():
        return None
    return [float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None]


def term_gradients(model: RegressionNet, make: BatchMaker, rows: np.ndarray, ws: Workspace,
                   ranking: ShapeRanking | None) -> dict[str, BatchGradients]:
    """Each weighted term's gradient over ``rows`` at the backbone feature (``"feature"``) and at
    the backbone's weights (``"weights"``, all of them as one vector): see the module docstring.
    The network runs in eval mode (BatchNorm on its running statistics)."""
    cfg = ws.cfg
    weights = cfg.regressor.loss_weights
    measured = {"feature": BatchGradients(), "weights": BatchGradients()}
    features: list[torch.Tensor] = []
    params = [p for p in model.backbone.parameters() if p.requires_grad]
    model.eval()
    hook = model.backbone.register_forward_hook(lambda _m, _i, out: features.append(out))
    try:
        for start in range(0, len(rows), cfg.regressor.batch_size):
            batch = make(rows[start:start + cfg.regressor.batch_size], None)
            out = model(batch["images"])
            terms = compute_losses(out, batch, make.targets is not None, cfg.bins.bce_reduction, ranking)
            feature = features.pop()
            at_feature, at_weights = {}, {}
            for name, term in terms.items():
                weighted = getattr(weights, name) * term
                if weighted.requires_grad:
                    grads = torch.autograd.grad(weighted, [feature, *params], retain_graph=True,
                                                allow_unused=True)
                else:
                    grads = [None] * (1 + len(params))
                at_feature[name] = grads[0] if grads[0] is not None else torch.zeros_like(feature)
                at_weights[name] = torch.cat([(g if g is not None else torch.zeros_like(p)).flatten()
                                              for g, p in zip(grads[1:], params)])
            measured["feature"].add(terms, at_feature)
            measured["weights"].add(terms, at_weights)
    finally:
        hook.remove()
    return measured


def summary(batches: BatchGradients) -> dict:
    """What the tables and ``--json`` show of one measurement: each term's value and gradient
    share, and each pair's cosine, as ``[mean, SE]`` over batches (None where a term is absent)."""
    return {"values": {n: mean_se(v) for n, v in batches.values.items()},
            "shares": {n: mean_se(v) for n, v in batches.shares.items()},
            "cosines": {f"{a}|{b}": mean_se(v) for (a, b), v in batches.cosines.items()}}


def variant_gradients(ws: Workspace, variant: str, rows: np.ndarray) -> dict:
    """``{state: {at: summary}}`` of ``variant`` at its initialisation and trained."""
    model_dir = MODELS / variant
    if not (model_dir / "model.pt").is_file():
        raise CheckError(f"--variants {variant}: no {model_dir / 'model.pt'}; run `dvc repro`")
    trained = load_regressor(model_dir, ws.device)
    embedding = ws.cfg.variants[variant].embedding
    targets = read_embedding_targets(ws, embedding) if embedding != "none" else None
    ranking = (ShapeRanking.from_targets(targets, ws.cfg.regressor.triplet_margin, ws.device)
               if targets is not None and not trained.model.spec.classifier else None)
    make = BatchMaker(ws.data, trained.decoder.rotation, trained.decoder.translation, targets,
                      trained.image_size, 0.0, 0.0, ws.device)
    return {state: {at: summary(batches)
                    for at, batches in term_gradients(model, make, rows, ws, ranking).items()}
            for state, model in (("init", initial_model(ws, trained)), ("trained", trained.model))}


def cell(cosine: list[float | None] | None) -> str:
    """A cosine ± its standard error over batches; a dash where a term is absent."""
    if cosine is None:
        return "—"
    value, se = cosine
    return f"{value:+.3f}" + ("" if se is None else f" ± {se:.3f}")


def tables(measured: dict) -> str:
    """The two Markdown tables of ``{variant: {state: {at: summary}}}``."""
    shares = ["| variant | state | at | " + " | ".join(f"{n} (value)" for n in LOSS_NAMES) + " |",
              "|---|---|---|" + "---|" * len(LOSS_NAMES)]
    cosines = ["| variant | state | at | " + " | ".join(f"cos({a}, {b})" for a, b in PAIRS) + " |",
               "|---|---|---|" + "---|" * len(PAIRS)]
    for variant, states in measured.items():
        for state, places in states.items():
            for at, m in places.items():
                shares.append(f"| {variant} | {state} | {at} | " + " | ".join(
                    f"{m['shares'][n][0]:.1%} ({m['values'][n][0]:.3f})" for n in LOSS_NAMES) + " |")
                cosines.append(f"| {variant} | {state} | {at} | " + " | ".join(
                    cell(m["cosines"][f"{a}|{b}"]) for a, b in PAIRS) + " |")
    return "\n\n".join(f"{title}:\n\n" + "\n".join(lines) for title, lines in (
        ("Each term's share of the six terms' gradient norms (its value), mean over batches", shares),
        ("Cosines between the terms' gradients, mean over batches ± its standard error (rotation: "
         "bin_r + delta_r)", cosines))) + "\n"


def run(args: argparse.Namespace) -> None:
    ws = committed_workspace()
    cfg = ws.cfg
    variants = checked_variants(cfg, args.variants or sorted(p.parent.name
                                                            for p in MODELS.glob("*/model.pt")))
    if not variants:
        raise CheckError(f"no {MODELS}/<variant>/model.pt: run `dvc repro` first")
    rng = np.random.default_rng([cfg.seed, 13])
    rows = rng.choice(ws.train_rows, min(args.n, len(ws.train_rows)), replace=False)
    measured = {variant: variant_gradients(ws, variant, rows) for variant in variants}
    print(f"Gradients at the backbone feature and weights, {len(rows)} training objects, no "
          f"augmentation; loss weights {dataclasses.asdict(cfg.regressor.loss_weights)}.\n")
    print(tables(measured))
    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps({"objects": len(rows), "variants": measured}, indent=2) + "\n")
