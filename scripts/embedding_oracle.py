"""Retrieval with a perfect Stage II: the target embeddings of the test objects against the database.

For each embedding kind, the Stage I target of every default-set test object (its ground-truth CAD
voxels at its ground-truth pose, `data/targets/<kind>/targets.npy`) is matched to the canonical-pose
shape database by L2 over the retrieval slice. This is the ceiling that Stage II's regression can
reach, and it isolates what disentangling buys from how well the images are regressed.

Run after `dvc repro`: `python scripts/embedding_oracle.py`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from shapepose.evaluation.retrieval import nearest_shapes


def main() -> None:
    table = pd.read_parquet("data/prepared/instances.parquet")
    default = ((table["split"] == "test") & ~(table["truncated"] | table["occluded"]
                                              | table["difficult"])).to_numpy()
    truth = table["shape_id"].to_numpy()[default]
    for kind_dir in sorted(Path("data/targets").iterdir()):
        meta = json.loads((kind_dir / "meta.json").read_text())
        a, b = meta["retrieval_slice"]
        targets = torch.from_numpy(np.load(kind_dir / "targets.npy")[default, a:b])
        db = torch.from_numpy(np.load(kind_dir / "shape_db.npy")[:, a:b])
        idx, _ = nearest_shapes(targets, db, 1)
        top1 = float((idx[:, 0].numpy() == truth).mean())
        print(f"{meta['kind']}: oracle Top-1 {top1:.3f} over {default.sum()} default-set test objects")


if __name__ == "__main__":
    main()
