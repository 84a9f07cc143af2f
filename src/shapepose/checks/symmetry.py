"""Are Stage I's front/back flips a failure of the pose head, or a symmetry of its input?

For each category, printed as a Markdown table:

- how much of each CAD model's 32³ occupancy a half turn about the model's up axis (CAD z, the
  azimuth axis) maps onto itself: the IoU of the voxel grid with its half-turned copy, the mean
  over the category's models (1 = the volume cannot tell the two poses apart); and the same for
  the half turns about the other two axes, for comparison;
- the committed Stage I network's pose-head median error on its own held-out rotated volumes (the
  samples behind `metrics/embedding/<embedding>.json`'s `pose_per_category`, which it
  reproduces), and the median error when a prediction half a turn about the up axis from the truth
  also counts as right: min(err(R̂, R), err(R̂, R·Rz(π))), since the volume of R·M is that of
  R·Rz(π)·M when M is symmetric under Rz(π).

Run after `dvc repro`: `shapepose check symmetry [--embedding disentangled]`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from shapepose.checks.workspace import CheckError
from shapepose.config import load_params
from shapepose.data.voxels import VolumeRotator, iou
from shapepose.geometry.bins import RotationCodec
from shapepose.geometry.rotations import geodesic_deg, rot_z
from shapepose.geometry.so3_grid import read_bins
from shapepose.runtime import resolve_dtype, select_device, set_threads
from shapepose.train.embedding import evaluation_samples, load_embedding_net, run_network

# Half turns of a grid indexed [ix, iy, iz] and centred on the model origin: each flips two axes.
HALF_TURNS = {"z (up)": (0, 1), "x": (1, 2), "y": (0, 2)}
VOXELS = Path("data/voxels")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--embedding", default="disentangled", choices=["disentangled", "entangled"],
                        help="the Stage I network (one of params.yaml's embedding.kinds)")


def half_turn_iou(grids: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    """IoU of each (D, D, D) grid with itself turned half a turn (the two ``axes`` reversed)."""
    return np.array([iou(g, np.flip(g, axis=axes)) for g in grids])


def run(args: argparse.Namespace) -> None:
    cfg = load_params(Path("params.yaml"))
    if args.embedding not in cfg.embedding.kinds:
        raise CheckError(f"--embedding {args.embedding}: not trained by this project "
                         f"(embedding.kinds: {list(cfg.embedding.kinds)})")
    set_threads(cfg.device.workers)
    device = select_device()
    models = json.loads((VOXELS / "models.json").read_text())
    categories = np.array([m["category"] for m in models])
    grids = np.load(VOXELS / "voxels.npy").astype(bool)
    ious = {name: half_turn_iou(grids, axes) for name, axes in HALF_TURNS.items()}

    e = cfg.embedding
    model = load_embedding_net(f"models/embedding/{args.embedding}/model.pt", device)
    rotator = VolumeRotator.load(VOXELS / "samples.npz", device)
    codec = RotationCodec(read_bins("data/bins", e.bins), cfg.bins.alpha, cfg.bins.beta_deg).to(device)
    ids, R = evaluation_samples(rotator.n_shapes, e.eval_samples, cfg.seed)
    out = run_network(model, rotator, ids, R, device, resolve_dtype(cfg.device.precision, device))
    R_pred = codec.decode(out["bin_logits"].to(device), out["sixd"].to(device))[0].cpu().double().numpy()
    R_true = R.double().numpy()
    err = geodesic_deg(R_pred, R_true)
    err_flip = np.minimum(err, geodesic_deg(R_pred, R_true @ rot_z(np.pi)))

    names = categories[ids.numpy()]
    print(f"Stage I ({args.embedding}) on {len(ids)} held-out rotated volumes; half-turn IoU: mean "
          f"over each category's models of the 32³ occupancy against its half-turned copy.\n")
    print("| category | models | IoU, half turn about z (up) | about x | about y | pose MedErr | "
          "MedErr, a half turn about z counted right |")
    print("|---|---|---|---|---|---|---|")
    for category in dict.fromkeys(categories):
        in_cat, rows = categories == category, names == category
        print(f"| {category} | {int(in_cat.sum())} | "
              + " | ".join(f"{ious[name][in_cat].mean():.3f}" for name in HALF_TURNS)
              + f" | {np.median(err[rows]):.1f}° | {np.median(err_flip[rows]):.1f}° |")
    print(f"| **all** | {len(models)} | "
          + " | ".join(f"{ious[name].mean():.3f}" for name in HALF_TURNS)
          + f" | {np.median(err):.1f}° | {np.median(err_flip):.1f}° |")
