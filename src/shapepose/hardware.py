"""Whether this machine's CPU runs bf16 in hardware, which decides what bf16 autocast costs.

PyTorch runs bf16 autocast on any x86 CPU, but only AMX or AVX512-BF16 do its arithmetic in
hardware. Elsewhere (AMD Zen 3, Intel before Cooper Lake) oneDNN emulates it, and training is an
order of magnitude slower than in fp32: `python benchmarks/bench_backbones.py --precision bf16`
against `--precision fp32`. ``scripts/repro.py`` refuses such a run before any stage starts, and the
tests train in fp32 there.
"""

from __future__ import annotations

import torch


def cpu_has_bf16() -> bool:
    """Whether the CPU has bf16 instructions (AMX tiles or AVX512-BF16)."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def describe_cpu() -> str:
    """The instruction set PyTorch dispatches to on this CPU (``AVX2``, ``AVX512``, ...)."""
    return torch.backends.cpu.get_cpu_capability()
