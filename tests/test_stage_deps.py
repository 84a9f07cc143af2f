"""dvc.yaml lists, for every stage, exactly the project source files its script runs.

A stage that misses a file it imports is called current by ``dvc status`` after that file changed;
a stage that lists a file it does not import reruns for nothing. The import graph is read with
``ast`` from each stage script through ``src/shapepose`` (``tests/import_graph.py``).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from import_graph import ROOT, SRC, files_run_by

# Imported by stages, but no byte of any output depends on them.
EXEMPT = {
    "src/shapepose/__init__.py": "the package docstring and its version string",
    "src/shapepose/errors.py": "error types and the wrapper that prints them: no output depends on it",
    "src/shapepose/timing.py": "writes only the git-ignored timing log, nothing DVC tracks",
}


def _runs_nothing(path: Path) -> bool:
    """A package ``__init__.py`` that holds a docstring at most."""
    body = ast.parse(path.read_text()).body
    return path.name == "__init__.py" and all(
        isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) for node in body)


def _stages() -> dict[str, dict]:
    """Stage name -> its definition (the ``do`` block of a foreach stage)."""
    raw = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    return {name: stage.get("do", stage) for name, stage in raw.items()}


def _needed(script: Path) -> set[str]:
    return {p.relative_to(ROOT).as_posix() for p in files_run_by(script)
            if not _runs_nothing(p) and p.relative_to(ROOT).as_posix() not in EXEMPT}


def _listed(deps: list[str]) -> dict[str, set[str]]:
    """Each listed ``src/`` dep -> the module files it covers (a folder covers its modules)."""
    covered = {}
    for dep in deps:
        if not dep.startswith("src/"):
            continue
        path = ROOT / dep
        assert path.exists(), f"dvc.yaml lists {dep}, which does not exist"
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        covered[dep] = {f.relative_to(ROOT).as_posix() for f in files if not _runs_nothing(f)}
    return covered


STAGES = _stages()


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_lists_every_source_file_its_script_imports(name: str) -> None:
    stage = STAGES[name]
    script = stage["cmd"].split()[1]
    assert stage["cmd"].startswith("python stages/") and script in stage["deps"], (
        f"{name}: its script {script} must be its first dep")
    listed = _listed(stage["deps"])
    needed = _needed(ROOT / script)
    missing = needed - set().union(*listed.values())
    assert not missing, f"{name}: add to its deps in dvc.yaml: {sorted(missing)}"
    unused = {dep: sorted(files - needed) for dep, files in listed.items() if files - needed}
    assert not unused, f"{name}: lists source files its script does not run: {unused}"


def test_a_regressor_depends_on_its_own_targets_only() -> None:
    """``train_regressor@<variant>`` waits for its own embedding's targets, and a variant without an
    embedding for none: the resolved stages, as DVC builds them from dvc.yaml and params.yaml."""
    from dvc.repo import Repo

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    with Repo(str(ROOT)) as repo:
        for name, row in params["variants"].items():
            deps = {dep.def_path for dep in repo.stage.collect(f"train_regressor@{name}")[0].deps}
            on_targets = {dep for dep in deps if dep.startswith("data/targets")}
            wanted = set() if row["embedding"] == "none" else {f"data/targets/{row['embedding']}"}
            assert on_targets == wanted, (name, sorted(deps))


def test_the_graph_reader_sees_lazy_and_package_imports(tmp_path: Path) -> None:
    """The reader follows imports inside functions and runs packages' __init__ files."""
    script = tmp_path / "stage.py"
    script.write_text("def main():\n    from shapepose.synth.render import overlay\n")
    files = {p.relative_to(SRC).as_posix() for p in files_run_by(script)}
    assert {"shapepose/synth/render.py", "shapepose/synth/__init__.py",
            "shapepose/geometry/camera.py", "shapepose/geometry/rotations.py"} <= files
    assert "shapepose/synth/cad.py" not in files


def test_exemptions_are_real_files() -> None:
    for path in EXEMPT:
        assert (ROOT / path).is_file(), path


def test_byte_code_beside_the_sources_stales_no_stage() -> None:
    """Python writes ``__pycache__`` into every source folder it imports from (unless
    PYTHONDONTWRITEBYTECODE is set); inside a folder dep that would change the folder's hash and
    call the stage modified. DVC must ignore it (``.dvcignore``), and nothing else there."""
    folders = sorted({dep for stage in STAGES.values() for dep in stage["deps"]
                      if dep.startswith("src/") and (ROOT / dep).is_dir()})
    assert folders, "no folder deps left: this test guards nothing"
    modules = [min((ROOT / folder).glob("*.py")).relative_to(ROOT) for folder in folders]
    sources = [module.as_posix() for module in modules]
    byte_code = [(module.parent / "__pycache__" / f"{module.stem}.{sys.implementation.cache_tag}.pyc"
                  ).as_posix() for module in modules]
    dvc = str(Path(sys.executable).with_name("dvc"))
    ignored = subprocess.run([dvc, "check-ignore", *byte_code], cwd=ROOT, capture_output=True,
                             text=True)
    assert ignored.stdout.split() == byte_code, ignored.stdout + ignored.stderr
    kept = subprocess.run([dvc, "check-ignore", *sources], cwd=ROOT, capture_output=True, text=True)
    assert kept.returncode == 1 and kept.stdout == "", kept.stdout
