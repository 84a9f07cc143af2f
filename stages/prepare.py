"""Stage `prepare`: read the dataset root (PASCAL3D+ format for `synth` and `pascal3d`, ObjectNet3D
for `objectnet3d`) into the instance table, the CAD store and the crop cache, holding the
`data.novel_categories` out of training; with SynthPascal also its appearance-shifted root
(``data/synth_shifted``) into ``data/prepared/shifted/``. All outputs appear together or not at all."""

from __future__ import annotations

import contextlib
import json
import logging
from collections import Counter
from pathlib import Path

from shapepose.atomic import atomic_path
from shapepose.config import load_params
from shapepose.data import objectnet3d, pascal3d
from shapepose.data.instances import hold_out_categories, summarize
from shapepose.data.meshes import write_cad_models
from shapepose.data.prepared import check_same_cad, write_split
from shapepose.errors import stage_main
from shapepose.parallel import data_workers

OUT_TABLE = Path("data/prepared/instances.parquet")
OUT_CROPS = Path("data/prepared/crops.npy")
OUT_CAD = Path("data/prepared/cad")
OUT_SHIFTED = Path("data/prepared/shifted")
SHIFTED_ROOT = Path("data/synth_shifted")
OUT_METRICS = Path("metrics/prepare.json")
READERS = {"synth": pascal3d, "pascal3d": pascal3d, "objectnet3d": objectnet3d}


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="prepare: %(message)s")
    cfg = load_params(check_root=True)
    reader = READERS[cfg.data.name]
    root, categories = cfg.data.root, cfg.data.categories
    crop = (cfg.prepare.crop_size, cfg.prepare.crop_margin)
    workers = data_workers(cfg.device.workers)
    table, report = reader.load_instances_with_report(root, categories, workers)
    models = reader.load_cad_models(root, categories)
    counts = Counter(m.category for m in models)
    reader.validate_instances(table, counts, categories, root)
    table, novel_removed = hold_out_categories(table, cfg.data.novel_categories)
    if novel_removed:
        logging.info("held %d training instances of %d novel categories out of training",
                     sum(novel_removed.values()), len(novel_removed))
    shifted = cfg.data.name == "synth" and cfg.synth.shifted_images > 0
    if shifted:
        s_table, s_report = pascal3d.load_instances_with_report(SHIFTED_ROOT, categories, workers)
        check_same_cad(pascal3d.load_cad_models(SHIFTED_ROOT, categories), models, SHIFTED_ROOT)
        pascal3d.validate_instances(s_table, counts, categories, SHIFTED_ROOT)
    with contextlib.ExitStack() as outputs:
        table = write_split(root, table, *crop, outputs.enter_context(atomic_path(OUT_TABLE)),
                            outputs.enter_context(atomic_path(OUT_CROPS)), workers)
        write_cad_models(models, outputs.enter_context(atomic_path(OUT_CAD, directory=True)))
        metrics = summarize(table, report, len(models), categories, novel_removed)
        shifted_dir = outputs.enter_context(atomic_path(OUT_SHIFTED, directory=True))
        if shifted:
            s_table = write_split(SHIFTED_ROOT, s_table, *crop, shifted_dir / "instances.parquet",
                                  shifted_dir / "crops.npy", workers)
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
