"""Data-parallel training over several processes (PyTorch DDP), started through torchrun.

Launch. ``device.nproc`` > 1 makes a training stage script run itself again as that many torchrun
workers (:func:`data_parallel`), so ``dvc repro`` and ``dvc exp run -S device.nproc=4`` need no other
command; ``torchrun --nproc-per-node=N stages/<script>.py ...`` starts the workers directly. On CUDA
the launcher first claims N GPUs of the project's pool (:func:`shapepose.runtime.claim_gpus`) and
makes only those visible to its workers. NCCL between GPUs, gloo on CPU.

Equivalence with one process. Every rank draws the same epoch order and augmentation from
(seed, epoch) and rank r of W trains on rows r, r + W, ... of each global batch (:attr:`Ranks.part`),
so W ranks with a global batch B see what one process with batch B sees. A loss term that is a mean
over a rank's shard is weighted by W·n_r/n (:meth:`Ranks.weights`, n_r and n the counts the mean runs
over on the rank and in the global batch), so that DDP's average of the ranks' gradients is the
gradient of the global batch's mean. BatchNorm statistics are the global batch's too: torch's
SyncBatchNorm on CUDA, :class:`RankSyncedBatchNorm` on CPU, where torch's does not run. The weights
of W ranks then equal one process's up to float rounding (summation order), not bit for bit.

Rank 0 alone validates, logs, writes checkpoints and outputs and prints (the others' stdout is
discarded; their errors still reach stderr); the others wait for it at :meth:`Ranks.barrier`.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import os
import signal
import sys
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from shapepose.runtime import claim_gpus, gpu_pool_dir, select_device, set_threads, visible_gpus

PR_SET_PDEATHSIG = 1   # <sys/prctl.h>


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes: ``rank`` of ``world``, on ``device``."""

    rank: int
    world: int
    device: torch.device

    @property
    def main(self) -> bool:
        """Rank 0: the one that validates, logs and writes."""
        return self.rank == 0

    @property
    def part(self) -> slice:
        """This rank's rows of a global batch: ``rank``, ``rank + world``, ..."""
        return slice(self.rank, None, self.world)

    def wrap(self, model: nn.Module) -> nn.Module:
        """``model`` with synchronised BatchNorm, inside DDP (``model`` itself for one process). The
        BatchNorm layers are replaced in place by layers sharing their parameters and buffers, so
        ``model.state_dict()`` stays what one process saves."""
        if self.world == 1:
            return model
        synced = nn.SyncBatchNorm if self.device.type == "cuda" else RankSyncedBatchNorm
        model = _with_batchnorm(model, synced)
        return DistributedDataParallel(model, device_ids=[self.device.index]
                                       if self.device.type == "cuda" else None)

    def total(self, values: torch.Tensor) -> torch.Tensor:
        """The sum of ``values`` over the ranks (``values`` itself for one process)."""
        if self.world == 1:
            return values
        values = values.clone()
        dist.all_reduce(values)
        return values

    def weights(self, counts: torch.Tensor) -> torch.Tensor:
        """W·n_r/n for this rank's counts n_r (float, one per kind of mean): the factors that turn
        per-shard means into shares of the global batch's mean under DDP's gradient average
        (exactly 1 for one process)."""
        return counts * self.world / self.total(counts)

    def barrier(self) -> None:
        """Wait until every rank is here (e.g. while rank 0 validates and writes)."""
        if self.world > 1:
            dist.barrier()


def weighted(term: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``term * weight``, and 0 for a rank whose shard of the batch is empty (weight 0), whose mean
    over nothing is NaN; its gradients are zero either way."""
    return torch.where(weight > 0, term * weight, 0.0)


class _SumOverRanks(torch.autograd.Function):
    """All-reduce (sum) in the forward pass and, for the gradient, in the backward pass."""

    @staticmethod
    def forward(ctx: object, values: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        values = values.clone()
        dist.all_reduce(values)
        return values

    @staticmethod
    def backward(ctx: object, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        grad = grad.clone()
        dist.all_reduce(grad)
        return grad


class RankSyncedBatchNorm(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of the whole global batch, for CPU ranks
    (gloo): torch's SyncBatchNorm runs on GPUs only. Mean, then variance of the centred values (two
    passes, as exact as one process's), from per-rank sums summed over the ranks by an autograd
    function; the running statistics are updated as :class:`torch.nn.BatchNorm2d` updates them.
    Evaluation mode is plain BatchNorm2d."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return super().forward(x)
        dims = [0, 2, 3]
        values = x.float()
        local = torch.cat([values.sum(dims), values.new_tensor([values.numel() // values.shape[1]])])
        sums = _SumOverRanks.apply(local)
        count = sums[-1]
        mean = sums[:-1] / count
        centred = values - mean.view(1, -1, 1, 1)
        var = _SumOverRanks.apply(centred.square().sum(dims)) / count
        y = centred * torch.rsqrt(var + self.eps).view(1, -1, 1, 1)
        if self.affine:
            y = y * self.weight.view(1, -1, 1, 1) + self.bias.view(1, -1, 1, 1)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                momentum = (self.momentum if self.momentum is not None
                            else 1.0 / float(self.num_batches_tracked))
                self.running_mean.mul_(1 - momentum).add_(mean, alpha=momentum)
                self.running_var.mul_(1 - momentum).add_(var * count / (count - 1), alpha=momentum)
        return y.to(x.dtype)


def _with_batchnorm(module: nn.Module, kind: type[nn.modules.batchnorm._BatchNorm]) -> nn.Module:
    """``module`` with every BatchNorm layer replaced by a ``kind`` sharing its parameters and
    buffers (in place, except for a BatchNorm ``module`` itself)."""
    if isinstance(module, nn.modules.batchnorm._BatchNorm) and not isinstance(module, kind):
        layer = kind(module.num_features, module.eps, module.momentum, module.affine,
                     module.track_running_stats)
        layer.weight, layer.bias = module.weight, module.bias
        layer.running_mean, layer.running_var = module.running_mean, module.running_var
        layer.num_batches_tracked = module.num_batches_tracked
        return layer.train(module.training)
    for name, child in module.named_children():
        module.add_module(name, _with_batchnorm(child, kind))
    return module


def is_worker() -> bool:
    """Whether this process was started by torchrun (which sets LOCAL_RANK and WORLD_SIZE)."""
    return "LOCAL_RANK" in os.environ and "WORLD_SIZE" in os.environ


def torchrun_args(nproc: int, argv: list[str]) -> list[str]:
    """torchrun's arguments that run ``argv`` (a script and its arguments) as ``nproc`` workers on
    this machine, on a free port (``--standalone``: experiments side by side do not collide)."""
    return ["--standalone", "--nnodes=1", f"--nproc-per-node={nproc}", *argv]


def _launch(nproc: int, workers: int) -> int:
    """Run this script again as ``nproc`` torchrun workers (torchrun's agent in this process, which
    stops the workers when it is interrupted or terminated) and return their exit status."""
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import get_args_parser, run

    if torch.cuda.is_available() and not os.environ.get("SHAPEPOSE_DEVICE"):
        names = visible_gpus()
        claimed = claim_gpus(nproc, names, gpu_pool_dir())
        os.environ["CUDA_VISIBLE_DEVICES"] = ",".join(names[k] for k in claimed)
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, workers // nproc)))
    print(f"{sys.argv[0]}: running as {nproc} torchrun workers", flush=True)
    try:
        run(get_args_parser().parse_args(torchrun_args(nproc, sys.argv)))
    except ChildFailedError as exc:
        rank, failure = exc.get_first_failure()
        print(f"error: {sys.argv[0]}: rank {rank} of {nproc} failed with exit status "
              f"{failure.exitcode} (its message is above)", file=sys.stderr)
        return failure.exitcode if failure.exitcode > 0 else 1
    return 0


def _die_with_parent() -> None:
    """On Linux, have the kernel SIGKILL this worker when its parent (torchrun's agent) dies:
    torchrun starts workers in sessions of their own, so a launcher killed with SIGKILL (by DVC, by
    a user) would otherwise leave them training and writing on."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:    # the parent died before the request took effect
            os._exit(1)


@functools.cache
def _join() -> Ranks:
    """Join the process group of this torchrun worker (once per process)."""
    _die_with_parent()
    device = select_device()
    if device.type == "cuda":
        dist.init_process_group("nccl", device_id=device)
    else:
        dist.init_process_group("gloo")
    atexit.register(dist.destroy_process_group)
    ranks = Ranks(dist.get_rank(), dist.get_world_size(), device)
    if not ranks.main:
        sys.stdout = open(os.devnull, "w")
    return ranks


def data_parallel(nproc: int, workers: int) -> Ranks:
    """This training process's place among its ranks, with torch's threads set to its share of the
    ``workers`` cores. In a torchrun worker: its rank in the process group. Otherwise, with
    ``nproc`` > 1: runs this script again as ``nproc`` workers and exits with their status (it never
    returns); with ``nproc`` = 1: the only rank."""
    if is_worker():
        ranks = _join()
    elif nproc > 1:
        sys.exit(_launch(nproc, workers))
    else:
        ranks = Ranks(0, 1, select_device())
    set_threads(max(1, workers // ranks.world))
    return ranks
