"""Stage `prepare`: read the PASCAL3D+-format root into the instance table, the CAD store and the
crop cache, and SynthPascal's appearance-shifted root (``data/synth_shifted``) into
``data/prepared/shifted/``. All outputs appear together or not at all."""

from __future__ import annotations

import contextlib
import json
import logging
from collections import Counter
from pathlib import Path

from shapepose.atomic import atomic_path
from shapepose.config import load_params
from shapepose.data.meshes import write_cad_models
from shapepose.data.pascal3d import (load_cad_models, load_instances_with_report, summarize,
                                     validate_instances)
from shapepose.data.prepared import check_same_cad, write_split
from shapepose.errors import stage_main

OUT_TABLE = Path("data/prepared/instances.parquet")
OUT_CROPS = Path("data/prepared/crops.npy")
OUT_CAD = Path("data/prepared/cad")
OUT_SHIFTED = Path("data/prepared/shifted")
SHIFTED_ROOT = Path("data/synth_shifted")
OUT_METRICS = Path("metrics/prepare.json")


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="prepare: %(message)s")
    cfg = load_params(check_root=True)
    root, categories = cfg.data.root, cfg.data.categories
    crop = (cfg.prepare.crop_size, cfg.prepare.crop_margin)
    table, report = load_instances_with_report(root, categories)
    models = load_cad_models(root, categories)
    validate_instances(table, Counter(m.category for m in models), categories, root)
    shifted = cfg.data.name == "synth" and cfg.synth.shifted_images > 0
    if shifted:
        s_table, s_report = load_instances_with_report(SHIFTED_ROOT, categories)
        check_same_cad(load_cad_models(SHIFTED_ROOT, categories), models, SHIFTED_ROOT)
        validate_instances(s_table, Counter(m.category for m in models), categories, SHIFTED_ROOT)
    with contextlib.ExitStack() as outputs:
        table = write_split(root, table, *crop, outputs.enter_context(atomic_path(OUT_TABLE)),
                            outputs.enter_context(atomic_path(OUT_CROPS)))
        write_cad_models(models, outputs.enter_context(atomic_path(OUT_CAD, directory=True)))
        metrics = summarize(table, report, len(models), categories)
        shifted_dir = outputs.enter_context(atomic_path(OUT_SHIFTED, directory=True))
        if shifted:
            s_table = write_split(SHIFTED_ROOT, s_table, *crop, shifted_dir / "instances.parquet",
                                  shifted_dir / "crops.npy")
            metrics["shifted"] = summarize(s_table, s_report, len(models), categories)
        else:
            (shifted_dir / "README.txt").write_text("no appearance-shifted split: it is made by "
                                                    "SynthPascal (data.name = synth) only\n")
        outputs.enter_context(atomic_path(OUT_METRICS)).write_text(json.dumps(metrics, indent=2) + "\n")
    logging.info("wrote %d instances (%d train, %d test), %d CAD models%s", metrics["n_instances"],
                 metrics["n_train"], metrics["n_test"], len(models),
                 f"; {metrics['shifted']['n_test']} shifted test instances" if shifted else "")


if __name__ == "__main__":
    stage_main(main)
