"""``scripts/stage2_probe.py``: the keys it takes, and the shared initialisation it trains when a
``pretrain.`` key changes what the ``pretrain`` stage would train."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from fixtures_training import ROOT, write_params, write_stage_ii_inputs
from scripts_module import load_script
from shapepose.config import load_params
from shapepose.errors import stage_main
from shapepose.losses import embedding_loss


@pytest.mark.parametrize("arguments,needle", [
    (["synth.train_images=5"], "synth.train_images=5: expected KEY=VALUE with KEY under regressor."),
    (["regressor.epochs=many"], "bad key 'regressor.epochs'"),
    (["regressor.epoch=3"], "bad key 'regressor.epoch'"),
    (["pretrain.epoch=3"], "bad key 'pretrain.epoch'"),
    (["device.nproc=2"], "device.nproc=2: the probe trains in one process"),
    ([], "nothing to probe"),
    (["--seed", "1", "seed=2"], "--seed reseeds Stage II alone, seed=N everything"),
    (["--variant", "noemb-b32", "--embed-part", "pose"], "only a disentangled one has halves"),
    (["--variant", "entangled-b32", "--embed-part", "shape"], "only a disentangled one has halves"),
])
def test_the_stage_ii_probe_takes_only_stage_ii_settings_of_the_right_type(
        arguments: list[str], needle: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The probe trains on the committed data and Stage I: a key it would ignore, a wrong type or
    an unknown key stops it with one line before any training. Run as its ``__main__`` runs it
    (``stage_main(main)`` on the command line), in this process: a subprocess would spend its time
    importing torch."""
    probe = load_script("stage2_probe")
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "argv", [str(ROOT / "scripts/stage2_probe.py"), *arguments])
    monkeypatch.setattr(probe, "retrain", _no_training)
    monkeypatch.setattr(probe, "pretrain_backbone", _no_training)
    with pytest.raises(SystemExit) as stop:
        stage_main(probe.main)
    stderr = capsys.readouterr().err
    assert stop.value.code == 2, stderr[-2000:]
    errors = [line for line in stderr.splitlines()
              if line.startswith(("error: ", "stage2_probe.py: error: "))]
    assert len(errors) == 1 and needle in errors[0], stderr[-2000:]


@pytest.mark.parametrize("part,kept", [("shape", slice(0, 4)), ("pose", slice(4, 8))])
def test_half_of_the_embedding_term_keeps_the_gradient_of_its_entries_and_drops_the_rest(
        part: str, kept: slice) -> None:
    """``--embed-part``: the kept half's entries get exactly the gradient the whole L1 term gives
    them, the other half's none, so the probe changes what is regressed and nothing else."""
    probe = load_script("stage2_probe")
    target = torch.randn(5, 8, generator=torch.Generator().manual_seed(0))
    pred = torch.randn(5, 8, generator=torch.Generator().manual_seed(1), requires_grad=True)
    embedding_loss(pred, target).backward()
    whole = pred.grad.clone()
    pred.grad = None
    probe.half_embedding_loss(part)(pred, target).backward()
    assert torch.equal(pred.grad[:, kept], whole[:, kept])
    dropped = torch.ones(8, dtype=torch.bool)
    dropped[kept] = False
    assert not pred.grad[:, dropped].any() and whole[:, dropped].any()


def _no_training(*args: object, **kwargs: object) -> None:
    raise AssertionError("the probe started training on a bad override")


def test_a_changed_shared_initialisation_is_trained_once_and_reused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The committed ``models/pretrain`` serves every probe whose settings leave its fingerprint
    alone (a Stage II setting); ``pretrain.epochs`` or an augmentation setting gets an
    initialisation of its own, trained in the probe's folder once and reused by the next probe."""
    write_params(tmp_path, 1, {"pretrain": {"epochs": 1}})
    write_stage_ii_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    probe = load_script("stage2_probe")
    committed = load_params()

    def initialisation(*overrides: str) -> Path:
        return probe.shared_initialisation(probe.with_overrides(list(overrides)), committed)

    assert initialisation("regressor.epochs=3") == (tmp_path / "models/pretrain").resolve()

    longer = initialisation("pretrain.epochs=2")
    assert longer.parent.parent.parent == (tmp_path / "experiments/stage2_probe/pretrain").resolve()
    assert json.loads((longer / "meta.json").read_text())["epochs"] == 2
    assert Path.cwd() == tmp_path
    written = (longer / "backbone.pt").stat().st_mtime_ns
    assert initialisation("pretrain.epochs=2", "regressor.epochs=3") == longer
    assert (longer / "backbone.pt").stat().st_mtime_ns == written

    jittered = initialisation("pretrain.epochs=2", "regressor.jitter=0.1")
    assert jittered != longer and (jittered / "backbone.pt").is_file()


def test_the_validation_top1_under_the_metric_comes_from_the_model_and_prints_beside_l2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The probe reads the metric's validation Top-1 where ``train_regressor`` wrote it (the
    model's ``meta.json``); a model without a metric, or without a folder, has none, printed as –."""
    probe = load_script("stage2_probe")
    (tmp_path / "meta.json").write_text(json.dumps(
        {"retrieval_metric": {"fitted_on": 3, "val_top1": {"l2": 0.2, "mahalanobis": 0.4}}}))
    assert probe.metric_val_top1(tmp_path) == 0.4
    assert probe.metric_val_top1(tmp_path / "absent") is None
    (tmp_path / "meta.json").write_text(json.dumps({"variant": "noemb-b32"}))
    assert probe.metric_val_top1(tmp_path) is None
    probe.print_table([("a", 25.0, 0.5, 0.2, 0.4), ("b", 30.0, 0.4, 0.3, None)], ("L2", "metric"))
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| settings | MedErr | Acc_π/6 | L2 | metric |" and lines[1] == "|---|---|---|---|---|"
    assert lines[2:] == ["| a | 25.0° | 0.500 | 0.200 | 0.400 |", "| b | 30.0° | 0.400 | 0.300 | – |"]
