"""Synthesis throughput (objects per second) by step, and the renderer's share of the whole.

Runs the ``cpu`` profile's image size on a sample of images: once in this process with per-step
timers (build, render, composite, encode, write), once through ``generate_dataset`` on all workers
(2 cores by default), and the renderer alone on the same scenes. Usage:
    python benchmarks/bench_synthesize.py [--images N] [--workers W]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from shapepose.categories import CATEGORIES
from shapepose.config import SynthConfig
from shapepose.synth.generate import (STEPS, Settings, _worker_state, generate_dataset, plan_jobs,
                                      synthesize_image)
from shapepose.synth.looks import look
from shapepose.synth.scenes import plan_scene, render_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=240)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    args = parser.parse_args()
    cats = list(CATEGORIES)
    cfg = SynthConfig(train_images=args.images * 2 // 3, test_images=args.images - args.images * 2 // 3,
                      width=args.width, height=args.height, max_objects=3, cad_scale=1,
                      train_look="randomized", shifted_images=0, models_per_category=None)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        stats = generate_dataset(cfg, cats, 0, Path(tmp) / "parallel", args.workers)
        parallel = time.perf_counter() - start
        n_objects = stats["n_objects"]

        settings = Settings.of(cfg, cats, 0, Path(tmp) / "serial")
        database, renderer = _worker_state(settings)
        jobs = plan_jobs(cfg, cats, 0)
        timings: dict[str, float] = {}
        start = time.perf_counter()
        for job in jobs:
            synthesize_image(job, settings, timings)
        serial = time.perf_counter() - start

        plans = [plan_scene(np.random.default_rng([0, j.stream, j.index]), database, j.category, cfg.width,
                            cfg.height, cfg.max_objects, j.source == "pascal", look(j.look)) for j in jobs]
        start = time.perf_counter()
        for plan in plans:
            render_scene(renderer, plan)
        render_only = time.perf_counter() - start

    print(f"{len(jobs)} images, {n_objects} objects at {cfg.width}x{cfg.height}")
    print(f"{'step':<22}{'seconds':>9}{'objects/s':>11}{'share':>8}")
    for step in STEPS:
        print(f"{step:<22}{timings[step]:>9.2f}{n_objects / timings[step]:>11.0f}{timings[step] / serial:>8.2f}")
    print(f"{'whole, 1 process':<22}{serial:>9.2f}{n_objects / serial:>11.0f}{1.0:>8.2f}")
    print(f"{'renderer alone':<22}{render_only:>9.2f}{n_objects / render_only:>11.0f}{render_only / serial:>8.2f}")
    print(f"{f'whole, {args.workers} workers':<22}{parallel:>9.2f}{n_objects / parallel:>11.0f}{parallel / serial:>8.2f}")
    print(f"parallel speed-up {serial / parallel:.2f}x; renderer / whole (1 process) = {render_only / serial:.2f}")


if __name__ == "__main__":
    main()
