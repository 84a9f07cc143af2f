"""Online voxel rotation: the point-scatter VolumeRotator against trilinear / nearest
``grid_sample`` of the canonical grid, in volumes/s and fidelity (IoU against voxelizing the rotated
mesh directly), and both against the embedding network's training step (fp32; bf16; bf16 with the
stock ``nn.MaxPool3d``, which CPU autocast runs in fp32: what ``ExactMaxPool3d`` saves; bf16 with a
stock ``nn.Conv3d`` first layer: what ``SpaceToDepthConv3d`` saves) and forward pass, each in the
contiguous and the channels-last 3D memory layout.

Run: ``.venv/bin/python benchmarks/bench_voxel_rotation.py [--batches 10] [--threads 2]``.
Uses the SynthPascal CAD database (built in memory, no pipeline run needed).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from shapepose.categories import CATEGORIES
from shapepose.data.voxels import VolumeRotator, iou, voxelize_mesh, voxelize_models
from shapepose.geometry.bins import RotationCodec
from shapepose.geometry.rotations import random_rotations
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.losses import rotation_bin_loss, rotation_delta_loss, shape_loss
from shapepose.models.embedding import EmbeddingNet, ExactMaxPool3d, SpaceToDepthConv3d
from shapepose.synth.cad import build_database
from shapepose.train.schedule import make_optimizer
from shapepose.runtime import autocast


def grid_sample_rotate(grids: torch.Tensor, ids: torch.Tensor, R: torch.Tensor,
                       mode: str) -> torch.Tensor:
    """Baseline: output voxel centre p samples the canonical grid at R^T p."""
    D = grids.shape[-1]
    axis = (torch.arange(D, dtype=torch.float32) + 0.5) / D * 2 - 1
    centres = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    src = centres @ R  # rows: (R^T p)^T = p^T R
    grid = src.flip(-1).view(len(ids), D, D, D, 3)  # grid_sample wants (x=W, y=H, z=D) = (iz, iy, ix)
    out = F.grid_sample(grids[ids], grid, mode=mode, align_corners=False)
    return (out > 0.5).float()


# The memory layouts of the 3D convolutions: the stages run the first.
LAYOUTS = {"contiguous": torch.contiguous_format, "channels_last_3d": torch.channels_last_3d}


def training_step(net: EmbeddingNet, x: torch.Tensor, dtype: torch.dtype | None, ids: torch.Tensor,
                  labels: torch.Tensor, deltas: torch.Tensor):
    """One AdamW step of ``net`` on the batch ``x`` (autocast to ``dtype``), as Stage I trains."""
    opt = make_optimizer(net, lr=1e-4, weight_decay=0.0)

    def step() -> None:
        with autocast(torch.device("cpu"), dtype):
            out = net(x)
        loss = (shape_loss(out["shape_logits"], ids) + rotation_bin_loss(out["bin_logits"], labels)
                + rotation_delta_loss(out["sixd"], deltas, labels))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return step


def rate(fn, batches: int, batch: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(batches):
        fn()
    return batches * batch / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=10)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--fidelity", type=int, default=48, help="(model, rotation) pairs for IoU")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = [m for c in build_database(list(CATEGORIES)).values() for m in c]
    meshes = [m.mesh() for m in models]
    start = time.perf_counter()
    grids, _, samples = voxelize_models(meshes)
    print(f"voxelize {len(meshes)} models: {time.perf_counter() - start:.1f} s, "
          f"samples per model mean {np.mean([len(s) for s in samples]):.0f} max "
          f"{max(len(s) for s in samples)}")
    rotator = VolumeRotator(samples)
    canonical = torch.as_tensor(grids, dtype=torch.float32)[:, None]
    rng = np.random.default_rng(0)
    ids = torch.as_tensor(rng.integers(0, len(meshes), args.batch))
    R = torch.as_tensor(random_rotations(args.batch, rng), dtype=torch.float32)

    methods = {
        "point scatter (VolumeRotator)": lambda i, r: rotator(i, r),
        "grid_sample trilinear": lambda i, r: grid_sample_rotate(canonical, i, r, "bilinear"),
        "grid_sample nearest": lambda i, r: grid_sample_rotate(canonical, i, r, "nearest"),
    }
    fid_ids = np.arange(args.fidelity) % len(meshes)
    fid_R = random_rotations(args.fidelity, rng)
    refs = []
    for k, Rk in zip(fid_ids, fid_R):
        T = np.eye(4)
        T[:3, :3] = Rk
        refs.append(voxelize_mesh(meshes[k].copy().apply_transform(T)))
    rates = {}
    print(f"\n{'method':32s} {'volumes/s':>10s} {'IoU mean':>9s} {'IoU min':>8s}")
    for name, fn in methods.items():
        rates[name] = rate(lambda: fn(ids, R), args.batches, args.batch)
        out = fn(torch.as_tensor(fid_ids), torch.as_tensor(fid_R, dtype=torch.float32))
        ious = [iou(o[0].numpy() > 0, ref) for o, ref in zip(out, refs)]
        print(f"{name:32s} {rates[name]:10.0f} {np.mean(ious):9.3f} {np.min(ious):8.3f}")

    bins = rotation_bins(32, "hopf")
    codec = RotationCodec(bins)
    volume = rotator(ids, R)
    labels, deltas = codec.encode(R)
    scatter = rates["point scatter (VolumeRotator)"]
    print(f"\n{'embedding network (batch %d)' % args.batch:62s} {'volumes/s':>10s} {'rotation share':>15s}")
    steps = (("fp32", None, ""), ("bf16 autocast", torch.bfloat16, ""),
             ("bf16 autocast, fp32 max-pool", torch.bfloat16, "pool"),
             ("bf16 autocast, stock strided conv1", torch.bfloat16, "conv1"))
    for layout, memory_format in LAYOUTS.items():
        x = volume.contiguous(memory_format=memory_format)
        step_fns = {}
        for label, dtype, stock in steps:
            torch.manual_seed(0)
            net = EmbeddingNet("disentangled", len(meshes), 32, dropout=False,  # as the cpu profile
                               pose_hidden=512)
            if stock == "pool":  # nn.MaxPool3d, which CPU autocast runs in fp32 (ExactMaxPool3d's reason)
                assert isinstance(net.trunk[5], ExactMaxPool3d)
                net.trunk[5] = torch.nn.MaxPool3d(2)
            if stock == "conv1":  # the same weights in oneDNN's strided one-channel kernel
                assert isinstance(net.trunk[0], SpaceToDepthConv3d)
                conv = torch.nn.Conv3d(1, 32, kernel_size=5, stride=2)
                conv.load_state_dict(net.trunk[0].state_dict())
                net.trunk[0] = conv
            net = net.to(memory_format=memory_format)
            step_fns[label] = training_step(net, x, dtype, ids, labels, deltas)
        # Interleaved rounds, each step's best: the host's speed drifts within minutes.
        best = {label: 0.0 for label in step_fns}
        for _ in range(3):
            for label, step in step_fns.items():
                best[label] = max(best[label], rate(step, args.batches, args.batch))
        for label, step_rate in best.items():
            print(f"{'training step, ' + label + ', ' + layout:62s} {step_rate:10.0f} "
                  f"{step_rate / scatter:14.1%}")
        net.eval()
        with torch.no_grad():
            forward_rate = rate(lambda: net(x), args.batches, args.batch)
        print(f"{'forward (eval, fp32), ' + layout:62s} {forward_rate:10.0f} {forward_rate / scatter:14.1%}")
    print("\nrotation share = time to rotate a batch (point scatter) / time of one step; "
          "train_embedding and embed_targets run channels_last_3d")


if __name__ == "__main__":
    main()
