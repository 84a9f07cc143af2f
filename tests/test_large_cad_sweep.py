"""``scripts/large_cad_sweep.py`` run through its ``main``, with every stage script it would start
replaced by one that writes what the sweep reads of that stage (the real stages take an hour under
``profile=large``): what it runs in which folder with which params, what it shares and reuses, and
the report it writes. Its timing of the retrieval is run on a real model in ``test_pipeline.py``."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest
import torch
import yaml

from scripts_module import load_script

DATA = ["synthesize", "prepare", "voxelize", "rotation_bins 32", "pretrain"]
TRAIN = ["train_embedding disentangled", "embed_targets disentangled", "train_regressor full-b32",
         "evaluate full-b32"]


class Stages:
    """A stand-in for ``subprocess.run`` of the stage scripts: records (folder, stage) and writes
    the metrics the sweep reads, from the folder's ``params.yaml``."""

    def __init__(self) -> None:
        self.ran: list[tuple[str, str]] = []

    def run(self, command: list[str], cwd: Path, env: dict, check: bool) -> None:
        stage = " ".join([Path(command[1]).stem, *command[2:]])
        self.ran.append((cwd.name, stage))
        params = yaml.safe_load((cwd / "params.yaml").read_text())
        models = params["synth"]["models_per_category"]
        n_shapes = 79 if models is None else 12 * models
        loss = params["regressor"]["shape_loss"]
        if stage == TRAIN[0]:
            self._write(cwd / "metrics/embedding/disentangled.json",
                        {"n_shapes": n_shapes, "shape_retrieval_rotated_top1": 0.5})
        elif stage == TRAIN[3]:
            retrieval = {"mean": {"top1": 0.25 if loss == "ce" else 0.125}}
            if loss == "ce":
                retrieval["by_classifier"] = {"mean": {"top1": 0.375}}
            self._write(cwd / "metrics/eval/full-b32.json",
                        {"retrieval": retrieval, "pose": {"mean": {"med_err_deg": 20.0, "acc_pi6": 0.75}}})

    @staticmethod
    def _write(path: Path, content: dict) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(content))


def _times(model_dir: Path, index: str) -> dict[str, float | str | None]:
    """Fixed retrieval timings of ``<root>/<label>-<loss>/models/regressor/full-b32``; a triplet
    network has no classifier head."""
    label, loss = model_dir.parts[-4].split("-")
    return {"index": "exact", "embedding_ms": 0.0125,
            "classifier_ms": None if loss == "triplet" else 0.0025, "n_shapes": int(label)}


@pytest.fixture
def sweep(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[ModuleType, Stages]]:
    """The script with the stand-in stages and timings; torch's thread count restored after."""
    module = load_script("large_cad_sweep")
    stages = Stages()
    monkeypatch.setattr(module, "subprocess", SimpleNamespace(run=stages.run))
    monkeypatch.setattr(module, "retrieval_times", _times)
    threads = torch.get_num_threads()
    yield module, stages
    torch.set_num_threads(threads)


def _main(module: ModuleType, monkeypatch: pytest.MonkeyPatch, tmp_path: Path, *extra: str) -> str:
    """``main`` run as ``python scripts/large_cad_sweep.py --profile smoke --threads 1 ...`` runs
    it, into ``tmp_path``; returns the report it wrote."""
    monkeypatch.setattr(sys, "argv", ["large_cad_sweep.py", "--profile", "smoke", "--threads", "1",
                                      "--root", str(tmp_path / "sweep"), "--out",
                                      str(tmp_path / "large_cad.md"), *extra])
    module.main()
    return (tmp_path / "large_cad.md").read_text()


def test_each_database_is_built_once_for_both_losses_and_a_finished_folder_is_reused(
        sweep: tuple[ModuleType, Stages], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The data stages run once per database size, in its own folder; each loss trains there on
    links to that data with both shape losses set to it; an unchanged second run starts no stage
    and writes the same report, and a changed override runs everything again."""
    module, stages = sweep
    report = _main(module, monkeypatch, tmp_path)
    assert stages.ran == [(folder, stage) for label in ("79", "600")
                          for folder, stage_list in ((label, DATA), (f"{label}-ce", TRAIN),
                                                     (f"{label}-triplet", TRAIN))
                          for stage in stage_list]
    root = tmp_path / "sweep"
    for label, models in (("79", None), ("600", 50)):
        for loss in ("ce", "triplet"):
            workdir = root / f"{label}-{loss}"
            params = yaml.safe_load((workdir / "params.yaml").read_text())
            assert params["profile"] == "smoke" and params["device"]["workers"] == 1
            assert params["synth"]["models_per_category"] == models
            assert params["embedding"]["shape_loss"] == params["regressor"]["shape_loss"] == loss
            for product in module.DATA_PRODUCTS:
                assert (workdir / product).resolve() == (root / label / product).resolve()

    ran = len(stages.ran)
    assert _main(module, monkeypatch, tmp_path) == report and len(stages.ran) == ran
    _main(module, monkeypatch, tmp_path, "-S", "regressor.epochs=2")
    assert len(stages.ran) == 2 * ran


def test_the_report_has_a_row_per_database_and_loss(
        sweep: tuple[ModuleType, Stages], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A row per run with the figures its metrics hold (the triplet network has no classifier:
    –), the command that makes it, and a table of each stage's wall seconds."""
    module, _ = sweep
    lines = _main(module, monkeypatch, tmp_path).splitlines()
    assert "`python scripts/large_cad_sweep.py --profile smoke --threads 1`" in lines[2]
    start = next(k for k, line in enumerate(lines) if line.startswith("| CAD models | shape loss | Top-1"))
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[start + 2:start + 6]]
    assert [row[:6] for row in rows] == [
        [models, loss, top1, by_classifier, "20.0", "0.750"] for models in ("79", "600")
        for loss, top1, by_classifier in (("ce", "0.250", "0.375"), ("triplet", "0.125", "–"))]
    assert [row[8:] for row in rows] == [["0.0125 (exact)", "0.0025"], ["0.0125 (exact)", "–"]] * 2
    seconds = lines.index("Wall seconds per stage:")
    header = [c.strip() for c in lines[seconds + 2].strip("|").split("|")]
    assert header == ["CAD models", "shape loss", *(stage.split()[0] for stage in DATA + TRAIN)]
    assert len(lines) == seconds + 4 + len(rows)
