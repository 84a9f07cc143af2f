"""Stage `prepare`: read the dataset root (PASCAL3D+ format for `synth` and `pascal3d`, ObjectNet3D
for `objectnet3d`) into the instance table, the CAD store and the crop cache, holding the
`data.novel_categories` out of training. All outputs appear together or not at all."""

from __future__ import annotations

import contextlib
import json
import logging
from collections import Counter

import numpy as np

from shapepose.atomic import atomic_path
from shapepose.config import load_params
from shapepose.data import objectnet3d, pascal3d
from shapepose.data.crops import build_crop_cache
from shapepose.data.instances import hold_out_categories, summarize
from shapepose.data.meshes import write_cad_models
from shapepose.errors import stage_main

OUT_TABLE = "data/prepared/instances.parquet"
OUT_CROPS = "data/prepared/crops.npy"
OUT_CAD = "data/prepared/cad"
OUT_METRICS = "metrics/prepare.json"
READERS = {"synth": pascal3d, "pascal3d": pascal3d, "objectnet3d": objectnet3d}


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="prepare: %(message)s")
    cfg = load_params(check_root=True)
    reader = READERS[cfg.data.name]
    root, categories = cfg.data.root, cfg.data.categories
    table, report = reader.load_instances_with_report(root, categories)
    models = reader.load_cad_models(root, categories)
    reader.validate_instances(table, Counter(m.category for m in models), categories, root)
    table, novel_removed = hold_out_categories(table, cfg.data.novel_categories)
    if novel_removed:
        logging.info("held %d training instances of %d novel categories out of training",
                     sum(novel_removed.values()), len(novel_removed))
    crops, boxes = build_crop_cache(root, table, cfg.prepare.crop_size, cfg.prepare.crop_margin)
    table = table.assign(crop_cx=boxes[:, 0], crop_cy=boxes[:, 1], crop_side=boxes[:, 2])
    metrics = summarize(table, report, len(models), categories, novel_removed)
    with contextlib.ExitStack() as outputs:
        table_tmp = outputs.enter_context(atomic_path(OUT_TABLE))
        crops_tmp = outputs.enter_context(atomic_path(OUT_CROPS))
        cad_tmp = outputs.enter_context(atomic_path(OUT_CAD, directory=True))
        metrics_tmp = outputs.enter_context(atomic_path(OUT_METRICS))
        table.to_parquet(table_tmp, index=False)
        with open(crops_tmp, "wb") as f:
            np.save(f, crops)
        write_cad_models(models, cad_tmp)
        metrics_tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    logging.info("wrote %d instances (%d train, %d test), %d crops, %d CAD models",
                 metrics["n_instances"], metrics["n_train"], metrics["n_test"], len(crops),
                 len(models))


if __name__ == "__main__":
    stage_main(main)
