"""`make bench`: run every benchmark script in this folder, one after the other."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

# The scripts import each other's step builders by module name, as when run one by one.
sys.path.insert(0, str(Path(__file__).parent))
for script in sorted(Path(__file__).parent.glob("bench_*.py")):
    print(f"\n== {script.name} ==", flush=True)
    sys.argv = [str(script)]
    runpy.run_path(str(script), run_name="__main__")
