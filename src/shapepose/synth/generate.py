"""Generating the whole SynthPascal dataset, in parallel and deterministically, and its summary.

Image ``k`` of a split draws everything from ``np.random.default_rng([seed, stream, k])`` with one
stream per split, so the output does not depend on the number of workers, and the test split does
not change when the training split grows. The training split: most images are ImageNet-style
single-category images under ``{cat}_imagenet`` (listed in ``Image_sets``), about a third are VOC
``train`` images under ``{cat}_pascal``; the test images are VOC ``val`` images under ``{cat}_pascal``,
where co-occurring categories may share an image (one file per category folder). The training split
is drawn with the look ``synth.train_look``, the test split with the ``default`` look.

The appearance-shifted split is a root of its own in the same format (only VOC ``val`` images, the
same CAD models), drawn with the ``shifted`` look (``shapepose.synth.looks``).
"""

from __future__ import annotations

import os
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
from shapepose.parallel import ordered_map
from shapepose.synth import render
from shapepose.synth.cad import CadModel, build_database
from shapepose.synth.looks import look
from shapepose.synth.scenes import composite_scene, plan_scene, render_scene
from shapepose.synth.writer import ObjectAnnotation, write_annotation, write_cad, write_image_sets

SYNSETS = {"aeroplane": "n02691156", "bicycle": "n02834778", "boat": "n02858304", "bottle": "n02876657",
           "bus": "n02924116", "car": "n02958343", "chair": "n03001627", "diningtable": "n03201208",
           "motorbike": "n03790512", "sofa": "n04256520", "train": "n04468005", "tvmonitor": "n03211117"}
VOC_TRAIN_FRACTION = 0.3
IMAGENET_VAL_EVERY = 5
STREAMS = {"train": 0, "test": 1, "shifted": 2}   # one random stream per split
TEST_ID_BASE = 500000    # VOC-style ids of test images start here, apart from the training ids
STEPS = ("build", "render", "composite", "encode", "write")


@dataclass(frozen=True)
class Job:
    """What image ``index`` of its split is: main category, where it goes and how it looks."""

    index: int          # 0-based within the split
    split: str          # "train" | "test" (the shifted split is the test split of its own root)
    stream: int         # the split's random stream (STREAMS)
    category: str
    source: str         # "imagenet" | "pascal"
    image_id: str
    list_split: str     # imagenet: train | val (both used for training); pascal: VOC train | val
    look: str           # shapepose.synth.looks.LOOKS key


@dataclass(frozen=True)
class Settings:
    """The part of a run every image needs, small and picklable for the worker pool."""

    categories: tuple[str, ...]
    seed: int
    width: int
    height: int
    max_objects: int
    cad_scale: int
    models_per_category: int | None
    out_dir: str

    @classmethod
    def of(cls, cfg: SynthConfig, categories: list[str], seed: int, out_dir: Path) -> "Settings":
        """What every image of a run shares: ``cfg``'s sizes, the categories, seed and output root."""
        return cls(tuple(categories), int(seed), cfg.width, cfg.height, cfg.max_objects, cfg.cad_scale,
                   cfg.models_per_category, str(out_dir))


def _voc_id(local: int, base: int) -> str:
    return f"{2008 + local % 5}_{base + local:06d}"


def plan_jobs(cfg: SynthConfig, categories: list[str], seed: int) -> list[Job]:
    """The image list of the main root: train images first, then test images, categories in turn."""
    jobs = []
    stream = STREAMS["train"]
    for local in range(cfg.train_images):
        category = categories[local % len(categories)]
        rng = np.random.default_rng([seed, stream, local, 1])
        if rng.random() >= VOC_TRAIN_FRACTION:
            list_split = "val" if local % IMAGENET_VAL_EVERY == IMAGENET_VAL_EVERY - 1 else "train"
            jobs.append(Job(local, "train", stream, category, "imagenet", f"{SYNSETS[category]}_{local}",
                            list_split, cfg.train_look))
        else:
            jobs.append(Job(local, "train", stream, category, "pascal", _voc_id(local, 0), "train",
                            cfg.train_look))
    return jobs + _test_jobs(cfg.test_images, categories, "test", "default")


def plan_shifted_jobs(cfg: SynthConfig, categories: list[str]) -> list[Job]:
    """The image list of the appearance-shifted root: VOC val images only, the ``shifted`` look."""
    return _test_jobs(cfg.shifted_images, categories, "shifted", "shifted")


def _test_jobs(count: int, categories: list[str], stream_name: str, look_name: str) -> list[Job]:
    return [Job(local, "test", STREAMS[stream_name], categories[local % len(categories)], "pascal",
                _voc_id(local, TEST_ID_BASE), "val", look_name) for local in range(count)]


_WORKER: dict[tuple, tuple[dict[str, list[CadModel]], render.Renderer]] = {}


def _worker_state(settings: Settings) -> tuple[dict[str, list[CadModel]], render.Renderer]:
    key = (settings.categories, settings.cad_scale, settings.models_per_category, settings.width,
           settings.height)
    if key not in _WORKER:
        _WORKER.clear()
        _WORKER[key] = (build_database(list(settings.categories), settings.cad_scale,
                                       settings.models_per_category),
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
    rng = np.random.default_rng([settings.seed, job.stream, job.index])
    clock = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        if timings is not None:
            timings[step] = timings.get(step, 0.0) + now - clock
        clock = now

    plan = plan_scene(rng, database, job.category, settings.width, settings.height, settings.max_objects,
                      mixed=job.source == "pascal", look=look(job.look))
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


def _one_thread_per_worker() -> None:
    """Pool initializer: each worker process uses one core (OpenCV and Mesa's llvmpipe would
    otherwise each start a thread per core in every worker)."""
    cv2.setNumThreads(1)
    os.environ["LP_NUM_THREADS"] = "1"


def _results(jobs: list[Job], settings: Settings, workers: int) -> Iterator[dict]:
    # A forked child must not inherit a live GL context; spawn when this process already has one.
    method = "spawn" if render.has_context() else "fork"
    return ordered_map(_run, [(job, settings) for job in jobs], workers, method=method,
                       initializer=_one_thread_per_worker)


def generate_dataset(cfg: SynthConfig, categories: list[str], seed: int, out_dir: Path,
                     workers: int, shifted: bool = False) -> dict:
    """Write SynthPascal into ``out_dir`` (PASCAL3D+ layout): the main root (train and test splits),
    or with ``shifted`` the appearance-shifted root; returns per-image summaries and counts."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    categories = list(categories)
    for category, models in build_database(categories, cfg.cad_scale, cfg.models_per_category).items():
        write_cad(out_dir, category, models)
    settings = Settings.of(cfg, categories, seed, out_dir)
    jobs = plan_shifted_jobs(cfg, categories) if shifted else plan_jobs(cfg, categories, seed)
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
            "n_objects": n_objects, "width": cfg.width, "height": cfg.height, "train_look": cfg.train_look}


# ---------------------------------------------------------------- summary


def _histogram_table(title: str, rows: dict[str, np.ndarray], edges: np.ndarray, unit: str) -> list[str]:
    labels = [f"{edges[i]:g}-{edges[i + 1]:g}" for i in range(len(edges) - 1)]
    lines = [f"### {title}", "", "| | " + " | ".join(f"{lab} {unit}" for lab in labels) + " |",
             "|---|" + "---:|" * len(labels)]
    for name, values in rows.items():
        counts, _ = np.histogram(values, bins=edges)
        share = counts / max(int(counts.sum()), 1)
        lines.append(f"| {name} | " + " | ".join(f"{c} ({f:.2f})" for c, f in zip(counts, share)) + " |")
    return lines + [""]


def _posed(stats: dict, split: str) -> list[dict]:
    return [o for img in stats["images"] if img["split"] == split for o in img["objects"]
            if o["azimuth"] is not None]


def _box_side(obj: dict) -> int:
    x1, y1, x2, y2 = obj["bbox"]
    return max(x2 - x1, y2 - y1)


def stats_markdown(stats: dict, shifted: dict | None = None) -> str:
    """``reports/synth_stats.md``: objects per category and split, the difficulty of each split
    (flags, box sizes, clutter) and per-split box-size and viewpoint histograms, so that a change
    of the training split can be seen to leave the test split's distributions alone."""
    cats = stats["categories"]
    splits = {"train": (stats, "train"), "test": (stats, "test")}
    if shifted is not None and shifted["images"]:
        splits["shifted"] = (shifted, "test")
    posed = {name: _posed(src, split) for name, (src, split) in splits.items()}
    images = {name: [img for img in src["images"] if img["split"] == split]
              for name, (src, split) in splits.items()}
    n_other = stats["n_objects"] + (shifted["n_objects"] if shifted else 0) - sum(map(len, posed.values()))
    lines = ["# SynthPascal statistics", "",
             f"{sum(map(len, images.values()))} images of {stats['width']}x{stats['height']} px, "
             f"{sum(map(len, posed.values()))} posed objects and {n_other} objects of other VOC classes "
             "(person). Splits: `train` (look `" + str(stats.get("train_look", "?")) + "`), `test` (look "
             "`default`) and `shifted` (the appearance-shifted test root, look `shifted`). "
             "No timings here: the same seed must give the same file.", "",
             "## Objects per category and split", "",
             "| category | " + " | ".join(f"{n} | {n} default" if n != "train" else n for n in splits) + " |",
             "|---|" + "---:|" * (2 * len(splits) - 1)]
    for cat in cats + ["all"]:
        cells = []
        for name in splits:
            sel = [o for o in posed[name] if cat == "all" or o["category"] == cat]
            cells.append(str(len(sel)))
            if name != "train":
                cells.append(str(sum(bool(default_mask(o)) for o in sel)))
        lines.append(f"| {cat} | " + " | ".join(cells) + " |")
    lines += ["", "## Difficulty of each split", "",
              "Fractions of the split's posed objects; box side = longer side of the visible box.", "",
              "| split | images | posed objects | per image | other-class per image | occluded | truncated "
              "| difficult | default | box side median (px) | box side < 50 px |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in splits:
        objs, imgs = posed[name], images[name]
        n = max(len(objs), 1)
        others = sum(1 for img in imgs for o in img["objects"] if o["azimuth"] is None)
        sides = np.array([_box_side(o) for o in objs]) if objs else np.zeros(1)
        lines.append(f"| {name} | {len(imgs)} | {len(objs)} | {len(objs) / max(len(imgs), 1):.2f} | "
                     f"{others / max(len(imgs), 1):.2f} | {sum(o['occluded'] for o in objs) / n:.3f} | "
                     f"{sum(o['truncated'] for o in objs) / n:.3f} | {sum(o['difficult'] for o in objs) / n:.3f} | "
                     f"{sum(bool(default_mask(o)) for o in objs) / n:.3f} | {np.median(sides):.0f} | "
                     f"{np.mean(sides < 50):.3f} |")
    lines += ["", "## Histograms per split (all categories)", ""]
    top = max(stats["width"], stats["height"])
    lines += _histogram_table("Box side (longer side of the visible box)",
                              {n: np.array([_box_side(o) for o in posed[n]]) for n in splits},
                              np.array([0, 25, 50, 100, 200, max(top, 201)]), "px")
    lines += _histogram_table("Azimuth", {n: np.array([o["azimuth"] for o in posed[n]]) for n in splits},
                              np.arange(0, 361, 45), "deg")
    lines += _histogram_table("Elevation", {n: np.array([o["elevation"] for o in posed[n]]) for n in splits},
                              np.array([-90, -10, 0, 10, 20, 30, 45, 90]), "deg")
    return "\n".join(lines)


def contact_sheet(stats: dict, root: Path, split: str = "test", title: str | None = None,
                  per_category: int = 2, tile: int = 160, label: bool = True) -> np.ndarray:
    """A grid (RGB uint8): per category a few images of ``split`` with their objects' boxes (green
    in the default subset, orange truncated/occluded/difficult, grey other classes), under a header
    ``title`` (default: the split's name); with ``label`` a first column names the categories."""
    root = Path(root)
    height = int(tile * 0.75)
    rows = []
    for cat in stats["categories"]:
        picks = [img for img in stats["images"]
                 if img["split"] == split and img["category"] == cat and cat in img["present"]][:per_category]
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
            canvas = np.full((height, tile, 3), 255, np.uint8)
            canvas[:min(pic.shape[0], height), :pic.shape[1]] = pic[:height]
            tiles.append(canvas)
        while len(tiles) < per_category:
            tiles.append(np.full((height, tile, 3), 255, np.uint8))
        if label:
            name = np.full((height, 110, 3), 255, np.uint8)
            cv2.putText(name, cat, (4, height // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
            tiles.insert(0, name)
        rows.append(np.concatenate(tiles, axis=1))
    body = np.concatenate(rows, axis=0)
    header = np.full((24, body.shape[1], 3), 255, np.uint8)
    cv2.putText(header, title or f"{split} split", (120 if label else 4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([header, body], axis=0)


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
