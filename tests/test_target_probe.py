"""``scripts/target_probe.py`` on a tiny project (``fixtures_training``): the pose-free targets it
trains on, the variants it refuses, and a probe run from the command line to its table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fixtures_training import VARIANT, write_params, write_stage_ii_inputs
from scripts_module import load_script
from shapepose.config import variant_targets
from shapepose.data.targets import read_targets

COMMITTED = {"med_err_deg": 50.0, "acc_pi6": 0.25, "top1": 0.5}


def _project(root: Path) -> None:
    """The tiny project, with a variant without an embedding beside the disentangled one and the
    committed run's last validation figures (``train_regressor``'s DVCLive summary)."""
    write_params(root, 1, {"data": {"categories": ["car"]},
                           "variants": {"noemb-b8": {"embedding": "none", "bins": 8,
                                                     "targets": variant_targets("none")}}})
    write_stage_ii_inputs(root)
    summary = root / "metrics/train/regressor" / VARIANT / "metrics.json"
    summary.parent.mkdir(parents=True)
    summary.write_text(json.dumps({"train": {"loss": 1.0}, "val": COMMITTED, "step": 0}))


def _main(monkeypatch: pytest.MonkeyPatch, *args: str) -> None:
    probe = load_script("target_probe")
    monkeypatch.setattr(sys, "argv", ["target_probe.py", *args])
    probe.main()


def test_the_probe_trains_on_pose_free_shape_targets_and_prints_them_beside_the_committed_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Each row's shape half is its model's database vector, its pose half and the database are the
    committed ones; the probe's model is trained in ``--root`` and its validation figures are
    printed under the committed run's."""
    _project(tmp_path)
    monkeypatch.chdir(tmp_path)
    _main(monkeypatch, "--variant", VARIANT, "--root", "probe")

    table = pd.read_parquet(tmp_path / "data/prepared/instances.parquet")
    shape_id = table["shape_id"].to_numpy()
    committed = read_targets(tmp_path / "data/targets/disentangled", len(table))
    probed = read_targets(tmp_path / "probe/data/targets/disentangled", len(table))
    shape, pose = committed.shape_slice, slice(committed.shape_slice.stop, None)
    assert np.array_equal(probed.vectors[:, shape], committed.shape_db[shape_id][:, shape])
    assert np.array_equal(probed.vectors[:, pose], committed.vectors[:, pose])
    assert np.array_equal(probed.shape_db, committed.shape_db)
    assert (tmp_path / "probe/models" / VARIANT / "model.pt").is_file()

    lines = capsys.readouterr().out.splitlines()
    start = lines.index("| Stage II shape target | MedErr | Acc_π/6 | Top-1 |")
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[start + 2:]]
    assert [row[0] for row in rows] == ["the model in the object's pose (paper, committed)",
                                        "the model's database vector (pose-free)"]
    assert rows[0][1:] == ["50.0°", "0.250", "0.500"]
    med_err, acc, top1 = rows[1][1:]
    assert 0 <= float(med_err[:-1]) <= 180 and 0 <= float(acc) <= 1 and 0 <= float(top1) <= 1


@pytest.mark.parametrize("variant,needle", [
    ("full-b99", "--variant full-b99: not a variant of params.yaml"),
    ("noemb-b8", "the probe needs a disentangled variant"),
])
def test_the_probe_refuses_a_variant_it_cannot_probe(
        variant: str, needle: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """An unknown variant, or one without a disentangled embedding, stops it with one line (exit
    status 2) before anything is written."""
    _project(tmp_path)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        _main(monkeypatch, "--variant", variant, "--root", "probe")
    stderr = capsys.readouterr().err
    assert stop.value.code == 2 and needle in stderr.strip().splitlines()[-1], stderr
    assert not (tmp_path / "probe").exists()
