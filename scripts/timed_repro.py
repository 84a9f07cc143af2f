"""`dvc repro` with per-stage wall times: runs it, timestamps its output, writes a Markdown table.

`python scripts/timed_repro.py [--log repro.log] [--out reports/stage_times.md] [-- DVC ARGS]`, or
`--from-log FILE` to tabulate a log written earlier by this script. The training throughput column
comes from the timing log the training stages write (``logs/timing/``, git-ignored: timings are kept
out of the metrics and plots DVC compares, so that an identical rerun changes none of them).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

LINE = re.compile(r"^\[\s*([0-9.]+)\] (.*)$")
STAGE = re.compile(r"^Running stage '([^']+)':")


def run(dvc_args: list[str], log: Path) -> None:
    """Run `dvc repro`, echoing and logging each output line with the seconds since the start."""
    t0 = time.time()
    with log.open("w") as f, subprocess.Popen(["dvc", "repro", *dvc_args], stdout=subprocess.PIPE,
                                              stderr=subprocess.STDOUT, text=True) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            stamped = f"[{time.time() - t0:7.1f}] {line}"
            f.write(stamped)
            sys.stdout.write(stamped)
        f.write(f"[{time.time() - t0:7.1f}] done\n")
    if proc.returncode:
        sys.exit(proc.returncode)


def stage_times(log: Path) -> list[tuple[str, float]]:
    """(stage, seconds) in run order, from a timestamped log."""
    marks: list[tuple[str | None, float]] = []
    last = 0.0
    for line in log.read_text().splitlines():
        m = LINE.match(line)
        if not m:
            continue
        last = float(m.group(1))
        s = STAGE.match(m.group(2))
        if s:
            marks.append((s.group(1), last))
    marks.append((None, last))
    return [(name, marks[i + 1][1] - t) for i, (name, t) in enumerate(marks[:-1]) if name]


THROUGHPUT_UNITS = {"images_per_s": "images/s", "samples_per_s": "volumes/s"}


def throughput(timing_root: Path = Path("logs/timing")) -> dict[str, str]:
    """Per stage family, the range of per-epoch training throughput in the timing log."""
    ranges: dict[str, str] = {}
    for stage_dir in sorted(p for p in timing_root.glob("*") if p.is_dir()):
        for key, unit in THROUGHPUT_UNITS.items():
            values = [v for path in sorted(stage_dir.glob("*.json"))
                      for v in json.loads(path.read_text()).get(key, [])]
            if values:
                ranges[stage_dir.name] = f"{min(values):.0f} to {max(values):.0f} {unit}"
    return ranges


def table(times: list[tuple[str, float]], speeds: dict[str, str]) -> str:
    """Markdown: per-stage seconds, grouped by stage family, the training throughput and the total."""
    families: dict[str, list[float]] = {}
    for name, sec in times:
        families.setdefault(name.split("@")[0], []).append(sec)
    rows = ["| stage | runs | wall time (s) | training throughput |", "|---|---|---|---|"]
    rows += [f"| `{fam}` | {len(v)} | {sum(v):.0f} | {speeds.get(fam, '')} |"
             for fam, v in families.items()]
    rows.append(f"| **total** | {len(times)} | **{sum(s for _, s in times):.0f}** | |")
    return "\n".join(rows) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, default=Path("repro.log"))
    parser.add_argument("--from-log", type=Path)
    parser.add_argument("--out", type=Path, default=Path("reports/stage_times.md"))
    args, dvc_args = parser.parse_known_args()
    log = args.from_log or args.log
    if not args.from_log:
        run([a for a in dvc_args if a != "--"], log)
    text = table(stage_times(log), throughput())
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
