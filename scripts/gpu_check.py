"""A prepared GPU check: the ``paper`` profile's networks on the CUDA device present.

Trains, for ``--steps`` steps each (after 10 warm-up steps), the Stage II regression network
(the profile's backbone and image size, the ``full-b32`` head) and the Stage I embedding network
(32^3 volumes), forward, backward and AdamW step under the precision ``device.precision`` resolves
to, channels-last, with random inputs on the device (no data loading). Prints images/s and
volumes/s, the peak GPU memory of each, the precision used, and a projection of one epoch and of
the profile's whole training wall time (shared initialisation at the Stage II rate, both embeddings
and the seven variants) from those rates alone. Where CUDA is absent it prints one line to stderr and exits 1.

Run: `python scripts/gpu_check.py [--steps 300] [--instances N]` (or `make gpu-check`).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from shapepose.compose import compose_params
from shapepose.models.embedding import EmbeddingNet
from shapepose.models.regression import RegressionNet, RegressorSpec
from shapepose.runtime import autocast, resolve_dtype

ROOT = Path(__file__).resolve().parents[1]
N_SHAPES = 79          # CAD models of the 12 PASCAL3D+ categories
WARMUP = 10


def rate(step: Callable[[], None], batch: int, steps: int) -> tuple[float, float]:
    """Samples per second of ``step()`` over ``steps`` steps and its peak memory in GiB."""
    for _ in range(WARMUP):
        step()
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    tic = time.perf_counter()
    for _ in range(steps):
        step()
    torch.cuda.synchronize()
    return batch * steps / (time.perf_counter() - tic), torch.cuda.max_memory_allocated() / 2 ** 30


def training_step(model: torch.nn.Module, inputs: torch.Tensor,
                  dtype: torch.dtype | None) -> Callable[[], None]:
    """One training step of ``model`` on ``inputs`` (a sum of squared outputs as the loss)."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    device = inputs.device

    def step() -> None:
        with autocast(device, dtype):
            out = model(inputs)
        loss = sum(v.float().square().mean() for v in out.values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per network")
    parser.add_argument("--instances", type=int, default=0,
                        help="training instances per epoch (default: synth.train_images x "
                             "(1 + max_objects) / 2 x (1 - val_fraction))")
    args = parser.parse_args()
    if not torch.cuda.is_available():
        sys.exit("error: gpu_check: no CUDA device (torch.cuda.is_available() is False); "
                 "run it on a machine with an NVIDIA GPU")
    p = compose_params(["profile=paper"], conf_dir=ROOT / "conf")
    r, e, s = p["regressor"], p["embedding"], p["synth"]
    device = torch.device("cuda", 0)
    dtype = resolve_dtype(p["device"]["precision"], device)
    torch.backends.cudnn.benchmark = True
    variant = p["variants"]["full-b32"]
    n_t = r["translation_bins"] ** 3

    spec = RegressorSpec(r["backbone"], variant["embedding"], N_SHAPES, variant["bins"], n_t)
    net = RegressionNet(spec).to(device, memory_format=torch.channels_last)
    images = torch.randn(r["batch_size"], 3, r["image_size"], r["image_size"], device=device
                         ).contiguous(memory_format=torch.channels_last)
    images_s, images_gib = rate(training_step(net, images, dtype), r["batch_size"], args.steps)
    del net, images
    torch.cuda.empty_cache()

    emb = EmbeddingNet("disentangled", N_SHAPES, e["bins"], e["dim"]).to(device)
    volumes = (torch.rand(e["batch_size"], 1, 32, 32, 32, device=device) > 0.9).float()
    volumes_s, volumes_gib = rate(training_step(emb, volumes, dtype), e["batch_size"], args.steps)

    instances = args.instances or int(s["train_images"] * (1 + s["max_objects"]) / 2
                                      * (1 - r["val_fraction"]))
    stage_ii = instances / images_s
    stage_i = e["samples_per_epoch"] / volumes_s
    total = (p["pretrain"]["epochs"] * stage_ii + e["epochs"] * stage_i * 2
             + r["epochs"] * stage_ii * len(p["variants"]))
    print(f"device: {torch.cuda.get_device_name(device)} (torch {torch.__version__}, CUDA "
          f"{torch.version.cuda}); precision {'fp32' if dtype is None else str(dtype).split('.')[-1]}"
          f" (device.precision = {p['device']['precision']})")
    print(f"Stage II {r['backbone']} {r['image_size']} px, batch {r['batch_size']}: "
          f"{images_s:,.0f} images/s, peak {images_gib:.2f} GiB ({args.steps} steps)")
    print(f"Stage I 32^3 volumes, batch {e['batch_size']}: {volumes_s:,.0f} volumes/s, "
          f"peak {volumes_gib:.2f} GiB ({args.steps} steps)")
    print(f"one epoch: Stage II {stage_ii / 60:.1f} min ({instances:,} instances), Stage I "
          f"{stage_i / 60:.1f} min ({e['samples_per_epoch']:,} volumes)")
    print(f"paper profile, training only, one GPU: {total / 3600:.1f} h ({r['epochs']} epochs x "
          f"{len(p['variants'])} variants, {e['epochs']} epochs x 2 embeddings, "
          f"{p['pretrain']['epochs']} pretrain epochs; network steps only, no data loading)")


if __name__ == "__main__":
    main()
