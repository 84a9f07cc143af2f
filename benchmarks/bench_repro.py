"""Whole-pipeline wall clock: one serial `dvc repro` against `scripts/repro.py --jobs N`.

Each runs the whole pipeline from nothing in its own copy of the project (the git-tracked files), on
a profile small enough to run twice (``smoke`` by default), one after the other. Prints both wall
clocks and their ratio, and checks that the two runs recorded the same hash for every output in
``dvc.lock``: the parallel schedule must not change a byte.

Run: `python benchmarks/bench_repro.py [--profile smoke] [--jobs 2] [KEY=VALUE ...]` (``KEY=VALUE``:
Hydra overrides of the profile, e.g. a smaller cpu profile whose time is mostly training, or
``device.precision=fp32``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from shapepose.compose import compose_params

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ENV = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "DVC_NO_ANALYTICS": "1"}


def copy_project(dest: Path, overrides: list[str]) -> None:
    """The git-tracked and untracked-unignored files of this checkout, without its results, and a
    params.yaml composed with ``overrides``, committed in a fresh git repository."""
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for rel in files:
        if (ROOT / rel).is_file() and not rel.startswith(("metrics/", "reports/", "dvc.lock")):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    params = compose_params(overrides, conf_dir=ROOT / "conf")
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=bench", "-c", "user.email=bench@localhost"]
    for args in (["init", "-q"], ["add", "-A"], ["commit", "-qm", "bench"]):
        subprocess.run(git + args, cwd=dest, check=True)


def outs(project: Path) -> dict[str, str]:
    """Every output's recorded hash in ``dvc.lock``, by stage and path."""
    lock = yaml.safe_load((project / "dvc.lock").read_text())["stages"]
    return {f"{stage}:{out['path']}": out["md5"] for stage, entry in lock.items()
            for out in entry.get("outs", [])}


def timed(command: list[str], cwd: Path) -> float:
    tic = time.perf_counter()
    run = subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True)
    if run.returncode:
        sys.exit(f"{' '.join(command)} failed in {cwd}:\n{run.stdout[-3000:]}{run.stderr[-3000:]}")
    return time.perf_counter() - tic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="smoke")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    args = parser.parse_args()
    overrides = [f"profile={args.profile}", *args.overrides]
    with tempfile.TemporaryDirectory(prefix="bench_repro_") as tmp:
        serial, parallel = Path(tmp, "serial"), Path(tmp, "parallel")
        for project in (serial, parallel):
            project.mkdir()
            copy_project(project, overrides)
        t_serial = timed([str(BIN / "dvc"), "repro"], serial)
        t_parallel = timed([sys.executable, "scripts/repro.py", "--jobs", str(args.jobs)], parallel)
        a, b = outs(serial), outs(parallel)
        differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    print(f"profile {args.profile}, {args.precision}, {os.cpu_count()} cores"
          + (f", {' '.join(args.overrides)}" if args.overrides else ""))
    print(f"  dvc repro (serial)          {t_serial:7.1f} s")
    print(f"  scripts/repro.py --jobs {args.jobs}   {t_parallel:7.1f} s   x{t_serial / t_parallel:.2f}")
    print(f"  outputs with the same hash: {len(a) - len(differ)} of {len(a)}"
          + (f"; differ: {', '.join(differ)}" if differ else ""))
    if differ:
        sys.exit(1)


if __name__ == "__main__":
    main()
