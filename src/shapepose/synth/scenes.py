"""SynthPascal scenes: jittered CAD instances posed with photo-like viewpoint priors, rendered over
natural-photo backgrounds with clutter, occluders, other VOC classes, truncation, blur and noise.

One scene is made in steps the benchmark times separately: :func:`plan_scene` (build: choose and
jitter the instances, paint them, pose them), :func:`render_scene` (render: the scene and each
object alone, for the visible fraction), :func:`composite_scene` (background, occluders, persons,
photo degradations, annotations), then the caller encodes and writes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from shapepose.geometry.camera import extrinsics_cv, project_cv
from shapepose.geometry.rotations import euler_to_matrix, matmul
from shapepose.synth.backgrounds import Surfaces, background, fill_mask, mask_box
from shapepose.synth.cad import CadModel
from shapepose.synth.looks import Look, paint, paint_scheme, sample_light
from shapepose.synth.render import Renderer, RenderItem, RenderResult
from shapepose.synth.writer import ObjectAnnotation, Viewpoint

NOISE_BANK = 1 << 22        # values in the sensor-noise bank (more than any image's pixels x 3)
NOISE_SEED = 20190527
OCCLUDED_BELOW = 0.85      # visible fraction under which an object is flagged occluded
DIFFICULT_BELOW = 0.25     # visible fraction under which it is flagged difficult
CO_OCCURRING = (("car", "bus", "motorbike", "bicycle"),
                ("chair", "diningtable", "sofa", "tvmonitor", "bottle"))


@dataclass
class PlacedObject:
    """An instance of a CAD prototype, painted and posed."""

    category: str
    cad_index: int
    viewpoint: Viewpoint
    item: RenderItem
    keypoints: dict[str, np.ndarray]


@dataclass
class ScenePlan:
    """Everything drawn in one image, decided before rendering."""

    width: int
    height: int
    objects: list[PlacedObject]
    light_dir: np.ndarray
    ambient: float
    surfaces: Surfaces


@dataclass
class RenderedScene:
    plan: ScenePlan
    result: RenderResult
    alone_pixels: list[int]    # each object's in-image pixels when rendered alone


@dataclass
class Scene:
    image: np.ndarray                          # (H,W,3) uint8, before JPEG
    objects: list[ObjectAnnotation]
    visible_fraction: list[float] = field(default_factory=list)


# ---------------------------------------------------------------- viewpoints


def _von_mises_deg(rng: np.random.Generator, mean: float, kappa: float) -> float:
    return float(np.rad2deg(rng.vonmises(np.deg2rad(mean), kappa)))


def _peaked_azimuth(rng: np.random.Generator, peaks: tuple[float, ...], weights: tuple[float, ...],
                    kappa: float, uniform: float) -> float:
    if rng.random() < uniform:
        return float(rng.uniform(0, 360))
    k = rng.choice(len(peaks), p=np.asarray(weights) / np.sum(weights))
    return _von_mises_deg(rng, peaks[k], kappa) % 360.0


def sample_viewpoint(category: str, rng: np.random.Generator,
                     uniform_azimuth: bool = False) -> tuple[float, float, float]:
    """(azimuth, elevation, theta) in degrees from the category's photo-like prior; with
    ``uniform_azimuth`` the azimuth is uniform on [0, 360) instead (elevation and theta keep it)."""
    if category in ("car", "bus", "train", "motorbike", "bicycle"):
        peaks, weights = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0), (3, 2, 3, 1, 2, 1, 3, 2)
        if category == "train":
            peaks, weights = (20.0, 340.0, 90.0, 270.0), (3, 3, 1, 1)
        az = _peaked_azimuth(rng, peaks, weights, 12.0, 0.2)
        el = float(np.clip(rng.normal(7.0, 7.0), -5.0, 40.0))
    elif category in ("bottle", "tvmonitor"):
        az = _peaked_azimuth(rng, (0.0, 30.0, 330.0), (4, 1, 1), 8.0, 0.15)
        el = float(np.clip(rng.normal(8.0, 10.0), -20.0, 50.0))
    elif category == "aeroplane":
        az = _peaked_azimuth(rng, (90.0, 270.0, 30.0, 330.0), (2, 2, 1, 1), 2.0, 0.45)
        el = float(np.clip(rng.normal(5.0, 18.0), -45.0, 60.0))
    elif category == "boat":
        az = _peaked_azimuth(rng, (90.0, 270.0, 45.0, 315.0), (3, 3, 1, 1), 6.0, 0.3)
        el = float(np.clip(rng.normal(10.0, 8.0), -5.0, 45.0))
    else:  # chair, sofa, diningtable: seen from a standing person, front and three-quarter views
        az = _peaked_azimuth(rng, (0.0, 40.0, 320.0, 90.0, 270.0), (3, 2, 2, 1, 1), 6.0, 0.25)
        el = float(np.clip(rng.normal(18.0, 9.0), -5.0, 60.0))
    theta = float(np.clip(rng.normal(0.0, 4.0), -15.0, 15.0))
    if uniform_azimuth:
        az = float(rng.uniform(0.0, 360.0))
    return az, el, theta


# ---------------------------------------------------------------- instances


def jitter_instance(model: CadModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and face->part index of an instance: every part scaled about its centre
    (a few % to ~15 % per axis) and shifted slightly, then the whole anisotropically rescaled."""
    strength = rng.uniform(0.03, 0.1)
    verts = []
    for part in model.parts:
        centre = part.vertices.mean(axis=0)
        scale = np.clip(1.0 + rng.normal(0.0, strength, 3), 0.85, 1.15)
        shift = rng.normal(0.0, strength * 0.08, 3)
        verts.append((part.vertices - centre) * scale + centre + shift)
    overall = np.clip(1.0 + rng.normal(0.0, 0.04, 3), 0.9, 1.1)
    vertices = np.concatenate(verts) * overall
    return vertices, model.faces, model.face_parts


# ---------------------------------------------------------------- planning


def _box_at(item: RenderItem, distance: float) -> np.ndarray:
    """Projected extent (x0, y0, x1, y1) relative to the projected origin at ``distance``."""
    uv = project_cv(item.vertices, item.rotation, distance, item.focal, item.viewport, 0.0, 0.0)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def _companions(category: str, categories: list[str], rng: np.random.Generator, count: int,
                mixed: bool) -> list[str]:
    others = [category]
    for group in CO_OCCURRING:
        if category in group:
            others = [c for c in group if c in categories]
    out = []
    for _ in range(count):
        out.append(category if (not mixed or rng.random() < 0.6) else str(rng.choice(others)))
    return out


def plan_scene(rng: np.random.Generator, database: dict[str, list[CadModel]], category: str,
               width: int, height: int, max_objects: int, mixed: bool, look: Look) -> ScenePlan:
    """Choose, jitter, paint and pose the objects of one image whose main category is ``category``.

    ``mixed`` lets other (co-occurring) categories join, as in VOC photos; otherwise all objects
    share the category, as in the ImageNet part of PASCAL3D+. ``look`` decides paint, light,
    shading, surfaces and the azimuth prior; sizes and placement do not depend on it.
    """
    n = 1 + int(rng.choice(3, p=(0.55, 0.3, 0.15)))
    n = min(n, max_objects)
    cats = [category] + _companions(category, list(database), rng, n - 1, mixed)
    short = min(width, height)
    s_min = max(16.0, 25.0 * short / 240.0)
    s_max = 0.95 * max(width, height)
    objects = []
    for k, cat in enumerate(cats):
        models = database[cat]
        cad_index = int(rng.integers(len(models)))
        model = models[cad_index]
        vertices, faces, face_parts = jitter_instance(model, rng)
        colours = paint(model, vertices, face_parts, rng, paint_scheme(rng, look))
        smooth = bool(rng.random() < look.smooth_p)
        az, el, theta = sample_viewpoint(cat, rng, look.uniform_azimuth)
        rotation = euler_to_matrix(az, el, theta)
        item = RenderItem(vertices, faces, rotation, 1.0, 0.0, 0.0, colors=colours, smooth=smooth)
        u = rng.random() ** (0.6 if k == 0 else 1.3)
        size = s_min * (s_max / s_min) ** u
        ref = 20.0
        box = _box_at(item, ref)
        distance = float(np.clip(ref * max(box[2] - box[0], box[3] - box[1]) / size, 1.5, 100.0))
        box = _box_at(item, distance)
        bw, bh = box[2] - box[0], box[3] - box[1]
        if rng.random() < 0.12 or bw > width or bh > height:
            cx = rng.uniform(-0.3 * bw, width + 0.3 * bw)
            cy = rng.uniform(-0.2 * bh, height + 0.2 * bh)
            cx, cy = np.clip(cx, 0, width - 1), np.clip(cy, 0, height - 1)
        else:
            cx = rng.uniform(bw / 2, width - bw / 2)
            cy = rng.uniform(bh / 2, height - bh / 2)
        px, py = float(cx - (box[0] + box[2]) / 2), float(cy - (box[1] + box[3]) / 2)
        item.distance, item.px, item.py = distance, px, py
        vp = Viewpoint(az, el, theta, distance, px, py)
        objects.append(PlacedObject(cat, cad_index, vp, item, model.keypoints))
    light = sample_light(rng, look.light)
    return ScenePlan(width, height, objects, light.direction, light.ambient, look.surfaces)


# ---------------------------------------------------------------- rendering and compositing


def _overlaps(box: np.ndarray, others: list[np.ndarray]) -> bool:
    return any(box[0] < o[2] and o[0] < box[2] and box[1] < o[3] and o[1] < box[3] for o in others)


def render_scene(renderer: Renderer, plan: ScenePlan) -> RenderedScene:
    """The scene in one depth buffer, plus each object's own pixel count when rendered alone
    (rendered again alone only when its projected box meets another object's)."""
    items = [o.item for o in plan.objects]
    result = renderer.render(items, light_dir=plan.light_dir, ambient=plan.ambient)
    boxes = [_box_at(it, it.distance) + np.array([it.px, it.py, it.px, it.py]) for it in items]
    alone = []
    for i, it in enumerate(items):
        if _overlaps(boxes[i], boxes[:i] + boxes[i + 1:]):
            alone.append(int((renderer.render([it], light_dir=plan.light_dir,
                                              ambient=plan.ambient).instance == 1).sum()))
        else:
            alone.append(int((result.instance == i + 1).sum()))
    return RenderedScene(plan, result, alone)


def _blob_mask(rng: np.random.Generator, width: int, height: int, box: tuple[int, int, int, int],
               person: bool) -> np.ndarray:
    """A filled person silhouette (head, torso, legs) or a random polygon/ellipse inside ``box``."""
    mask = np.zeros((height, width), np.uint8)
    x0, y0, x1, y1 = box
    w, h = max(x1 - x0, 4), max(y1 - y0, 4)
    if person:
        cx = (x0 + x1) // 2
        cv2.circle(mask, (cx, y0 + h // 8), max(h // 9, 2), 1, -1)
        cv2.ellipse(mask, (cx, y0 + int(h * 0.42)), (max(w // 3, 2), max(int(h * 0.2), 2)), 0, 0, 360, 1, -1)
        for s in (-1, 1):
            cv2.line(mask, (cx + s * w // 8, y0 + int(h * 0.58)), (cx + s * w // 5, y1), 1, max(w // 8, 1))
            cv2.line(mask, (cx + s * w // 4, y0 + int(h * 0.3)), (cx + s * w // 2, y0 + int(h * 0.55)), 1, max(w // 12, 1))
    elif rng.random() < 0.5:
        cv2.ellipse(mask, ((x0 + x1) // 2, (y0 + y1) // 2), (w // 2, h // 2), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    else:
        pts = np.stack([rng.integers(x0, x0 + w, 6), rng.integers(y0, y0 + h, 6)], 1).astype(np.int32)
        cv2.fillPoly(mask, [cv2.convexHull(pts)], 1)
    return mask.astype(bool)


def _occluder_box(rng: np.random.Generator, target: tuple[int, int, int, int], width: int,
                  height: int, person: bool) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = target
    bw, bh = max(x1 - x0, 4), max(y1 - y0, 4)
    if person:
        h = int(rng.uniform(0.6, 1.4) * bh)
        w = max(int(h * rng.uniform(0.3, 0.45)), 4)
    else:
        w, h = int(rng.uniform(0.25, 0.6) * bw) + 3, int(rng.uniform(0.25, 0.6) * bh) + 3
    cx = int(rng.uniform(x0 - w * 0.3, x1 + w * 0.3))
    cy = int(rng.uniform(y0, y1 + h * 0.3))
    return cx - w // 2, cy - h // 2, cx + w // 2, cy + h // 2


def _keypoints(obj: PlacedObject, index: int, result: RenderResult, occluder: np.ndarray,
               width: int, height: int) -> dict[str, tuple[float, float, int]]:
    """Projected keypoints with a status: 1 visible, 2 self-occluded, 3 occluded, 4 outside."""
    if not obj.keypoints:
        return {}
    names = list(obj.keypoints)
    points = np.stack([obj.keypoints[n] for n in names])
    vp = obj.viewpoint
    uv = project_cv(points, obj.item.rotation, vp.distance, vp.focal, vp.viewport, vp.px, vp.py)
    depth = matmul(points, extrinsics_cv(obj.item.rotation, vp.distance)[0].T)[:, 2] + vp.distance
    out = {}
    for name, (u, v), z in zip(names, uv, depth):
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < width and 0 <= iv < height):
            status = 4
        elif occluder[iv, iu] or result.instance[iv, iu] not in (0, index + 1):
            status = 3
        elif result.instance[iv, iu] == index + 1 and z > result.depth[iv, iu] + 0.03:
            status = 2
        else:
            status = 1
        out[name] = (float(u), float(v), status)
    return out


@functools.lru_cache(maxsize=1)
def _noise_bank() -> np.ndarray:
    """Unit Gaussian sensor noise, made once; an image takes a window at a random offset (drawing
    a fresh normal per pixel cost more than the rest of the degradations together)."""
    return np.random.default_rng(NOISE_SEED).standard_normal(NOISE_BANK, dtype=np.float32)


def _degrade(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Photo-like degradations: defocus/motion blur, sensor noise, exposure."""
    img = image.astype(np.float32)
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.4, 1.4)))
    elif rng.random() < 0.2:
        k = int(rng.integers(3, 7))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2, :] = 1.0 / k
        rot = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        img = cv2.filter2D(img, -1, kernel / max(float(kernel.sum()), 1e-6))
    size = int(np.prod(img.shape))
    start = int(rng.integers(0, len(_noise_bank()) - size + 1))
    noise = _noise_bank()[start:start + size].reshape(img.shape)
    sigma = np.float32(rng.uniform(0, 6))
    gain = float(rng.uniform(0.8, 1.15))
    return cv2.addWeighted(img, gain, noise, float(sigma), 0.0, dtype=cv2.CV_8U)


def composite_scene(rng: np.random.Generator, rendered: RenderedScene) -> Scene:
    """Background, occluders and persons over the render, degradations, and the annotations
    (visible box, truncated/occluded/difficult from the measured visible fraction)."""
    plan, result = rendered.plan, rendered.result
    width, height = plan.width, plan.height
    image = background(rng, width, height, plan.surfaces)
    cv2.copyTo(result.color, (result.instance > 0).astype(np.uint8), image)
    occluder = np.zeros((height, width), bool)
    persons: list[np.ndarray] = []
    full_boxes = []
    for obj in plan.objects:
        vp = obj.viewpoint
        uv = project_cv(obj.item.vertices, obj.item.rotation, vp.distance, vp.focal, vp.viewport, vp.px, vp.py)
        full_boxes.append((uv.min(axis=0), uv.max(axis=0)))
    for k in range(int(rng.choice(3, p=(0.8, 0.15, 0.05)))):
        target = int(rng.integers(len(plan.objects)))
        own = mask_box(result.instance == target + 1)
        if own is None:
            continue
        person = rng.random() < 0.4
        mask = _blob_mask(rng, width, height, _occluder_box(rng, own, width, height, person), person)
        mask &= ~occluder
        if not mask.any():
            continue
        fill_mask(rng, image, mask, plan.surfaces)
        occluder |= mask
        if person:
            persons.append(mask)
    if rng.random() < 0.08:
        h = int(rng.uniform(0.3, 0.9) * height)
        w = max(int(h * rng.uniform(0.3, 0.45)), 4)
        x0, y0 = int(rng.integers(0, max(width - w, 1))), int(rng.integers(0, max(height - h, 1)))
        mask = _blob_mask(rng, width, height, (x0, y0, x0 + w, y0 + h), True) & ~occluder
        if mask.any():
            fill_mask(rng, image, mask, plan.surfaces)
            occluder |= mask
            persons.append(mask)
    image = _degrade(rng, image)
    short = min(width, height)
    tiny = max(10.0, 20.0 * short / 240.0)
    annotations, fractions = [], []
    for i, obj in enumerate(plan.objects):
        visible = (result.instance == i + 1) & ~occluder
        box = mask_box(visible)
        if box is None:
            continue
        fraction = float(visible.sum()) / max(rendered.alone_pixels[i], 1)
        lo, hi = full_boxes[i]
        truncated = bool(lo[0] < -0.5 or lo[1] < -0.5 or hi[0] > width - 0.5 or hi[1] > height - 0.5)
        difficult = bool(max(box[2] - box[0], box[3] - box[1]) < tiny or fraction < DIFFICULT_BELOW)
        annotations.append(ObjectAnnotation(
            category=obj.category, bbox=box, truncated=truncated, occluded=fraction < OCCLUDED_BELOW,
            difficult=difficult, viewpoint=obj.viewpoint, cad_index=obj.cad_index,
            keypoints=_keypoints(obj, i, result, occluder, width, height)))
        fractions.append(fraction)
    for mask in persons:
        box = mask_box(mask)
        if box is not None:
            annotations.append(ObjectAnnotation(category="person", bbox=box))
            fractions.append(1.0)
    return Scene(image, annotations, fractions)
