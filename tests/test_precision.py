"""What ``device.precision`` means on each kind of device: ``auto`` is bf16 autocast only where the
hardware runs bf16, since PyTorch emulates it an order of magnitude slower than fp32 elsewhere."""

from __future__ import annotations

import pytest
import torch

from shapepose.runtime import cpu_has_bf16, dtype_name, resolve_dtype

CPU = torch.device("cpu")


def _cpu_with(monkeypatch: pytest.MonkeyPatch, amx: bool, avx512_bf16: bool) -> None:
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)


@pytest.mark.parametrize("amx,avx512_bf16,auto", [
    (True, False, torch.bfloat16), (False, True, torch.bfloat16), (False, False, None)])
def test_auto_is_bf16_on_a_cpu_only_with_bf16_instructions(
        monkeypatch: pytest.MonkeyPatch, amx: bool, avx512_bf16: bool, auto: torch.dtype | None) -> None:
    _cpu_with(monkeypatch, amx, avx512_bf16)
    assert cpu_has_bf16() is (amx or avx512_bf16)
    assert resolve_dtype("auto", CPU) is auto
    assert resolve_dtype("bf16", CPU) is torch.bfloat16       # asked for: given, emulated or not
    assert resolve_dtype("fp32", CPU) is None


def test_on_cuda_auto_falls_back_to_fp16_where_the_gpu_has_no_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    _cpu_with(monkeypatch, False, False)        # the host CPU does not matter for a CUDA device
    cuda = torch.device("cuda", 0)
    for supported, auto, bf16 in ((True, torch.bfloat16, torch.bfloat16), (False, torch.float16, None)):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda s=supported: s)
        assert resolve_dtype("auto", cuda) is auto
        assert resolve_dtype("bf16", cuda) is bf16
        assert resolve_dtype("fp32", cuda) is None


def test_the_logs_name_what_was_chosen() -> None:
    assert [dtype_name(d) for d in (torch.bfloat16, torch.float16, None)] == ["bf16", "fp16", "fp32"]


def test_auto_trains_in_the_dtype_it_names(monkeypatch: pytest.MonkeyPatch) -> None:
    """On a CPU without bf16 instructions an ``auto`` step computes in fp32 throughout."""
    from shapepose.runtime import autocast

    _cpu_with(monkeypatch, False, False)
    layer = torch.nn.Conv2d(3, 4, 3)
    with autocast(CPU, resolve_dtype("auto", CPU)):
        assert layer(torch.randn(1, 3, 8, 8)).dtype == torch.float32
    _cpu_with(monkeypatch, True, False)
    with autocast(CPU, resolve_dtype("auto", CPU)):
        assert layer(torch.randn(1, 3, 8, 8)).dtype == torch.bfloat16
