"""Resumable checkpoints, written atomically and loaded with ``weights_only=True``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from shapepose.atomic import atomic_path


def save_checkpoint(path: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                    epoch: int, extra: dict[str, Any] | None = None) -> None:
    """Save model/optimizer state, the number of finished epochs and plain-data ``extra``."""
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "epoch": epoch,
        "extra": extra or {},
        "torch_rng": torch.get_rng_state(),
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path, model: torch.nn.Module | None = None,
                    optimizer: torch.optim.Optimizer | None = None,
                    map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint into ``model``/``optimizer`` (when given) and return the whole state."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt file here
        raise ValueError(f"{path}: not a readable shapepose checkpoint ({exc})") from None
    if model is not None:
        model.load_state_dict(state["model"])
    if optimizer is not None and state.get("optimizer") is not None:
        optimizer.load_state_dict(state["optimizer"])
    return state


CHECKPOINT_ROOT = Path("checkpoints")


def resume_path(stage: str, name: str) -> Path:
    """Where a stage keeps its resumable checkpoint: outside DVC's outs (which DVC clears before a
    stage runs), under ``checkpoints/<stage>/<name>.pt``."""
    return CHECKPOINT_ROOT / stage / f"{name}.pt"


def try_resume(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
               fingerprint: str) -> int:
    """Resume from ``path`` when it was written by a run with the same ``fingerprint`` (a digest of
    the settings and inputs); return the number of finished epochs (0 when starting afresh)."""
    if not path.is_file():
        return 0
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("extra", {}).get("fingerprint") != fingerprint:
        return 0
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["epoch"])
