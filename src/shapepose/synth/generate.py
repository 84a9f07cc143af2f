"""Generating the whole SynthPascal dataset, in parallel and deterministically, and its summary.

Image ``i`` draws everything from ``np.random.default_rng([seed, i])``, so the output does not depend
on the number of workers. Images ``0 .. train_images-1`` are the training split: most are ImageNet-
style single-category images under ``{cat}_imagenet`` (listed in ``Image_sets``), about a third are
VOC ``train`` images under ``{cat}_pascal``; the test images are VOC ``val`` images under
``{cat}_pascal``, where co-occurring categories may share an image (one file per category folder).
"""

from __future__ import annotations

import multiprocessing
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from shapepose.atomic import atomic_path
from shapepose.config import SynthConfig
from shapepose.data.instances import FLAG_COLUMNS, default_mask
from shapepose.synth import render
from shapepose.synth.cad import CadModel, build_database
from shapepose.synth.scenes import composite_scene, plan_scene, render_scene
from shapepose.synth.writer import ObjectAnnotation, write_annotation, write_cad, write_image_sets

SYNSETS = {"aeroplane": "n02691156", "bicycle": "n02834778", "boat": "n02858304", "bottle": "n02876657",
           "bus": "n02924116", "car": "n02958343", "chair": "n03001627", "diningtable": "n03201208",
           "motorbike": "n03790512", "sofa": "n04256520", "train": "n04468005", "tvmonitor": "n03211117"}
VOC_TRAIN_FRACTION = 0.3
IMAGENET_VAL_EVERY = 5
STEPS = ("build", "render", "composite", "encode", "write")


@dataclass(frozen=True)
class Job:
    """What image ``index`` is: its split, main category and where it goes."""

    index: int
    split: str          # "train" | "test"
    category: str
    source: str         # "imagenet" | "pascal"
    image_id: str
    list_split: str     # imagenet: train | val (both used for training); pascal: VOC train | val


@dataclass(frozen=True)
class Settings:
    categories: tuple[str, ...]
    seed: int
    width: int
    height: int
    max_objects: int
    cad_scale: int
    out_dir: str


def plan_jobs(cfg: SynthConfig, categories: list[str], seed: int) -> list[Job]:
    """The image list: train images first, then test images, categories in turn."""
    jobs = []
    for index in range(cfg.train_images + cfg.test_images):
        train = index < cfg.train_images
        local = index if train else index - cfg.train_images
        category = categories[local % len(categories)]
        rng = np.random.default_rng([seed, index, 1])
        if train and rng.random() >= VOC_TRAIN_FRACTION:
            list_split = "val" if local % IMAGENET_VAL_EVERY == IMAGENET_VAL_EVERY - 1 else "train"
            jobs.append(Job(index, "train", category, "imagenet", f"{SYNSETS[category]}_{index}", list_split))
        else:
            image_id = f"{2008 + index % 5}_{index:06d}"
            jobs.append(Job(index, "train" if train else "test", category, "pascal", image_id,
                            "train" if train else "val"))
    return jobs


_WORKER: dict[tuple, tuple[dict[str, list[CadModel]], render.Renderer]] = {}


def _worker_state(settings: Settings) -> tuple[dict[str, list[CadModel]], render.Renderer]:
    key = (settings.categories, settings.cad_scale, settings.width, settings.height)
    if key not in _WORKER:
        _WORKER.clear()
        _WORKER[key] = (build_database(list(settings.categories), settings.cad_scale),
                        render.Renderer(settings.width, settings.height))
    return _WORKER[key]


def _object_summary(obj: ObjectAnnotation) -> dict:
    x1, y1, x2, y2 = obj.bbox
    vp = obj.viewpoint
    return {"category": obj.category, "bbox": [x1, y1, x2, y2], "truncated": obj.truncated,
            "occluded": obj.occluded, "difficult": obj.difficult,
            "azimuth": None if vp is None else vp.azimuth, "elevation": None if vp is None else vp.elevation,
            "cad_index": obj.cad_index}


def synthesize_image(job: Job, settings: Settings, timings: dict[str, float] | None = None) -> dict:
    """Make, encode and write one image and its annotation files; returns its summary.

    ``timings`` (optional) accumulates seconds per step (``STEPS``) for the benchmark.
    """
    database, renderer = _worker_state(settings)
    rng = np.random.default_rng([settings.seed, job.index])
    clock = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        if timings is not None:
            timings[step] = timings.get(step, 0.0) + now - clock
        clock = now

    plan = plan_scene(rng, database, job.category, settings.width, settings.height, settings.max_objects,
                      mixed=job.source == "pascal")
    lap("build")
    rendered = render_scene(renderer, plan)
    lap("render")
    scene = composite_scene(rng, rendered)
    lap("composite")
    quality = int(rng.integers(60, 96))
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok, "JPEG encoding failed"
    lap("encode")
    posed = [o for o in scene.objects if o.viewpoint is not None]
    present = sorted({o.category for o in posed})
    difficult_only = sorted(c for c in present if all(o.difficult for o in posed if o.category == c))
    ext = "jpg" if job.source == "pascal" else "JPEG"
    root = Path(settings.out_dir)
    for cat in present:
        folder = f"{cat}_{job.source}"
        image_dir = root / "Images" / folder
        image_dir.mkdir(parents=True, exist_ok=True)
        (image_dir / f"{job.image_id}.{ext}").write_bytes(jpeg.tobytes())
        write_annotation(root / "Annotations" / folder / f"{job.image_id}.mat", f"{job.image_id}.{ext}",
                         folder, settings.width, settings.height, scene.objects)
    lap("write")
    return {"index": job.index, "image_id": job.image_id, "split": job.split, "source": job.source,
            "list_split": job.list_split, "category": job.category, "present": present,
            "difficult_only": difficult_only, "ext": ext,
            "objects": [_object_summary(o) for o in scene.objects]}


def _run(args: tuple[Job, Settings]) -> dict:
    return synthesize_image(*args)


def _results(jobs: list[Job], settings: Settings, workers: int) -> Iterator[dict]:
    tasks = [(job, settings) for job in jobs]
    if workers <= 1 or len(jobs) < 2 * workers:
        yield from map(_run, tasks)
        return
    # A forked child must not inherit a live GL context; spawn when this process already has one.
    method = "spawn" if render.has_context() else "fork"
    with multiprocessing.get_context(method).Pool(workers) as pool:
        yield from pool.imap(_run, tasks, chunksize=max(1, min(16, len(jobs) // (8 * workers))))


def generate_dataset(cfg: SynthConfig, categories: list[str], seed: int, out_dir: Path,
                     workers: int) -> dict:
    """Write SynthPascal into ``out_dir`` (PASCAL3D+ layout); returns per-image summaries and counts."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    categories = list(categories)
    for category, models in build_database(categories, cfg.cad_scale).items():
        write_cad(out_dir, category, models)
    settings = Settings(tuple(categories), int(seed), cfg.width, cfg.height, cfg.max_objects, cfg.cad_scale,
                        str(out_dir))
    jobs = plan_jobs(cfg, categories, seed)
    start = time.perf_counter()
    images = list(tqdm(_results(jobs, settings, workers), total=len(jobs), desc="synthesize",
                       unit="img", disable=None))
    seconds = time.perf_counter() - start
    imagenet: dict[str, dict[str, list[str]]] = {}
    voc: dict[str, list[tuple[str, set[str], set[str]]]] = {"train": [], "val": []}
    for img in images:
        if not img["present"]:
            continue
        if img["source"] == "imagenet":
            for cat in img["present"]:
                imagenet.setdefault(cat, {}).setdefault(img["list_split"], []).append(img["image_id"])
        else:
            voc[img["list_split"]].append((img["image_id"], set(img["present"]), set(img["difficult_only"])))
    write_image_sets(out_dir, categories, imagenet, voc)
    n_objects = sum(len(img["objects"]) for img in images)
    return {"images": images, "categories": categories, "seconds": seconds, "n_images": len(images),
            "n_objects": n_objects, "width": cfg.width, "height": cfg.height}


# ---------------------------------------------------------------- summary


def _histogram_table(title: str, rows: dict[str, np.ndarray], edges: np.ndarray, unit: str) -> list[str]:
    labels = [f"{edges[i]:g}-{edges[i + 1]:g}" for i in range(len(edges) - 1)]
    lines = [f"### {title}", "", f"| category | " + " | ".join(f"{lab} {unit}" for lab in labels) + " |",
             "|---|" + "---:|" * len(labels)]
    for name, values in rows.items():
        counts, _ = np.histogram(values, bins=edges)
        lines.append(f"| {name} | " + " | ".join(str(int(c)) for c in counts) + " |")
    return lines + [""]


def stats_markdown(stats: dict) -> str:
    """``reports/synth_stats.md``: objects per category and split, flag fractions, box-size and
    viewpoint histograms."""
    cats = stats["categories"]
    objs = [(img["split"], o) for img in stats["images"] for o in img["objects"]]
    posed = [(s, o) for s, o in objs if o["azimuth"] is not None]
    lines = ["# SynthPascal statistics", "",
             f"{stats['n_images']} images of {stats['width']}x{stats['height']} px, {stats['n_objects']} objects "
             f"({sum(1 for _, o in objs if o['category'] == 'person')} of other VOC classes: person)."
             " (No timings here: the same seed must give the same file.)", "",
             "## Objects per category and split", "",
             "| category | train | test | test default | occluded | truncated | difficult |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for cat in cats + ["all"]:
        sel = [(s, o) for s, o in posed if cat == "all" or o["category"] == cat]
        test = [o for s, o in sel if s == "test"]
        n = max(len(sel), 1)
        lines.append(f"| {cat} | {sum(1 for s, _ in sel if s == 'train')} | {len(test)} | "
                     f"{sum(1 for o in test if bool(default_mask(o)))} | "
                     f"{sum(o['occluded'] for _, o in sel) / n:.2f} | {sum(o['truncated'] for _, o in sel) / n:.2f} | "
                     f"{sum(o['difficult'] for _, o in sel) / n:.2f} |")
    lines += ["", "Occluded / truncated / difficult: fractions of all posed objects of the category.", "",
              "## Histograms (all splits)", ""]
    size = {c: np.array([max(o["bbox"][2] - o["bbox"][0], o["bbox"][3] - o["bbox"][1])
                         for _, o in posed if o["category"] == c]) for c in cats}
    az = {c: np.array([o["azimuth"] for _, o in posed if o["category"] == c]) for c in cats}
    el = {c: np.array([o["elevation"] for _, o in posed if o["category"] == c]) for c in cats}
    top = max(stats["width"], stats["height"])
    lines += _histogram_table("Box size (longer side of the visible box)", size,
                              np.array([0, 25, 50, 100, 200, max(top, 201)]), "px")
    lines += _histogram_table("Azimuth", az, np.arange(0, 361, 45), "deg")
    lines += _histogram_table("Elevation", el, np.array([-90, -10, 0, 10, 20, 30, 45, 90]), "deg")
    return "\n".join(lines)


def contact_sheet(stats: dict, root: Path, per_category: int = 4, tile: int = 160) -> np.ndarray:
    """A grid (RGB uint8): per category a few test images with their objects' boxes (green: the
    default set, orange truncated/occluded/difficult, grey other classes)."""
    root = Path(root)
    rows = []
    for cat in stats["categories"]:
        picks = [img for img in stats["images"] if img["category"] == cat and cat in img["present"]]
        picks = sorted(picks, key=lambda img: (img["split"] != "test", img["index"]))[:per_category]
        tiles = []
        for img in picks:
            path = root / "Images" / f"{cat}_{img['source']}" / f"{img['image_id']}.{img['ext']}"
            pic = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
            for o in img["objects"]:
                colour = (160, 160, 160) if o["azimuth"] is None else ((0, 220, 0) if bool(default_mask(o)) else (255, 140, 0))
                x1, y1, x2, y2 = o["bbox"]
                cv2.rectangle(pic, (x1, y1), (x2 - 1, y2 - 1), colour, 2)
            scale = tile / max(pic.shape[:2])
            pic = cv2.resize(pic, (int(pic.shape[1] * scale), int(pic.shape[0] * scale)), interpolation=cv2.INTER_AREA)
            canvas = np.full((int(tile * 0.75), tile, 3), 255, np.uint8)
            canvas[:min(pic.shape[0], canvas.shape[0]), :pic.shape[1]] = pic[:canvas.shape[0]]
            tiles.append(canvas)
        while len(tiles) < per_category:
            tiles.append(np.full((int(tile * 0.75), tile, 3), 255, np.uint8))
        label = np.full((int(tile * 0.75), 110, 3), 255, np.uint8)
        cv2.putText(label, cat, (4, label.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label] + tiles, axis=1))
    return np.concatenate(rows, axis=0)


def write_png(path: Path, image: np.ndarray) -> None:
    """An RGB uint8 image as PNG, atomically."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert ok, "PNG encoding failed"
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.tobytes())


def flag_counts(stats: dict) -> Counter:
    """Counts of posed objects by flag (for logs and the benchmark)."""
    counts: Counter = Counter()
    for img in stats["images"]:
        for o in img["objects"]:
            if o["azimuth"] is None:
                counts["other_class"] += 1
                continue
            counts["posed"] += 1
            counts["default"] += bool(default_mask(o))
            for flag in FLAG_COLUMNS:
                counts[flag] += bool(o[flag])
    return counts
