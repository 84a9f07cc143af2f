"""Run stage scripts one after another in this process, as ``python stages/<script>`` would:
``python tests/run_stages.py "pretrain.py" "train_embedding.py disentangled" ...``. Started by
``torchrun``, every worker runs them all, so one launch trains all three networks data-parallel."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

STAGES = Path(__file__).resolve().parents[1] / "stages"

for command in sys.argv[1:]:
    script, *args = command.split()
    sys.argv = [str(STAGES / script), *args]
    runpy.run_path(sys.argv[0], run_name="__main__")
