"""Stage ``synthesize``: generate SynthPascal into ``data/synth/`` (PASCAL3D+ layout) and its
appearance-shifted test split into ``data/synth_shifted/`` (the same layout), with a contact sheet and
a statistics table; with another ``data.name`` only empty products."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from shapepose.atomic import atomic_path
from shapepose.config import load_params
from shapepose.errors import stage_main
from shapepose.parallel import data_workers
from shapepose.synth.generate import contact_sheet, flag_counts, generate_dataset, stats_markdown, write_png

OUT = Path("data/synth")
OUT_SHIFTED = Path("data/synth_shifted")
FIGURE = Path("reports/figures/synth_samples.png")
STATS = Path("reports/synth_stats.md")


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def main() -> None:
    cfg = load_params()
    if cfg.data.name != "synth":
        note = f"SynthPascal is not used: data.name = {cfg.data.name!r}, data.root = {cfg.data.root!r}.\n"
        for out in (OUT, OUT_SHIFTED):
            with atomic_path(out, directory=True) as tmp:
                (tmp / "README.txt").write_text(note)
        _write_text(STATS, f"# SynthPascal statistics\n\n{note}")
        blank = np.full((60, 420, 3), 255, np.uint8)
        cv2.putText(blank, f"SynthPascal not used (data.name = {cfg.data.name})", (8, 36), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (0, 0, 0), 1, cv2.LINE_AA)
        write_png(FIGURE, blank)
        print(note.strip())
        return
    categories = list(cfg.data.categories)
    workers = data_workers(cfg.device.workers)
    with atomic_path(OUT, directory=True) as tmp:
        stats = generate_dataset(cfg.synth, categories, cfg.seed, tmp, workers)
        sheets = [contact_sheet(stats, tmp, "train"), contact_sheet(stats, tmp, "test", label=False)]
    with atomic_path(OUT_SHIFTED, directory=True) as tmp:
        shifted = generate_dataset(cfg.synth, categories, cfg.seed, tmp, workers, shifted=True)
        if shifted["images"]:
            sheets.append(contact_sheet(shifted, tmp, "test", "shifted split (own root)", label=False))
    sheet = np.concatenate(sheets, axis=1)
    write_png(FIGURE, sheet)
    _write_text(STATS, stats_markdown(stats, shifted) + "\n")
    counts = flag_counts(stats)
    print(f"synthesize: wrote {stats['n_images']} images, {counts['posed']} posed objects "
          f"({counts['default']} in the default set, {counts['occluded']} occluded, {counts['truncated']} truncated, "
          f"{counts['difficult']} difficult) and {counts['other_class']} other-class objects to {OUT}/ "
          f"in {stats['seconds']:.1f} s ({counts['posed'] / stats['seconds']:.0f} posed objects/s); "
          f"{flag_counts(shifted)['posed']} posed objects to {OUT_SHIFTED}/ in {shifted['seconds']:.1f} s")


if __name__ == "__main__":
    stage_main(main)
