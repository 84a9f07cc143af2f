"""The GPU pool of experiments run side by side (``dvc queue start -j N``), on CPU: processes claim
different GPUs through the lock files, a claim waits while none is free and takes the GPU a finished
process released, the claim follows ``CUDA_VISIBLE_DEVICES`` and the pool is the parent repository's
(``DVC_ROOT``) for a queued experiment running in a copy; and ``scripts/gpu_check.py`` fails in one
line where CUDA is absent."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from scripts_module import load_script
from shapepose.runtime import claim_gpus, gpu_pool_dir, visible_gpus

CLAIM = ("import sys, time; from pathlib import Path; from shapepose.runtime import claim_gpus; "
         "print(*claim_gpus(int(sys.argv[1]), sys.argv[2].split(','), Path(sys.argv[3]), 0.05), "
         "flush=True); time.sleep(float(sys.argv[4]))")


def _claim(count: int, names: str, pool: Path, hold_s: float) -> subprocess.Popen:
    """A process that claims ``count`` of ``names``, prints their positions and holds them."""
    return subprocess.Popen([sys.executable, "-c", CLAIM, str(count), names, str(pool), str(hold_s)],
                            stdout=subprocess.PIPE, text=True)


def test_side_by_side_processes_claim_different_gpus(tmp_path: Path) -> None:
    first = _claim(1, "0,1,2", tmp_path, 30)
    second = _claim(2, "0,1,2", tmp_path, 30)
    try:
        a = first.stdout.readline().split()
        b = second.stdout.readline().split()
        assert len(a) == 1 and len(b) == 2 and not set(a) & set(b)
        assert sorted(a + b) == ["0", "1", "2"]
        assert "pid" in (tmp_path / f"gpu-{a[0]}.lock").read_text()   # the holder is named
    finally:
        first.kill()
        second.kill()


def test_a_claim_waits_for_a_released_gpu(tmp_path: Path) -> None:
    holder = _claim(1, "0", tmp_path, 30)
    assert holder.stdout.readline().split() == ["0"]
    waiter = _claim(1, "0", tmp_path, 0)
    time.sleep(0.5)
    assert waiter.poll() is None                     # still waiting: the only GPU is held
    holder.kill()                                    # the kernel drops the lock, SIGKILL or not
    holder.wait()
    out, _ = waiter.communicate(timeout=30)
    assert out.split()[-1] == "0"


def test_claims_outside_a_project_and_beyond_the_visible_gpus(tmp_path: Path) -> None:
    assert claim_gpus(2, ["4", "5", "6"], None) == [0, 1]
    with pytest.raises(ValueError, match="3 GPUs wanted, 2 visible"):
        claim_gpus(3, ["0", "1"], tmp_path)


def test_the_pool_is_the_parent_repositorys(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / ".dvc").mkdir()
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    assert gpu_pool_dir() == tmp_path / ".dvc/tmp/gpus"
    monkeypatch.setenv("DVC_ROOT", str(tmp_path / "no_project"))
    assert gpu_pool_dir() is None


def test_gpus_are_named_as_cuda_visible_devices_names_them(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("torch.cuda.device_count", lambda: 2)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3, 5")
    assert visible_gpus() == ["3", "5"]
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES")
    assert visible_gpus() == ["0", "1"]


def test_the_gpu_check_fails_in_one_line_without_cuda(monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Its ``main`` as the command line runs it, in this process with CUDA hidden from torch (a
    subprocess would spend its time importing torch)."""
    gpu_check = load_script("gpu_check")
    monkeypatch.setattr(sys, "argv", ["gpu_check.py"])
    monkeypatch.setattr(gpu_check.torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as stop:
        gpu_check.main()
    assert stop.value.code == ("error: gpu_check: no CUDA device (torch.cuda.is_available() is "
                               "False); run it on a machine with an NVIDIA GPU")
    assert capsys.readouterr().out == ""
