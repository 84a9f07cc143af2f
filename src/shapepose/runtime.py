"""Device, precision, seeding and threads: one code path for CPU and CUDA; the project's GPU pool.

Precision. ``precision = auto`` (the profiles' setting) is bf16 autocast where the hardware runs
bf16: CUDA with bf16 support (fp16 on older GPUs) and CPUs with AMX or AVX512-BF16, where it is the
faster (about 2x for the ResNets on the Intel CPU with AMX). Elsewhere (AMD Zen 3, Intel before
Cooper Lake) PyTorch emulates bf16 an order of magnitude slower than fp32 (``python
benchmarks/bench_backbones.py --precision fp32``, then ``--precision bf16``), so ``auto`` is fp32
there. ``bf16`` asks for bf16 whatever the hardware; ``fp32`` turns autocast off.

GPU pool. Experiments run side by side (``dvc queue start -j N``) are separate processes that DVC
tells nothing about GPUs: it gives each queue worker a serial number only in the worker's own
command line, and sets no variable per worker. What it does set for every stage command is
``DVC_ROOT``, and for a queued experiment (which runs in a copy under ``.dvc/tmp/exps/``) it points
at the parent repository (``dvc/repo/experiments/queue/base.py``). So a process that wants GPUs
claims free ones from a pool of lock files under ``$DVC_ROOT/.dvc/tmp/gpus/``, shared by all the
workers of a repository: one ``flock`` per GPU, held until the process exits (the kernel releases
it however the process ends, SIGKILL included).
"""

from __future__ import annotations

import fcntl
import functools
import os
import random
import sys
import time
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import IO

import numpy as np
import torch

GPU_POOL = Path(".dvc/tmp/gpus")
POLL_S = 5.0
_HELD: list[IO[str]] = []    # the lock files of the GPUs this process claimed, open until it exits


def gpu_pool_dir() -> Path | None:
    """The GPU pool of this project: ``$DVC_ROOT/.dvc/tmp/gpus`` (the current folder when DVC_ROOT
    is unset, as in a stage script run by hand); None outside a DVC project."""
    root = Path(os.environ.get("DVC_ROOT", "."))
    return root / GPU_POOL if (root / ".dvc").is_dir() else None


def visible_gpus() -> list[str]:
    """This process's CUDA devices, named as ``CUDA_VISIBLE_DEVICES`` names them (their indices when
    it is unset). Counted through NVML, which leaves CUDA uninitialised."""
    count = torch.cuda.device_count()
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    names = [name.strip() for name in listed.split(",")] if listed else [str(k) for k in range(count)]
    return names[:count]


def claim_gpus(count: int, names: Sequence[str], pool: Path | None,
               poll_s: float = POLL_S) -> list[int]:
    """Positions in ``names`` (:func:`visible_gpus`) of ``count`` GPUs that no other process of the
    project holds, claimed until this process exits; waits while fewer are free. Without a pool
    (outside a DVC project) the first ``count``."""
    if count > len(names):
        raise ValueError(f"{count} GPUs wanted, {len(names)} visible ({', '.join(names) or 'none'})")
    if pool is None:
        return list(range(count))
    pool.mkdir(parents=True, exist_ok=True)
    waiting = False
    while True:
        taken: list[tuple[int, IO[str]]] = []
        for position, name in enumerate(names):
            lock = open(pool / f"gpu-{name}.lock", "a+")
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            taken.append((position, lock))
            if len(taken) == count:
                break
        if len(taken) == count:
            for _, lock in taken:
                lock.truncate(0)
                lock.write(f"pid {os.getpid()}: {os.environ.get('DVC_STAGE', ' '.join(sys.argv))}\n")
                lock.flush()
            _HELD.extend(lock for _, lock in taken)
            return [position for position, _ in taken]
        for _, lock in taken:
            lock.close()
        if not waiting:
            print(f"waiting for {count} free GPU(s) of {len(names)}; the holders are named in {pool}/",
                  flush=True)
            waiting = True
        time.sleep(poll_s)


@functools.cache
def _own_gpu() -> int:
    """The GPU of this process: GPU ``LOCAL_RANK`` for a torchrun worker (its launcher made the
    claimed GPUs visible), else one claimed from the pool; claimed once per process."""
    if "LOCAL_RANK" in os.environ:
        return int(os.environ["LOCAL_RANK"])
    return claim_gpus(1, visible_gpus(), gpu_pool_dir())[0]


def select_device() -> torch.device:
    """CUDA when present, else CPU (``SHAPEPOSE_DEVICE`` overrides, e.g. ``cpu``). On CUDA, the GPU
    of :func:`_own_gpu`, so that the stages of experiments run side by side use different GPUs."""
    forced = os.environ.get("SHAPEPOSE_DEVICE")
    if forced:
        return torch.device(forced)
    if not torch.cuda.is_available():
        return torch.device("cpu")
    index = _own_gpu()
    torch.cuda.set_device(index)
    return torch.device("cuda", index)


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, NumPy and torch; deterministic kernels on CPU. Returns a NumPy generator."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    return np.random.default_rng(seed)


def set_threads(workers: int) -> None:
    """Use ``workers`` intra-op threads (the machine's cores) for torch on CPU."""
    torch.set_num_threads(max(1, workers))


def cpu_has_bf16() -> bool:
    """Whether the CPU has bf16 instructions (AMX tiles or AVX512-BF16)."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def describe_cpu() -> str:
    """The instruction set PyTorch dispatches to on this CPU (``AVX2``, ``AVX512``, ...)."""
    return torch.backends.cpu.get_cpu_capability()


def resolve_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a precision setting (``auto``, ``bf16``, ``fp32``) on ``device``, or
    None for plain fp32."""
    if precision == "fp32":
        return None
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        return torch.float16 if precision == "auto" else None
    if device.type == "cpu" and precision == "auto" and not cpu_has_bf16():
        return None
    return torch.bfloat16


def dtype_name(dtype: torch.dtype | None) -> str:
    """What :func:`resolve_dtype` chose, as the logs name it: ``bf16``, ``fp16`` or ``fp32``."""
    return {torch.bfloat16: "bf16", torch.float16: "fp16", None: "fp32"}[dtype]


def autocast(device: torch.device, dtype: torch.dtype | None) -> AbstractContextManager:
    """Autocast context for ``dtype`` on ``device`` (a no-op for fp32)."""
    if dtype is None:
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)
