"""``scripts/seed_sweep.py``: seed runs side by side (``--jobs 2``) write what one at a time writes.

Each run is its own process on ``device.workers`` threads, and each seed trains in its own folder,
so two seeds of one variant at once keep their checkpoints and DVCLive logs apart (they once shared
``checkpoints/train_regressor/<variant>.live``, and the logs of the two seeds ran into each other).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest

from fixtures_training import VARIANT, tree, write_params, write_stage_ii_inputs
from scripts_module import SCRIPTS, load_script
from shapepose.checkpoint import resume_path
from shapepose.config import load_params
from shapepose.data.prepared import load_prepared


def test_seed_runs_side_by_side_write_the_bytes_of_runs_one_at_a_time(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_params(tmp_path, 1, {"data": {"categories": ["car"]}})  # the fixture's one category
    write_stage_ii_inputs(tmp_path)
    table_path = tmp_path / "data/prepared/instances.parquet"
    table = pd.read_parquet(table_path)   # the columns evaluation reads beyond Stage II's
    table.assign(cad_index=table["shape_id"], img_w=100, img_h=80).to_parquet(table_path, index=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(SCRIPTS))   # the spawned workers import the script by name
    sweep = load_script("seed_sweep")
    base, data = load_params(), load_prepared("data/prepared")
    serial = sweep.run_all(base, data, [1, 2], [VARIANT], tmp_path / "serial", 1)
    side_by_side = sweep.run_all(base, data, [1, 2], [VARIANT], tmp_path / "side_by_side", 2)
    assert side_by_side == serial
    assert serial[VARIANT][0] != serial[VARIANT][1], "the two seeds trained the same network"
    for seed in ("1", "2"):
        outs = [f"{seed}/models/{VARIANT}", f"{seed}/live/{VARIANT}"]
        one_at_a_time = tree(tmp_path / "serial", outs)
        assert one_at_a_time and tree(tmp_path / "side_by_side", outs) == one_at_a_time
        loss = one_at_a_time[f"{seed}/live/{VARIANT}/plots/metrics/train/loss.tsv"].decode()
        assert len(loss.splitlines()) == 1 + base.regressor.epochs, loss


class _Stop(Exception):
    """Raised by the stand-in trainer once it has seen where a run would keep its checkpoint."""


def test_two_seeds_of_one_variant_keep_their_checkpoints_apart(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Where a seed run's trainer would write its checkpoint and DVCLive staging
    (``checkpoints/train_regressor/<variant>.*`` under the working directory): a folder of its own
    per seed, inside the sweep's root, so that two seeds of one variant at once never share them;
    and the working directory is the project again afterwards."""
    write_params(tmp_path, 1, {"data": {"categories": ["car"]}})
    write_stage_ii_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    sweep = load_script("seed_sweep")
    seen = []

    def trainer(cfg: object, variant: str, *args: object) -> None:
        seen.append(resume_path("train_regressor", variant).resolve())
        raise _Stop

    monkeypatch.setattr(sys.modules["target_probe"], "train_regressor", trainer)  # retrain's
    base, data = load_params(), load_prepared("data/prepared")
    for seed in (1, 2):
        with pytest.raises(_Stop):
            sweep.run_seed(base, data, seed, VARIANT, tmp_path / "seeds")
        assert Path.cwd() == tmp_path
    assert len(set(seen)) == 2
    assert all(path.is_relative_to(tmp_path / "seeds" / seed) for path, seed in zip(seen, "12"))
