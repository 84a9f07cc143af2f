"""Device, precision and seeding: one code path for CPU and CUDA.

bf16 autocast is used on CPUs that support it (AMX makes it about 2x faster here) and on CUDA;
``precision = auto`` picks bf16 on CUDA with bf16 support and on CPU, fp32 otherwise.
"""

from __future__ import annotations

import contextlib
import os
import random

import numpy as np
import torch


def select_device() -> torch.device:
    """CUDA when present, else CPU (``SHAPEPOSE_DEVICE`` overrides, e.g. ``cpu``)."""
    forced = os.environ.get("SHAPEPOSE_DEVICE")
    if forced:
        return torch.device(forced)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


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


def resolve_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for a precision setting, or None for plain fp32."""
    if precision == "fp32":
        return None
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        return torch.float16 if precision == "auto" else None
    return torch.bfloat16


def autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    """Autocast context for ``dtype`` on ``device`` (a no-op for fp32)."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)

