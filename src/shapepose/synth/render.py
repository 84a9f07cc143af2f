"""Headless rasterisation with the PASCAL3D+ camera (moderngl, EGL).

Every item is drawn with its own intrinsics K = [[M f, 0, px], [0, M f, py], [0, 0, 1]] and
extrinsics R_cv = diag(1, -1, -1) R, t = (0, 0, d), into one shared depth buffer. Pixel coordinates
are 0-based with the centre of pixel (u, v) at (u, v): in GL window coordinates that is
(u + 0.5, H - v - 0.5). Shading is Lambert plus ambient, two-sided, done on the CPU so the shaders
stay trivial and the output identical on any GL driver: flat (one normal per face) by default, or
smooth (one normal per face corner, averaged over the faces around the vertex that meet it at less
than ``CREASE_DEG``, colours interpolated across the face).

One GL context is created per process and reused by every :class:`Renderer`.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import moderngl
import numpy as np

from shapepose.geometry.camera import extrinsics_cv

_VERTEX_SHADER = """
#version 330
uniform mat4 clip_from_cam;
uniform mat3 rot_cv;
uniform vec3 trans_cv;
in vec3 in_pos;
in vec3 in_color;
out vec3 v_color;
out float v_depth;
void main() {
    vec3 cam = rot_cv * in_pos + trans_cv;
    v_color = in_color;
    v_depth = cam.z;
    gl_Position = clip_from_cam * vec4(cam, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform float item_id;
in vec3 v_color;
in float v_depth;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec2 out_depth_id;
void main() {
    out_color = vec4(v_color, 1.0);
    out_depth_id = vec2(v_depth, item_id);
}
"""

DEFAULT_LIGHT = np.array([-0.4, 0.6, 0.7])   # camera frame (x right, y up, z towards the viewer)
GREY = np.array([0.7, 0.7, 0.7])
CREASE_DEG = 40.0

_CONTEXT: tuple[int, moderngl.Context] | None = None


def gl_context() -> moderngl.Context:
    """The process's headless GL context (EGL), created on first use; a forked child makes its own."""
    global _CONTEXT
    if _CONTEXT is None or _CONTEXT[0] != os.getpid():
        _CONTEXT = (os.getpid(), moderngl.create_standalone_context(backend="egl"))
    return _CONTEXT[1]


def has_context() -> bool:
    """Whether this process already holds a GL context (then it must not fork workers)."""
    return _CONTEXT is not None and _CONTEXT[0] == os.getpid()


@dataclass
class RenderItem:
    """One mesh placed with a PASCAL3D+ viewpoint."""

    vertices: np.ndarray          # (V,3) CAD coordinates
    faces: np.ndarray             # (F,3) int, 0-based
    rotation: np.ndarray          # (3,3) PASCAL3D+ R (CAD -> camera)
    distance: float
    px: float                     # 0-based pixel of the projected CAD origin
    py: float
    focal: float = 1.0
    viewport: float = 3000.0
    colors: np.ndarray | None = None   # (3,) or (F,3) or (V,3) floats in [0,1]; None = grey
    smooth: bool = False               # per-corner normals (crease-aware) instead of per-face


@dataclass
class RenderResult:
    """Colour, camera depth (np.inf on background) and instance ids (0 background, i+1 item i)."""

    color: np.ndarray     # (H,W,3) uint8
    depth: np.ndarray     # (H,W) float32
    instance: np.ndarray  # (H,W) int16


def clip_matrix(focal_px: float, px: float, py: float, width: int, height: int, near: float,
                far: float) -> np.ndarray:
    """GL clip transform of OpenCV camera coordinates (z > 0 forward) for 0-based pixel centres.

    x_ndc = 2 (u + 0.5) / W - 1 and y_ndc = 1 - 2 (v + 0.5) / H with u = f x / z + px,
    v = f y / z + py; depth maps [near, far] to [-1, 1].
    """
    a = (far + near) / (far - near)
    b = -2.0 * far * near / (far - near)
    return np.array([
        [2.0 * focal_px / width, 0.0, 2.0 * (px + 0.5) / width - 1.0, 0.0],
        [0.0, -2.0 * focal_px / height, 1.0 - 2.0 * (py + 0.5) / height, 0.0],
        [0.0, 0.0, a, b],
        [0.0, 0.0, 1.0, 0.0],
    ])


def face_colors(item: RenderItem) -> np.ndarray:
    """The item's colours as one RGB triple per face corner, ``(F,3,3)``."""
    faces = np.asarray(item.faces, np.int64)
    if item.colors is None:
        return np.broadcast_to(GREY, (len(faces), 3, 3))
    colors = np.clip(np.asarray(item.colors, np.float64), 0.0, 1.0)
    if colors.shape == (3,):
        return np.broadcast_to(colors, (len(faces), 3, 3))
    if colors.shape == (len(faces), 3):
        return np.broadcast_to(colors[:, None, :], (len(faces), 3, 3))
    if colors.shape == (len(item.vertices), 3):
        return colors[faces]
    raise ValueError(f"RenderItem.colors: expected (3,), (F,3) or (V,3), got {colors.shape}")


def corner_normals(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray,
                   crease_deg: float = CREASE_DEG) -> np.ndarray:
    """Smooth-shading normals ``(F,3,3)``: for each face corner, the area-weighted mean normal of
    the faces sharing its vertex whose normal is within ``crease_deg`` of the face's own (sharp
    edges stay sharp). ``face_normals`` ``(F,3)`` unnormalised (length = twice the area)."""
    n_faces = len(faces)
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(n_faces), 3)
    order = np.argsort(corner_vertex, kind="stable")
    sorted_vertex = corner_vertex[order]
    starts = np.flatnonzero(np.r_[True, sorted_vertex[1:] != sorted_vertex[:-1]])
    sizes = np.diff(np.r_[starts, len(order)])
    group = np.repeat(np.arange(len(starts)), sizes)                 # group of each sorted corner
    reps = sizes[group]                                              # pairs per sorted corner
    first = np.repeat(np.arange(len(order)), reps)                   # sorted corner i of each pair
    offset = np.arange(len(first)) - np.repeat(np.cumsum(reps) - reps, reps)
    second = starts[group[first]] + offset                           # sorted corner j in i's group
    fi, fj = corner_face[order[first]], corner_face[order[second]]
    unit = face_normals / np.maximum(np.linalg.norm(face_normals, axis=1, keepdims=True), 1e-12)
    keep = np.einsum("ij,ij->i", unit[fi], unit[fj]) > np.cos(np.deg2rad(crease_deg))
    out = np.zeros((3 * n_faces, 3))
    np.add.at(out, order[first[keep]], face_normals[fj[keep]])
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return out.reshape(n_faces, 3, 3)


def shaded_triangles(item: RenderItem, light_dir: np.ndarray, ambient: float) -> np.ndarray:
    """Interleaved (position, colour) per face corner, ``(F*3, 6)`` float32, two-sided shading
    (flat, or smooth when ``item.smooth``)."""
    verts = np.asarray(item.vertices, np.float64)
    faces = np.asarray(item.faces, np.int64)
    tri = verts[faces]                                           # (F,3,3) CAD
    rot = np.asarray(item.rotation, np.float64)
    raw = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = raw @ rot.T
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.maximum(lengths, 1e-12)
    # Camera frame of PASCAL3D+: the viewer looks down -z; the camera sits at (0, 0, d) from the
    # origin, so the face centre relative to the camera is R c - (0, 0, d).
    centres = tri.mean(axis=1) @ rot.T - np.array([0.0, 0.0, item.distance])
    sign = np.where(np.einsum("ij,ij->i", normals, -centres) < 0, -1.0, 1.0)
    light = np.asarray(light_dir, np.float64)
    light = light / np.linalg.norm(light)
    if item.smooth:
        corners = corner_normals(verts, faces, raw) @ rot.T
        lambert = np.clip((corners * sign[:, None, None]) @ light, 0.0, 1.0)[..., None]
    else:
        lambert = np.clip((normals * sign[:, None]) @ light, 0.0, 1.0)[:, None, None]
    shade = ambient + (1.0 - ambient) * lambert
    colors = face_colors(item) * shade
    out = np.concatenate([tri, colors], axis=2).reshape(-1, 6)
    return out.astype(np.float32)


class Renderer:
    """Offscreen renderer of a fixed image size; reuses the process's GL context."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = int(width), int(height)
        self.ctx = gl_context()
        self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        size = (self.width, self.height)
        self._color = self.ctx.renderbuffer(size, components=4)
        self._depth_id = self.ctx.renderbuffer(size, components=2, dtype="f4")
        self._zbuffer = self.ctx.depth_renderbuffer(size)
        self.fbo = self.ctx.framebuffer(color_attachments=[self._color, self._depth_id],
                                        depth_attachment=self._zbuffer)

    def render(self, items: Sequence[RenderItem], background: np.ndarray | None = None,
               light_dir: np.ndarray | None = None, ambient: float = 0.35) -> RenderResult:
        """Draw ``items`` into one depth buffer; ``background`` (H,W,3 uint8) fills empty pixels."""
        light = DEFAULT_LIGHT if light_dir is None else light_dir
        near, far = self._depth_range(items)
        self.fbo.use()
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for index, item in enumerate(items):
            data = shaded_triangles(item, light, ambient)
            if len(data) == 0:
                continue
            rot_cv, t_cv = extrinsics_cv(item.rotation, item.distance)
            clip = clip_matrix(item.viewport * item.focal, item.px, item.py, self.width, self.height,
                               near, far)
            self.program["clip_from_cam"].write(clip.T.astype(np.float32).tobytes())
            self.program["rot_cv"].write(rot_cv.T.astype(np.float32).tobytes())
            self.program["trans_cv"].value = tuple(float(v) for v in t_cv)
            self.program["item_id"].value = float(index + 1)
            vbo = self.ctx.buffer(data.tobytes())
            vao = self.ctx.vertex_array(self.program, [(vbo, "3f 3f", "in_pos", "in_color")])
            vao.render(moderngl.TRIANGLES)
            vao.release()
            vbo.release()
        color = np.frombuffer(self.fbo.read(components=3, attachment=0), np.uint8)
        color = color.reshape(self.height, self.width, 3)[::-1].copy()
        depth_id = np.frombuffer(self.fbo.read(components=2, attachment=1, dtype="f4"), np.float32)
        depth_id = depth_id.reshape(self.height, self.width, 2)[::-1]
        instance = np.rint(depth_id[..., 1]).astype(np.int16)
        depth = np.where(instance > 0, depth_id[..., 0], np.inf).astype(np.float32)
        if background is not None:
            bg = np.asarray(background, np.uint8)
            if bg.shape != color.shape:
                raise ValueError(f"background: expected shape {color.shape}, got {bg.shape}")
            color = np.where(instance[..., None] > 0, color, bg)
        return RenderResult(color=color, depth=depth, instance=instance)

    @staticmethod
    def _depth_range(items: Sequence[RenderItem]) -> tuple[float, float]:
        """Near/far planes that hold every item (radius of its vertices around its origin)."""
        if not items:
            return 0.1, 10.0
        lo, hi = np.inf, 0.0
        for item in items:
            radius = float(np.linalg.norm(np.asarray(item.vertices), axis=1).max(initial=0.0))
            lo = min(lo, item.distance - radius)
            hi = max(hi, item.distance + radius)
        near = max(lo * 0.9, 1e-3)
        return near, max(hi * 1.1, near * 2.0)


@functools.lru_cache(maxsize=4)
def _renderer(width: int, height: int) -> Renderer:
    return Renderer(width, height)


def overlay(image: np.ndarray, item: RenderItem, color=(0, 200, 255), alpha: float = 0.55) -> np.ndarray:
    """``item`` rendered shaded in ``color`` over a copy of ``image`` (H,W,3 uint8), alpha-blended on
    its silhouette, with the silhouette outline drawn; a new uint8 image of the same size."""
    image = np.asarray(image, np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"overlay: expected an (H,W,3) uint8 image, got shape {image.shape}")
    height, width = image.shape[:2]
    tint = np.asarray(color, np.float64) / 255.0
    painted = RenderItem(item.vertices, item.faces, item.rotation, item.distance, item.px, item.py,
                         item.focal, item.viewport, colors=tint)
    result = _renderer(width, height).render([painted])
    mask = result.instance > 0
    out = image.copy()
    blend = (1.0 - alpha) * image[mask].astype(np.float64) + alpha * result.color[mask]
    out[mask] = np.clip(np.rint(blend), 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, tuple(int(c) for c in color), 1)
    return out
