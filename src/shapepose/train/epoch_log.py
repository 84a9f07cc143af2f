"""The per-epoch training log of both stages, written with DVCLive, resumable and atomic.

The values of every finished epoch are kept in the resumable checkpoint (``history``). DVCLive
writes into a staging folder beside the checkpoint (``checkpoints/<stage>/<name>.live/``, outside
DVC's outs; ``dvc plots show`` can read it while training runs); a resumed run starts that folder
again and replays the history, so that its steps and files equal an uninterrupted run's. At the end
the folder is moved onto the stage's DVC out in one rename: a killed stage leaves no partial log.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

from dvclive import Live

from shapepose.atomic import atomic_path


class EpochLog:
    """DVCLive logger of one training run: one step per epoch, keys ``train/...`` and ``val/...``."""

    def __init__(self, target: str | Path, staging: str | Path,
                 history: Sequence[Mapping[str, float]] = ()) -> None:
        """Start logging into ``staging`` (emptied first) with the ``history`` of the epochs that a
        resumed run has already finished; :meth:`finish` moves it onto ``target``."""
        self.target, self.staging = Path(target), Path(staging)
        shutil.rmtree(self.staging, ignore_errors=True)
        self.staging.parent.mkdir(parents=True, exist_ok=True)
        self.live = Live(str(self.staging), resume=False, dvcyaml=False, save_dvc_exp=False,
                         report=None)
        self.history: list[dict[str, float]] = []
        for values in history:
            self.log(values)

    def log(self, values: Mapping[str, float]) -> None:
        """Log the values of one finished epoch and advance to the next step."""
        for key, value in values.items():
            self.live.log_metric(key, float(value))
        self.live.next_step()
        self.history.append({key: float(value) for key, value in values.items()})

    def finish(self) -> None:
        """Close DVCLive and move the staged log onto the target folder atomically."""
        self.live.end()
        with atomic_path(self.target, directory=True) as tmp:
            shutil.copytree(self.staging, tmp, dirs_exist_ok=True)
        shutil.rmtree(self.staging, ignore_errors=True)
