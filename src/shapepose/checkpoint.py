"""Model files and resumable checkpoints: written atomically and byte-deterministically, loaded with
``weights_only=True``.

``torch.save`` to a path names the zip archive inside the file after that path, and the atomic
writer's temporary path is random; saving into an open file handle names it ``archive`` instead, so
equal states give equal bytes (and equal ``dvc.lock`` hashes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from shapepose.atomic import atomic_path
from shapepose.errors import DataError

CHECKPOINT_ROOT = Path("checkpoints")


def save_state(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save`` of plain data and tensors, atomically, with bytes that depend only on ``state``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        torch.save(state, fh)


def save_checkpoint(path: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                    epoch: int, extra: dict[str, Any] | None = None) -> None:
    """Save model/optimizer state, the number of finished epochs, the torch RNG state and plain-data
    ``extra``."""
    save_state(path, {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "epoch": epoch,
        "extra": extra or {},
        "torch_rng": torch.get_rng_state(),
    })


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
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{path}: not a readable shapepose checkpoint ({reason})") from None
    if not isinstance(state, dict) or "model" not in state:
        raise DataError(f"{path}: field 'model' missing; expected a checkpoint written by shapepose")
    if model is not None:
        model.load_state_dict(state["model"])
    if optimizer is not None and state.get("optimizer") is not None:
        optimizer.load_state_dict(state["optimizer"])
    return state


def resume_path(stage: str, name: str) -> Path:
    """Where a stage keeps its resumable checkpoint: outside DVC's outs (which DVC clears before a
    stage runs), under ``checkpoints/<stage>/<name>.pt``."""
    return CHECKPOINT_ROOT / stage / f"{name}.pt"


def try_resume(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
               fingerprint: str) -> dict[str, Any] | None:
    """Resume from ``path`` when it was written by a run with the same ``fingerprint`` (a digest of
    the settings and inputs): load the model, optimizer and torch RNG states and return the
    checkpoint (``epoch`` = finished epochs, ``extra``); None when starting afresh."""
    if not path.is_file():
        return None
    state = load_checkpoint(path)
    if state.get("extra", {}).get("fingerprint") != fingerprint:
        print(f"{path}: written with other settings or inputs; starting afresh")
        return None
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    print(f"{path}: resuming after epoch {int(state['epoch'])}")
    return state
