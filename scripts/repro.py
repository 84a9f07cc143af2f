"""`dvc repro` with independent stages run side by side, each timed.

`python scripts/repro.py [--jobs 2] [--force] [--out reports/stage_times.md] [--logs logs/repro]`

One `dvc repro` runs its stages one after another. DVC's documented way to run independent stages at
once is several `dvc repro` processes (https://dvc.org/doc/command-reference/repro, "Parallel stage
execution"); this script schedules them. It reads the pipeline's graph and the stale stages (`dvc
status`), then runs every stale stage and every stage downstream of one as `dvc --wait-for-lock repro
--single-item <stage>`, up to ``--jobs`` at a time, each once all its upstream stages have finished,
those with the most stages downstream first. DVC decides as in a serial `dvc repro` whether a stage
downstream of a re-run one runs again (its dependencies' hashes), and writes `dvc.lock` under its
repository lock.

Every stage keeps its own thread count (``device.workers``), so the bytes it writes are those of a
serial run: the CPU kernels split their sums by thread count, and a stage run on fewer threads
would not reproduce `dvc.lock`. So the cores are shared out by running fewer stages, never by
giving one fewer threads: at most ``cores // device.workers`` stages run at once (at least one;
:func:`stages_at_once`), and the runner says when that is fewer than ``--jobs``. Two stages of two
threads each on two cores oversubscribe them: in fp32 that cost little (x1.2-1.3 the throughput of
one), but in bf16 on a CPU with AMX two such ResNet trainings made 12-13 images/s each against 365
for one alone (`benchmarks/bench_backbones.py`, two copies side by side), while two of one thread
each made 393 and 396. The OpenMP threads of stages that run at once wait passively
(``OMP_WAIT_POLICY=PASSIVE``), so that an idle thread of one stage does not spin on a core the
other needs. Each stage's output goes to ``--logs``/<stage>.log; ``--out`` writes the per-stage
wall times (with the training throughput of ``logs/timing/``) and the run's wall clock as Markdown.

Before anything runs it stops, with one line, where ``params.yaml`` asks for bf16 autocast
(``device.precision: bf16``) on a CPU that has no bf16 instructions (neither AMX nor AVX512-BF16,
e.g. AMD Zen 3): PyTorch then emulates bf16, and training runs an order of magnitude slower than in
fp32. ``auto``, the profiles' setting, is fp32 there. ``--allow-emulated-bf16`` runs anyway.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import yaml
from dvc.repo import Repo

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
RAN = "Running stage '"
THROUGHPUT_UNITS = {"images_per_s": "images/s", "samples_per_s": "volumes/s"}


@dataclass
class Pipeline:
    """The stages of ``dvc.yaml`` by name (edges from a stage to those that depend on it), and
    the stale ones."""

    graph: nx.DiGraph
    stale: set[str]          # what `dvc status` reports changed

    @classmethod
    def read(cls, root: Path) -> "Pipeline":
        """The graph and the stale stages of the DVC project at ``root``, named as `dvc repro`
        run there names them."""
        with contextlib.chdir(root), Repo(str(root)) as repo:
            # DVC's edges run from a stage to the stages it depends on: reversed here.
            graph = nx.DiGraph([(u.addressing, s.addressing) for s, u in repo.index.graph.edges])
            graph.add_nodes_from(s.addressing for s in repo.index.graph)
            stale = set(repo.status())
        return cls(graph, stale)

    def upstream(self, name: str) -> set[str]:
        """The stages ``name`` depends on directly."""
        return set(self.graph.predecessors(name))

    def downstream(self, name: str) -> set[str]:
        """Every stage that depends on ``name``, directly or not."""
        return nx.descendants(self.graph, name)

    def to_run(self, force: bool) -> list[str]:
        """The stages to hand to DVC, in topological order: all with ``force``, else the stale ones
        and everything downstream of them."""
        wanted = set(self.graph) if force else self.stale.union(*map(self.downstream, self.stale))
        return [s for s in nx.lexicographical_topological_sort(self.graph) if s in wanted]


@dataclass
class Job:
    """One `dvc repro --single-item` process."""

    stage: str
    process: subprocess.Popen
    log: Path
    started: float
    ended: float | None = None
    ran: bool = False        # whether DVC ran the stage's command (not skipped it as unchanged)

    def finish(self) -> None:
        """Record the end time and, from the log, whether the command ran."""
        self.ended = time.monotonic()
        self.ran = RAN + self.stage in self.log.read_text(errors="replace")


@dataclass
class Scheduler:
    """Runs a pipeline's stages ``jobs`` at a time, each after its upstream stages."""

    pipeline: Pipeline
    stages: list[str]
    jobs: int
    logs: Path
    force: bool
    root: Path = ROOT
    t0: float = field(default_factory=time.monotonic)
    finished: list[Job] = field(default_factory=list)

    def __post_init__(self) -> None:
        # The order stages start in when several are ready: most stages downstream first (they
        # hold up the most), then topological (``stages``' order; sorted() is stable).
        self.stages = sorted(self.stages, key=lambda s: -len(self.pipeline.downstream(s)))

    def say(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:7.1f} s] {text}", flush=True)

    def ready(self, pending: list[str], running: dict[str, Job]) -> list[str]:
        """Pending stages none of whose upstream stages is pending or running, in start order."""
        blocked = set(pending) | set(running)
        return [s for s in pending if not (self.pipeline.upstream(s) & blocked)]

    def start(self, stage: str) -> Job:
        log = self.logs / f"{stage}.log"
        env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               "OMP_WAIT_POLICY": "PASSIVE"}
        command = [str(BIN / "dvc"), "--wait-for-lock", "repro", "--single-item", stage]
        with log.open("w") as out:
            process = subprocess.Popen(command + (["--force"] if self.force else []), cwd=self.root,
                                       env=env, stdout=out, stderr=subprocess.STDOUT)
        self.say(f"start {stage}")
        return Job(stage, process, log, time.monotonic())

    def run(self) -> list[Job]:
        """Run every stage; on a failure start nothing more, let the running stages end, and exit 1
        naming the stage and its log."""
        self.logs.mkdir(parents=True, exist_ok=True)
        pending, running, failed = list(self.stages), {}, []
        try:
            while pending or running:
                if not failed and len(running) < self.jobs:
                    for stage in self.ready(pending, running)[: self.jobs - len(running)]:
                        pending.remove(stage)
                        running[stage] = self.start(stage)
                if not running:
                    break
                time.sleep(0.2)
                for stage, job in list(running.items()):
                    if job.process.poll() is None:
                        continue
                    job.finish()
                    del running[stage]
                    self.finished.append(job)
                    if job.process.returncode:
                        failed.append(job)
                        tail = job.log.read_text(errors="replace").splitlines()[-20:]
                        self.say(f"FAILED {stage} (exit {job.process.returncode}); its log, "
                                 f"{job.log}, ends:\n" + "\n".join(tail))
                    else:
                        what = "ran" if job.ran else "unchanged"
                        self.say(f"done  {stage}: {what} in {job.ended - job.started:.1f} s")
        except KeyboardInterrupt:      # the terminal sent SIGINT to the stages too: let them stop
            for job in running.values():
                job.process.wait()
            self.say(f"interrupted: {', '.join(running) or 'no stage was running'}")
            raise
        if failed:
            sys.exit(f"repro: failed: {', '.join(j.stage for j in failed)} (logs in {self.logs}/)")
        return self.finished


def read_device(params: Path) -> dict:
    """The ``device`` section of ``params`` (empty where the file or the section is absent)."""
    settings = yaml.safe_load(params.read_text()) if params.is_file() else None
    return (settings or {}).get("device") or {}


def emulated_bf16(device: dict, params: Path) -> str | None:
    """Why the training stages would run bf16 in emulation here, or None: ``device`` (the section of
    ``params``) asks for bf16 autocast on a CPU (:func:`shapepose.runtime.resolve_dtype`:
    ``precision: bf16``; ``auto`` is fp32 on such a CPU), no CUDA device is there, and the CPU has
    no bf16 instructions (:func:`shapepose.runtime.cpu_has_bf16`)."""
    precision = device.get("precision", "fp32")
    if precision == "fp32":
        return None
    import torch      # only here: a second or two, for a run that trains

    from shapepose.runtime import cpu_has_bf16, describe_cpu, resolve_dtype

    on_cpu = resolve_dtype(precision, torch.device("cpu"))
    if on_cpu is not torch.bfloat16 or torch.cuda.is_available() or cpu_has_bf16():
        return None
    return (f"{params}: device.precision is {precision}, which is bf16 autocast on this CPU, and the "
            f"CPU ({describe_cpu()}) has no bf16 instructions (neither AMX nor AVX512-BF16): "
            "PyTorch would emulate bf16 and train about 10x slower than in fp32 (python "
            "benchmarks/bench_backbones.py --precision fp32, then --precision bf16). Run "
            "`dvc exp run -S device.precision=auto` (fp32 on this CPU), or pass "
            "--allow-emulated-bf16 to run as asked.")


def stages_at_once(jobs: int, device: dict, params: Path, cores: int | None = None
                   ) -> tuple[int, str | None]:
    """How many stages may run at once: ``jobs``, at most ``cores // workers`` of ``device`` (the
    section of ``params``; this machine's usable cores by default; at least one; one thread a stage
    where it names none), and why it is fewer."""
    workers = int(device.get("workers", 1))
    cores = cores or len(os.sched_getaffinity(0))
    fit = max(1, cores // max(1, workers))
    if jobs <= fit:
        return jobs, None
    return fit, (f"{fit} at a time instead of {jobs}: {params} gives each stage device.workers = "
                 f"{workers} threads and this machine has {cores} cores, and stages side by side "
                 "must not oversubscribe them (in bf16 on a CPU that slowed each one about 30x)")


def throughput(timing_root: Path) -> dict[str, str]:
    """Per stage family, the range of per-epoch training throughput in the timing log, with the
    precision the runs trained in (``auto`` depends on the CPU)."""
    ranges: dict[str, str] = {}
    for stage_dir in sorted(p for p in timing_root.glob("*") if p.is_dir()):
        runs = [json.loads(path.read_text()) for path in sorted(stage_dir.glob("*.json"))]
        precisions = sorted({run["precision"] for run in runs if "precision" in run})
        for key, unit in THROUGHPUT_UNITS.items():
            values = [v for run in runs for v in run.get(key, [])]
            if values:
                ranges[stage_dir.name] = (f"{min(values):.0f} to {max(values):.0f} {unit}"
                                          + (f" ({', '.join(precisions)})" if precisions else ""))
    return ranges


def table(times: list[tuple[str, float]], speeds: dict[str, str], wall: float, jobs: int) -> str:
    """Markdown: per stage family the runs, their summed seconds and the training throughput; the
    sum over the stages and the run's wall clock."""
    families: dict[str, list[float]] = {}
    for name, sec in times:
        families.setdefault(name.split("@")[0], []).append(sec)
    rows = ["| stage | runs | wall time (s) | training throughput |", "|---|---|---|---|"]
    rows += [f"| `{fam}` | {len(v)} | {sum(v):.0f} | {speeds.get(fam, '')} |"
             for fam, v in families.items()]
    rows.append(f"| all stages | {len(times)} | {sum(s for _, s in times):.0f} | |")
    rows.append(f"| **wall clock**, {jobs} at a time | | **{wall:.0f}** | |")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None, root: Path = ROOT) -> None:
    """Run the stale stages of the DVC project at ``root`` (this repository by default)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="stages at once (default 2)")
    parser.add_argument("--force", action="store_true", help="run every stage (dvc repro --force)")
    parser.add_argument("--logs", type=Path, default=Path("logs/repro"))
    parser.add_argument("--out", type=Path, help="write the stage-time table here")
    parser.add_argument("--allow-emulated-bf16", action="store_true",
                        help="run bf16 autocast even on a CPU without bf16 instructions")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    params = root / "params.yaml"
    device = read_device(params)
    if not args.allow_emulated_bf16 and (why := emulated_bf16(device, params)):
        parser.exit(2, f"repro: {why}\n")
    at_once, fewer = stages_at_once(args.jobs, device, params)
    pipeline = Pipeline.read(root)
    stages = pipeline.to_run(args.force)
    scheduler = Scheduler(pipeline, stages, at_once, root / args.logs, args.force, root=root)
    if fewer and stages:
        scheduler.say(fewer)
    scheduler.say(f"{len(stages)} of {len(pipeline.graph)} stages to check, {at_once} at a time"
                  if stages else "every stage is up to date")
    try:
        finished = scheduler.run()
    except KeyboardInterrupt:
        sys.exit(130)
    wall = time.monotonic() - scheduler.t0
    ran = [(j.stage, j.ended - j.started) for j in finished if j.ran]
    scheduler.say(f"{len(ran)} stages ran, {sum(s for _, s in ran):.0f} s of stage time "
                  f"in {wall:.0f} s")
    if args.out:
        text = table(ran, throughput(root / "logs/timing"), wall, at_once)
        args.out.write_text(text)
        print(text)


if __name__ == "__main__":
    main()
