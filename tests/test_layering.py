"""Imports only run downward: plumbing (the runtime among it: device, threads, the GPU pool), then
geometry, retrieval indices and metrics, and data, then the networks and what both training and evaluation share
(decoding, checkpoints, data-parallel processes), then training and evaluation side by side, then
reporting and the checks of trained models (which use both training's and evaluation's code), then
the command line (``shapepose predict`` and ``shapepose check``). Within a level a module imports
only from its own package.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from import_graph import ROOT, imported_modules, module_name, project_modules

LEVELS: tuple[tuple[str, ...], ...] = (
    ("shapepose", "shapepose.errors", "shapepose.atomic", "shapepose.categories", "shapepose.parallel"),
    ("shapepose.config", "shapepose.compose", "shapepose.timing", "shapepose.runtime",
     "shapepose.geometry", "shapepose.retrieval_index", "shapepose.retrieval_metric"),
    ("shapepose.data",),
    ("shapepose.synth", "shapepose.models", "shapepose.losses", "shapepose.decoding",
     "shapepose.checkpoint", "shapepose.distributed"),
    ("shapepose.train", "shapepose.evaluation"),
    ("shapepose.reporting", "shapepose.checks"),
    ("shapepose.cli",),
)


def _unit(name: str) -> str:
    """The entry of LEVELS that module ``name`` belongs to (its package, or itself)."""
    units = [u for level in LEVELS for u in level if name == u or name.startswith(u + ".")]
    assert units, f"{name} is in no level of LEVELS: add it"
    return max(units, key=len)


def _level(name: str) -> int:
    unit = _unit(name)
    return next(k for k, level in enumerate(LEVELS) if unit in level)


MODULES = {module_name(path): path for path in project_modules()}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_run_downward(name: str) -> None:
    for target in sorted(imported_modules(MODULES[name])):
        if _unit(target) == _unit(name):
            continue
        assert _level(target) < _level(name), (
            f"{name} (level {_level(name)}) imports {target} (level {_level(target)}): "
            "a module imports only from lower levels or its own package")


def test_training_and_evaluation_do_not_lean_on_each_other() -> None:
    for name, path in MODULES.items():
        for other, forbidden in (("shapepose.train", "shapepose.evaluation"),
                                 ("shapepose.evaluation", "shapepose.train")):
            if _unit(name) == other:
                assert not [t for t in imported_modules(path) if _unit(t) == forbidden], name


@pytest.mark.parametrize("stage", ["synthesize", "prepare", "rotation_bins", "report"])
def test_stages_without_a_network_start_without_torch(stage: str) -> None:
    """Importing torch costs seconds per stage run (roma's import loads torch._dynamo); the stages
    that train or run no network must not pay it, so torch and roma are imported where they are
    used."""
    script = str(ROOT / "stages" / f"{stage}.py")
    probe = ("import importlib.util, sys\n"
             f"spec = importlib.util.spec_from_file_location('stage', {script!r})\n"
             "spec.loader.exec_module(importlib.util.module_from_spec(spec))\n"
             "print(sorted(m for m in ('torch', 'roma', 'torchvision') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "[]", f"stages/{stage}.py imports {run.stdout.strip()}"
