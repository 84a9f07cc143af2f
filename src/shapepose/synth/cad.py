"""Procedural CAD database: part-based models of the 12 PASCAL3D+ categories.

Each model is built from trimesh primitives (boxes, cylinders, tori, revolved profiles, convex hulls
of profiles) in a raw metric frame, then normalised to the PASCAL3D+ model frame: z up, front facing
-y (azimuth 0 looks at the front), object's left on +x, bounding box centred on the origin with
diagonal 1. Models within a category cycle through sub-types and draw their proportions from a
generator seeded by (category, index), so the database is the same on every machine and for every
seed. Parts keep their role name (``body``, ``tyre``, ``window``, ...), which scenes use to paint them.

Large databases (``cad_scale`` > 1 or ``models_per_category``): the proportions a builder draws vary
by a few percent only, so beyond PASCAL3D+'s count the models of a sub-type would come out nearly
identical (the same 32³ voxels). Each model past the category's PASCAL3D+ count is therefore also
stretched along its three axes and tapered with height (:func:`extra_deformation`), by a
low-discrepancy (Halton) point of its rank within its sub-type, so that the models of a sub-type
spread evenly over the range instead of clumping; the first PASCAL3D+-count models are unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from shapepose.categories import CAD_COUNTS, CATEGORIES
from shapepose.geometry.rotations import matmul

KEYPOINT_NAMES: dict[str, tuple[str, ...]] = {
    "aeroplane": ("left_elevator", "left_wing", "noselanding", "right_elevator", "right_wing",
                  "rudder_lower", "rudder_upper", "tail"),
    "bicycle": ("head_center", "left_back_wheel", "left_front_wheel", "left_handle", "left_pedal_center",
                "right_back_wheel", "right_front_wheel", "right_handle", "right_pedal_center",
                "seat_back", "seat_front"),
    "boat": ("head", "head_down", "head_left", "head_right", "tail_left", "tail_right", "tail"),
    "bottle": ("mouth", "body", "body_left", "body_right", "bottom", "bottom_left", "bottom_right"),
    "bus": ("body_back_left_lower", "body_back_left_upper", "body_back_right_lower",
            "body_back_right_upper", "body_front_left_upper", "body_front_right_upper",
            "body_front_left_lower", "body_front_right_lower", "left_back_wheel", "left_front_wheel",
            "right_back_wheel", "right_front_wheel"),
    "car": ("left_front_wheel", "left_back_wheel", "right_front_wheel", "right_back_wheel",
            "upper_left_windshield", "upper_right_windshield", "upper_left_rearwindow",
            "upper_right_rearwindow", "left_front_light", "right_front_light", "left_back_trunk",
            "right_back_trunk"),
    "chair": ("back_upper_left", "back_upper_right", "seat_upper_left", "seat_upper_right",
              "seat_lower_left", "seat_lower_right", "leg_upper_left", "leg_upper_right",
              "leg_lower_left", "leg_lower_right"),
    "diningtable": ("leg_upper_left", "leg_upper_right", "leg_lower_left", "leg_lower_right",
                    "top_upper_left", "top_upper_right", "top_lower_left", "top_lower_right", "top_up",
                    "top_down", "top_left", "top_right"),
    "motorbike": ("back_seat", "front_seat", "head_center", "headlight_center", "left_back_wheel",
                  "left_front_wheel", "left_handle_center", "right_back_wheel", "right_front_wheel",
                  "right_handle_center"),
    "sofa": ("front_bottom_left", "front_bottom_right", "seat_bottom_left", "seat_bottom_right",
             "left_bottom_back", "right_bottom_back", "top_left_corner", "top_right_corner",
             "seat_top_left", "seat_top_right"),
    "train": ("head_left_bottom", "head_left_top", "head_right_bottom", "head_right_top", "head_top",
              "mid1_left_bottom", "mid1_left_top", "mid1_right_bottom", "mid1_right_top",
              "mid2_left_bottom", "mid2_left_top", "mid2_right_bottom", "mid2_right_top",
              "tail_left_bottom", "tail_left_top", "tail_right_bottom", "tail_right_top"),
    "tvmonitor": ("front_bottom_left", "front_bottom_right", "front_top_left", "front_top_right",
                  "back_bottom_left", "back_bottom_right", "back_top_left", "back_top_right"),
}

SUBTYPES: dict[str, tuple[str, ...]] = {
    "aeroplane": ("airliner", "fighter", "glider", "propeller"),
    "bicycle": ("road", "mountain", "city", "bmx", "kids", "cruiser"),
    "boat": ("sailboat", "motorboat", "rowboat", "ship", "yacht", "fishing"),
    "bottle": ("wine", "beer", "jug", "water"),
    "bus": ("single", "double", "coach", "minibus"),
    "car": ("sedan", "hatchback", "suv", "pickup", "van", "sports"),
    "chair": ("plain", "armchair", "office", "stool", "slat"),
    "diningtable": ("rectangular", "round", "pedestal"),
    "motorbike": ("sport", "cruiser", "dirt", "scooter", "touring"),
    "sofa": ("two_seat", "three_seat", "corner"),
    "train": ("locomotive", "carriages", "highspeed", "tram"),
    "tvmonitor": ("flat", "crt", "widescreen", "bezel"),
}


@dataclass
class Part:
    """One named piece of a model (``name`` is its material role)."""

    name: str
    vertices: np.ndarray   # (V,3) float64
    faces: np.ndarray      # (F,3) int64


@dataclass
class CadModel:
    """A normalised CAD model: its parts and the keypoints it defines (CAD coordinates)."""

    category: str
    index: int                      # 0-based within the category
    subtype: str
    parts: list[Part]
    keypoints: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        return np.concatenate([p.vertices for p in self.parts])

    @property
    def faces(self) -> np.ndarray:
        offsets = np.cumsum([0] + [len(p.vertices) for p in self.parts[:-1]])
        return np.concatenate([p.faces + o for p, o in zip(self.parts, offsets)])

    @property
    def face_parts(self) -> np.ndarray:
        """Index into :attr:`parts` of every face, ``(F,)``."""
        return np.concatenate([np.full(len(p.faces), i) for i, p in enumerate(self.parts)])

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _z_onto(v: np.ndarray) -> np.ndarray:
    """The rotation taking +z onto the unit vector ``v`` about the axis z x v (Rodrigues, in plain
    float arithmetic: the same bits on every CPU, unlike trimesh's SVD-based alignment)."""
    x, y, z = (float(c) for c in v)
    s2 = x * x + y * y
    if s2 < 1e-24:
        return np.eye(3) if z > 0 else np.diag([1.0, -1.0, -1.0])
    f = (1.0 - z) / s2
    return np.array([[1.0 - f * x * x, -f * x * y, x],
                     [-f * x * y, 1.0 - f * y * y, y],
                     [-x, -y, 1.0 - f * s2]])


class _Parts:
    """Accumulates primitives and keypoints of a model in its raw frame."""

    def __init__(self) -> None:
        self.parts: list[Part] = []
        self.keypoints: dict[str, np.ndarray] = {}

    def add(self, name: str, mesh: trimesh.Trimesh, transform: np.ndarray | None = None) -> None:
        """Add ``mesh``, moved by the 4x4 ``transform`` here rather than by trimesh: its
        ``apply_transform`` is a BLAS product, whose rounding differs between CPUs."""
        vertices = np.asarray(mesh.vertices, np.float64)
        if transform is not None:
            vertices = matmul(vertices, transform[:3, :3].T) + transform[:3, 3]
        self.parts.append(Part(name, vertices, np.asarray(mesh.faces, np.int64)))

    def box(self, name: str, center, size) -> None:
        self.add(name, trimesh.creation.box(extents=size,
                                            transform=trimesh.transformations.translation_matrix(center)))

    def cyl(self, name: str, p0, p1, radius: float, sections: int = 10) -> None:
        p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        height = math.hypot(*(p1 - p0))
        transform = np.eye(4)
        transform[:3, :3] = _z_onto((p1 - p0) / height)
        transform[:3, 3] = (p0 + p1) / 2
        self.add(name, trimesh.creation.cylinder(radius, height, sections=sections), transform)

    def hull(self, name: str, points) -> None:
        self.add(name, trimesh.convex.convex_hull(np.asarray(points, np.float64)))

    def prism(self, name: str, profile_yz, x0: float, x1: float, taper: float = 1.0) -> None:
        """Convex hull of a (y, z) profile extruded over x in [x0, x1]; ``taper`` narrows the top."""
        prof = np.asarray(profile_yz, np.float64)
        zmin, zmax = prof[:, 1].min(), prof[:, 1].max()
        frac = (prof[:, 1] - zmin) / max(zmax - zmin, 1e-9)
        half, mid = (x1 - x0) / 2, (x1 + x0) / 2
        w = half * (1 - (1 - taper) * frac)
        pts = np.concatenate([np.stack([mid - w, prof[:, 0], prof[:, 1]], 1),
                              np.stack([mid + w, prof[:, 0], prof[:, 1]], 1)])
        self.hull(name, pts)

    def revolve(self, name: str, profile_rz, sections: int = 16, angle: float | None = None,
                turn: float = 0.0, center=(0.0, 0.0, 0.0)) -> None:
        transform = trimesh.transformations.rotation_matrix(turn, [0, 0, 1])
        transform[:3, 3] = center
        self.add(name, trimesh.creation.revolve(np.asarray(profile_rz, np.float64), angle=angle,
                                                sections=sections), transform)

    def wheel(self, name: str, center, radius: float, width: float, sections: int = 14) -> None:
        c = np.asarray(center, np.float64)
        off = np.array([width / 2, 0.0, 0.0])
        self.cyl(name, c - off, c + off, radius, sections)

    def tyre(self, center, radius: float, tube: float) -> None:
        """A torus in the y-z plane (bicycle / motorbike wheel) with a hub."""
        transform = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
        transform[:3, 3] = center
        self.add("tyre", trimesh.creation.torus(radius - tube, tube, major_sections=20,
                                                minor_sections=6), transform)
        c = np.asarray(center, np.float64)
        self.cyl("metal", c - [tube * 1.5, 0, 0], c + [tube * 1.5, 0, 0], tube * 1.2, 8)
        for angle in np.linspace(0, np.pi, 3, endpoint=False):
            d = np.array([0.0, np.cos(angle), np.sin(angle)]) * (radius - tube)
            self.cyl("metal", c - d, c + d, tube * 0.18, 4)

    def kp(self, name: str, point) -> None:
        self.keypoints[name] = np.asarray(point, np.float64)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _aeroplane(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    length = 1.0
    radius = {"airliner": 0.055, "fighter": 0.045, "glider": 0.03, "propeller": 0.045}[kind] * _u(rng, 0.85, 1.15)
    nose, tail = length * _u(rng, 0.1, 0.18), length * _u(rng, 0.22, 0.3)
    prof = [(0, 0), (radius * 0.5, nose * 0.3), (radius, nose), (radius, length - tail),
            (radius * 0.3, length), (0, length)]
    # revolve about z, then lay the axis along -y (nose at -y)
    fus = trimesh.creation.revolve(np.array(prof, np.float64), sections=14)
    lay = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])
    lay[:3, 3] = (0, -length / 2, 0)
    lay[1] *= -1                                    # then mirror y: the nose at -y
    b.add("body", trimesh.Trimesh(fus.vertices, fus.faces[:, ::-1], process=False), lay)
    span = {"airliner": 1.0, "fighter": 0.55, "glider": 1.6, "propeller": 0.9}[kind] * _u(rng, 0.85, 1.1)
    root = {"airliner": 0.22, "fighter": 0.45, "glider": 0.08, "propeller": 0.16}[kind] * _u(rng, 0.85, 1.15)
    tip = root * {"airliner": 0.3, "fighter": 0.05, "glider": 0.5, "propeller": 0.7}[kind]
    sweep = {"airliner": 0.25, "fighter": 0.4, "glider": 0.02, "propeller": 0.03}[kind] * span / 2
    wing_y = {"airliner": -0.05, "fighter": 0.05, "glider": -0.08, "propeller": -0.12}[kind] * length
    wing_z = {"airliner": -radius * 0.5, "fighter": 0.0, "glider": radius * 0.7, "propeller": radius * 0.8}[kind]
    t = radius * 0.25
    for side, name in ((1, "left"), (-1, "right")):
        pts = [(0, wing_y - root / 2, wing_z), (0, wing_y + root / 2, wing_z),
               (side * span / 2, wing_y - root / 2 + sweep, wing_z + span * 0.03),
               (side * span / 2, wing_y - root / 2 + sweep + tip, wing_z + span * 0.03)]
        pts = [(x, y, z + dz) for x, y, z in pts for dz in (-t / 2, t / 2)]
        b.hull("wing", pts)
        b.kp(f"{name}_wing", (side * span / 2, wing_y - root / 2 + sweep + tip / 2, wing_z + span * 0.03))
        if kind == "airliner":
            ex = side * span * _u(rng, 0.16, 0.22)
            b.cyl("metal", (ex, wing_y - root * 0.9, wing_z - radius * 0.6),
                  (ex, wing_y - root * 0.1, wing_z - radius * 0.6), radius * 0.35, 10)
        tspan = span * (0.32 if kind != "fighter" else 0.5) * _u(rng, 0.85, 1.15)
        ty = length / 2 - tail * 0.35
        troot = root * (0.5 if kind != "fighter" else 0.4)
        tz = radius * 0.3 if kind != "glider" else radius * 3.0
        tp = [(0, ty - troot / 2, tz), (0, ty + troot / 2, tz),
              (side * tspan / 2, ty - troot / 2 + sweep * 0.5 + troot * 0.3, tz),
              (side * tspan / 2, ty + troot / 2, tz)]
        b.hull("wing", [(x, y, z + dz) for x, y, z in tp for dz in (-t / 3, t / 3)])
        b.kp(f"{name}_elevator", (side * tspan / 2, ty + troot / 4, tz))
    fin_h = {"airliner": 0.16, "fighter": 0.13, "glider": 0.14, "propeller": 0.12}[kind] * _u(rng, 0.85, 1.2)
    fy0, fy1 = length / 2 - tail * 0.9, length / 2
    fin = [(0, fy0, radius * 0.5), (0, fy1, radius * 0.5), (0, fy1 + fin_h * 0.15, radius + fin_h),
           (0, fy1 - fin_h * 0.35, radius + fin_h)]
    b.hull("fin", [(x + dx, y, z) for x, y, z in fin for dx in (-t / 2, t / 2)])
    b.kp("rudder_upper", (0, fy1, radius + fin_h))
    b.kp("rudder_lower", (0, fy1, radius * 0.5))
    b.kp("tail", (0, length / 2, 0))
    b.kp("noselanding", (0, -length / 2 + nose * 0.6, -radius))
    if kind == "propeller":
        b.cyl("metal", (0, -length / 2 - 0.01, 0), (0, -length / 2 - 0.03, 0), radius * 0.4, 8)
        blade = _u(rng, 0.12, 0.18)
        b.box("dark", (0, -length / 2 - 0.02, 0), (blade * 2, 0.008, 0.02))
        b.box("dark", (0, -length / 2 - 0.02, 0), (0.02, 0.008, blade * 2))
    if kind in ("airliner", "propeller"):
        gear = radius * 1.4
        for gx, gy in ((0, -length / 2 + nose * 0.6), (0.06, wing_y + 0.02), (-0.06, wing_y + 0.02)):
            b.cyl("metal", (gx, gy, -radius * 0.6), (gx, gy, -gear), radius * 0.08, 6)
            b.wheel("tyre", (gx, gy, -gear), radius * 0.22, radius * 0.15, 10)
    if kind == "fighter":
        b.hull("window", [(x, y, z) for x in (-radius * 0.5, radius * 0.5)
                          for y, z in ((-length / 2 + nose, radius * 0.6), (-length / 2 + nose * 2.2, radius * 0.6),
                                       (-length / 2 + nose * 1.6, radius * 1.5))])


def _bicycle(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    radius = {"road": 0.34, "mountain": 0.33, "city": 0.34, "bmx": 0.25, "kids": 0.2, "cruiser": 0.33}[kind] * _u(rng, 0.95, 1.05)
    tube = {"road": 0.014, "mountain": 0.03, "city": 0.02, "bmx": 0.028, "kids": 0.02, "cruiser": 0.032}[kind]
    wb = radius * _u(rng, 2.9, 3.2)
    rear, front = np.array([0, wb / 2, radius]), np.array([0, -wb / 2, radius])
    b.tyre(rear, radius, tube)
    b.tyre(front, radius, tube)
    bb = np.array([0, wb / 2 - radius * 1.25, radius * 0.85])
    seat_h = {"road": 1.95, "mountain": 1.8, "city": 2.0, "bmx": 1.5, "kids": 1.9, "cruiser": 1.75}[kind] * radius * _u(rng, 0.95, 1.08)
    seat = np.array([0, bb[1] + radius * 0.3, seat_h])
    head_top = np.array([0, front[1] + radius * 0.45, seat_h * _u(rng, 0.95, 1.05)])
    head_bot = np.array([0, front[1] + radius * 0.35, radius * 1.45])
    t = radius * {"bmx": 0.07, "mountain": 0.07}.get(kind, 0.05)
    frame = [(rear, bb), (bb, seat), (seat, head_top if kind != "city" else head_bot + (head_top - head_bot) * 0.3),
             (bb, head_bot), (head_bot, head_top)]
    frame += [(rear + [s * 0.04, 0, 0], seat + [s * 0.01, 0, -0.04]) for s in (-1, 1)]
    for p0, p1 in frame:
        b.cyl("frame", p0, p1, t / 2, 6)
    for s in (-1, 1):
        b.cyl("frame", head_bot + [s * 0.03, 0, 0], front + [s * 0.03, 0, 0], t / 2.4, 6)
    bar_h = head_top + [0, radius * 0.1, radius * {"city": 0.45, "cruiser": 0.5, "bmx": 0.4}.get(kind, 0.12)]
    b.cyl("metal", head_top, bar_h, t / 2.5, 6)
    half = {"road": 0.2, "mountain": 0.34, "city": 0.3, "bmx": 0.3, "kids": 0.22, "cruiser": 0.36}[kind]
    b.cyl("dark", bar_h + [-half, 0, 0], bar_h + [half, 0, 0], t / 2.2, 6)
    b.kp("left_handle", bar_h + [half, 0, 0])
    b.kp("right_handle", bar_h + [-half, 0, 0])
    b.kp("head_center", head_top)
    s_len = radius * 0.8
    b.hull("seat", [(x, y, seat_h + dz) for dz in (0.0, 0.04)
                    for x, y in ((-0.03, seat[1] - s_len / 2), (0.03, seat[1] - s_len / 2),
                                 (-0.09, seat[1] + s_len / 2), (0.09, seat[1] + s_len / 2))])
    b.kp("seat_front", (0, seat[1] - s_len / 2, seat_h + 0.04))
    b.kp("seat_back", (0, seat[1] + s_len / 2, seat_h + 0.04))
    crank = radius * 0.5
    b.cyl("metal", bb + [-0.11, 0, 0], bb + [0.11, 0, 0], t / 2, 6)
    b.cyl("metal", bb - [0.07, 0, 0], bb - [0.06, 0, 0], crank * 0.6, 14)   # chainring, right side
    for s, name, phase in ((1, "left", 1), (-1, "right", -1)):
        pedal = bb + [s * 0.12, phase * crank * 0.8, -phase * crank * 0.6]
        b.cyl("metal", bb + [s * 0.11, 0, 0], pedal, t / 3, 4)
        b.box("dark", pedal + [s * 0.03, 0, 0], (0.07, 0.09, 0.02))
        b.kp(f"{name}_pedal_center", pedal)
        b.kp(f"{name}_back_wheel", rear + [s * tube, 0, 0])
        b.kp(f"{name}_front_wheel", front + [s * tube, 0, 0])
    if kind in ("city", "cruiser"):
        b.hull("metal", [(x, y, z) for x in (-0.07, 0.07) for y, z in
                         ((rear[1] - radius * 0.6, radius + tube * 3), (rear[1] + radius * 0.9, radius + tube * 3),
                          (rear[1] + radius * 0.9, radius + tube * 6), (rear[1] - radius * 0.6, radius + tube * 6))])
    if kind == "city":
        b.box("basket", bar_h + [0, -0.15, -0.12], (0.3, 0.22, 0.2))


def _boat(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    length = 1.0
    beam = {"sailboat": 0.3, "motorboat": 0.35, "rowboat": 0.38, "ship": 0.17, "yacht": 0.28, "fishing": 0.33}[kind] * _u(rng, 0.9, 1.1)
    depth = {"sailboat": 0.12, "motorboat": 0.12, "rowboat": 0.1, "ship": 0.12, "yacht": 0.12, "fishing": 0.14}[kind] * _u(rng, 0.9, 1.15)
    bow = length * _u(rng, 0.22, 0.35)
    deck = [(0, -length / 2), (beam / 2, -length / 2 + bow), (beam / 2, length / 2 - 0.05),
            (beam * 0.38, length / 2), (-beam * 0.38, length / 2), (-beam / 2, length / 2 - 0.05),
            (-beam / 2, -length / 2 + bow)]
    keel = [(0, -length / 2 + 0.06), (beam * 0.15, 0), (beam * 0.2, length / 2 - 0.04),
            (-beam * 0.2, length / 2 - 0.04), (-beam * 0.15, 0)]
    b.hull("body", [(x, y, depth) for x, y in deck] + [(x, y, 0) for x, y in keel])
    b.hull("trim", [(x * 1.02, y * 1.01, z) for x, y in deck for z in (depth * 0.85, depth * 1.01)])
    b.kp("head", (0, -length / 2, depth))
    b.kp("head_down", (0, -length / 2 + 0.06, 0))
    b.kp("head_left", (beam / 2, -length / 2 + bow, depth))
    b.kp("head_right", (-beam / 2, -length / 2 + bow, depth))
    b.kp("tail_left", (beam * 0.38, length / 2, depth))
    b.kp("tail_right", (-beam * 0.38, length / 2, depth))
    b.kp("tail", (0, length / 2, depth))
    if kind in ("sailboat", "yacht"):
        mast_y = -length * _u(rng, 0.05, 0.12)
        mast_h = length * _u(rng, 0.9, 1.3)
        b.cyl("metal", (0, mast_y, depth), (0, mast_y, depth + mast_h), 0.008, 6)
        b.hull("sail", [(dx, y, z) for dx in (-0.003, 0.003) for y, z in
                        ((mast_y + 0.01, depth + 0.06), (mast_y + 0.01, depth + mast_h * 0.95),
                         (mast_y + length * 0.4, depth + 0.06))])
        b.hull("sail", [(dx, y, z) for dx in (-0.003, 0.003) for y, z in
                        ((mast_y - 0.01, depth + 0.05), (mast_y - 0.01, depth + mast_h * 0.8),
                         (-length / 2 + 0.04, depth + 0.02))])
    if kind in ("motorboat", "yacht", "ship", "fishing"):
        cab_y0 = {"motorboat": -0.1, "yacht": 0.0, "ship": -0.15, "fishing": -0.2}[kind] * length
        cab_len = {"motorboat": 0.3, "yacht": 0.35, "ship": 0.55, "fishing": 0.2}[kind] * length * _u(rng, 0.85, 1.15)
        cab_h = {"motorboat": 0.1, "yacht": 0.08, "ship": 0.12, "fishing": 0.16}[kind] * _u(rng, 0.85, 1.2)
        cw = beam * 0.75
        b.prism("cabin", [(cab_y0, depth), (cab_y0 + cab_len, depth), (cab_y0 + cab_len, depth + cab_h),
                          (cab_y0 + cab_len * 0.3, depth + cab_h)], -cw / 2, cw / 2, taper=0.85)
        b.prism("window", [(cab_y0 - 0.003, depth + cab_h * 0.45), (cab_y0 + cab_len * 0.9, depth + cab_h * 0.45),
                           (cab_y0 + cab_len * 0.9, depth + cab_h * 0.8),
                           (cab_y0 + cab_len * 0.3 * 0.8, depth + cab_h * 0.8)], -cw / 2 * 1.02, cw / 2 * 1.02, taper=0.87)
        if kind == "ship":
            b.box("cabin", (0, cab_y0 + cab_len * 0.5, depth + cab_h * 1.5), (cw * 0.8, cab_len * 0.5, cab_h))
            b.cyl("trim", (0, cab_y0 + cab_len * 0.7, depth + cab_h * 2), (0, cab_y0 + cab_len * 0.75, depth + cab_h * 3.2), beam * 0.12, 10)
        if kind == "fishing":
            b.cyl("metal", (0, cab_y0 + cab_len + 0.1, depth), (0, cab_y0 + cab_len + 0.1, depth + 0.45), 0.008, 6)
            b.cyl("metal", (0, cab_y0 + cab_len + 0.1, depth + 0.4), (0, length / 2, depth + 0.1), 0.005, 4)
    if kind == "motorboat":
        b.box("metal", (0, length / 2 + 0.02, depth * 0.6), (beam * 0.2, 0.05, depth * 0.8))
    if kind == "rowboat":
        for y in (-0.1, 0.15):
            b.box("trim", (0, y * length, depth * 0.8), (beam * 0.9, 0.05, 0.015))
        b.cyl("metal", (beam * 0.45, 0.0, depth), (beam * 1.2, 0.1, depth * 0.2), 0.006, 4)


def _bottle(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    r = {"wine": 0.037, "beer": 0.03, "jug": 0.075, "water": 0.04}[kind] * _u(rng, 0.9, 1.12)
    h = {"wine": 0.3, "beer": 0.23, "jug": 0.26, "water": 0.24}[kind] * _u(rng, 0.92, 1.1)
    shoulder = h * {"wine": 0.62, "beer": 0.58, "jug": 0.7, "water": 0.72}[kind] * _u(rng, 0.94, 1.05)
    neck_r = {"wine": 0.38, "beer": 0.4, "jug": 0.3, "water": 0.45}[kind] * r
    neck_top = h * {"wine": 0.97, "beer": 0.96, "jug": 0.92, "water": 0.95}[kind]
    prof = [(0, 0), (r * 0.92, 0), (r, r * 0.1), (r, shoulder), (neck_r * 1.3, shoulder + (neck_top - shoulder) * 0.35),
            (neck_r, shoulder + (neck_top - shoulder) * 0.6), (neck_r, neck_top), (0, neck_top)]
    if kind == "water":
        prof[3:3] = [(r * 0.93, shoulder * 0.4), (r, shoulder * 0.5)]
    b.revolve("body", prof, sections=16)
    b.cyl("metal", (0, 0, neck_top), (0, 0, h), neck_r * 1.12, 12)
    label_lo, label_hi = shoulder * _u(rng, 0.25, 0.4), shoulder * _u(rng, 0.75, 0.92)
    span = {"wine": 1.0, "beer": 0.9, "jug": 0.7, "water": 1.3}[kind] * np.pi
    b.revolve("label", [(r * 1.02, label_lo), (r * 1.02, label_hi)], sections=12, angle=span,
              turn=-np.pi / 2 - span / 2)
    if kind == "jug":
        loop = shoulder * 0.28
        transform = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
        transform[:3, 3] = (r + loop * 0.6, 0, shoulder * 0.65)
        b.add("label", trimesh.creation.torus(loop, r * 0.12, major_sections=14, minor_sections=6),
              transform)
    mid = (label_lo + label_hi) / 2
    b.kp("mouth", (0, 0, h))
    b.kp("body", (0, -r, mid))
    b.kp("body_left", (r, 0, mid))
    b.kp("body_right", (-r, 0, mid))
    b.kp("bottom", (0, -r, 0))
    b.kp("bottom_left", (r, 0, 0))
    b.kp("bottom_right", (-r, 0, 0))


def _bus(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    length = {"single": 11.0, "double": 10.5, "coach": 12.5, "minibus": 6.5}[kind] * _u(rng, 0.92, 1.08)
    width = 2.5 * _u(rng, 0.96, 1.04)
    height = {"single": 3.0, "double": 4.3, "coach": 3.5, "minibus": 2.6}[kind] * _u(rng, 0.95, 1.05)
    clear, wr = 0.35, {"minibus": 0.38}.get(kind, 0.5)
    hood = 0.9 if kind == "minibus" else 0.0
    front_slope = {"coach": 0.5, "minibus": 0.4}.get(kind, 0.12)
    y0, y1 = -length / 2, length / 2
    prof = [(y0, clear), (y1, clear), (y1, height - 0.1), (y1 - 0.2, height), (y0 + hood + front_slope, height),
            (y0 + hood, height * 0.6 if hood else height - 0.3), (y0, height * 0.45 if hood else height * 0.45)]
    b.prism("body", prof, -width / 2, width / 2, taper=0.97)
    decks = [(1.15, 2.4)] if kind != "double" else [(1.15, 2.0), (2.55, 3.9)]
    if kind == "minibus":
        decks = [(1.25, 2.3)]
    for lo, hi in decks:
        b.box("window", (0, (y0 + hood + 0.6 + y1 - 0.3) / 2, (lo + hi) / 2),
              (width * 1.01, y1 - 0.3 - (y0 + hood + 0.6), hi - lo))
    b.box("window", (0, y0 + hood + front_slope * 0.5 - 0.02, (decks[0][0] + height - 0.2) / 2),
          (width * 0.9, 0.1, height - 0.2 - decks[0][0]))
    b.box("dark", (-width / 2 - 0.01, y0 + hood + 1.2, (clear + decks[0][1]) / 2), (0.04, 1.0, decks[0][1] - clear))
    for s in (-1, 1):
        b.box("light", (s * width * 0.36, y0 - 0.01, 0.8), (0.35, 0.05, 0.2))
    b.box("trim", (0, y0 - 0.02, clear + 0.15), (width * 1.01, 0.08, 0.3))
    axles = [y0 + hood + length * 0.2, y1 - length * 0.2]
    if kind == "coach":
        axles.append(y1 - length * 0.2 - 1.3)
    for y in axles:
        for s in (-1, 1):
            b.wheel("tyre", (s * (width / 2 - 0.15), y, wr), wr, 0.34)
    for s, name in ((1, "left"), (-1, "right")):
        x = s * width / 2
        b.kp(f"body_back_{name}_lower", (x, y1, clear))
        b.kp(f"body_back_{name}_upper", (x, y1, height))
        b.kp(f"body_front_{name}_upper", (x, y0 + hood + front_slope, height))
        b.kp(f"body_front_{name}_lower", (x, y0, clear))
        b.kp(f"{name}_front_wheel", (x, axles[0], wr))
        b.kp(f"{name}_back_wheel", (x, axles[1], wr))


def _car(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    spec = {  # length, width, body top, cabin height, cabin front / rear (fraction of L), nose, tail
        "sedan": (4.7, 1.82, 0.95, 0.5, -0.18, 0.28, 0.3, 0.3),
        "hatchback": (4.0, 1.75, 0.95, 0.55, -0.15, 0.46, 0.3, 0.1),
        "suv": (4.7, 1.9, 1.15, 0.65, -0.17, 0.47, 0.25, 0.1),
        "pickup": (5.3, 1.95, 1.1, 0.65, -0.12, 0.12, 0.25, 0.1),
        "van": (5.0, 1.95, 1.05, 1.0, -0.36, 0.48, 0.25, 0.05),
        "sports": (4.4, 1.9, 0.75, 0.4, -0.12, 0.22, 0.45, 0.3),
    }[kind]
    length, width, top, cab_h, cf, cr, nose, tail = spec
    length *= _u(rng, 0.92, 1.08)
    width *= _u(rng, 0.95, 1.05)
    top *= _u(rng, 0.93, 1.07)
    cab_h *= _u(rng, 0.9, 1.1)
    cf += _u(rng, -0.03, 0.03)
    clear = 0.2 if kind != "suv" else 0.32
    wr = {"suv": 0.4, "pickup": 0.4, "sports": 0.33}.get(kind, 0.32) * _u(rng, 0.95, 1.05)
    y0, y1 = -length / 2, length / 2
    body = [(y0, clear + 0.1), (y0 + 0.05, clear), (y1 - 0.05, clear), (y1, clear + 0.1), (y1, top - 0.1),
            (y1 - tail, top), (y0 + nose, top), (y0, top - nose * 0.5)]
    b.prism("body", body, -width / 2, width / 2, taper=0.96)
    yf, yr = cf * length, cr * length
    rake_f = {"van": 0.25, "sports": 0.75}.get(kind, 0.55) * cab_h / 0.5 * _u(rng, 0.8, 1.2)
    rake_r = {"hatchback": 0.15, "suv": 0.1, "van": 0.05, "pickup": 0.05}.get(kind, 0.45) * cab_h / 0.5
    cabin = [(yf, top), (yr, top), (yr - rake_r, top + cab_h), (yf + rake_f, top + cab_h)]
    b.prism("body", cabin, -width * 0.46, width * 0.46, taper=0.85)
    win = [(yf - 0.01, top + cab_h * 0.12), (yr + 0.01, top + cab_h * 0.12),
           (yr - rake_r * 0.85 + 0.01, top + cab_h * 0.86), (yf + rake_f * 0.85 - 0.01, top + cab_h * 0.86)]
    b.prism("window", win, -width * 0.465, width * 0.465, taper=0.87)
    if kind == "pickup":
        for x in (-1, 1):
            b.box("body", (x * (width / 2 - 0.04), (yr + y1) / 2, top + 0.2), (0.08, y1 - yr - 0.1, 0.4))
        b.box("body", (0, y1 - 0.05, top + 0.2), (width, 0.08, 0.4))
    wb0, wb1 = y0 + length * 0.18, y1 - length * 0.18
    for y in (wb0, wb1):
        for s in (-1, 1):
            b.wheel("tyre", (s * (width / 2 - 0.1), y, wr), wr, 0.24)
    light_z = clear + (top - clear) * 0.65
    for s, name in ((1, "left"), (-1, "right")):
        lx = s * (width / 2 - 0.28)
        b.box("light", (lx, y0 + 0.02, light_z), (0.35, 0.06, 0.12))
        b.box("taillight", (s * (width / 2 - 0.2), y1 + 0.01, light_z + 0.05), (0.3, 0.04, 0.12))
        b.kp(f"{name}_front_light", (lx, y0, light_z))
        b.kp(f"{name}_front_wheel", (s * width / 2, wb0, wr))
        b.kp(f"{name}_back_wheel", (s * width / 2, wb1, wr))
        b.kp(f"upper_{name}_windshield", (s * width * 0.4, yf + rake_f, top + cab_h))
        b.kp(f"upper_{name}_rearwindow", (s * width * 0.4, yr - rake_r, top + cab_h))
        b.kp(f"{name}_back_trunk", (s * width * 0.45, y1 - tail, top))
    b.box("trim", (0, y0 - 0.02, clear + 0.15), (width * 0.98, 0.06, 0.16))


def _chair(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    w = {"plain": 0.44, "armchair": 0.6, "office": 0.5, "stool": 0.38, "slat": 0.45}[kind] * _u(rng, 0.9, 1.1)
    d = w * _u(rng, 0.9, 1.1)
    seat_h = {"stool": 0.72}.get(kind, 0.45) * _u(rng, 0.93, 1.07)
    th = {"armchair": 0.09, "office": 0.08}.get(kind, 0.04)
    back_h = {"plain": 0.45, "armchair": 0.42, "office": 0.5, "stool": 0.3, "slat": 0.5}[kind] * _u(rng, 0.85, 1.15)
    tilt = _u(rng, 0.03, 0.12)
    b.box("seat", (0, 0, seat_h - th / 2), (w, d, th))
    bt = 0.04 if kind != "armchair" else 0.1
    by = d / 2 - bt / 2
    if kind == "slat":
        for x in (-w / 2 + 0.02, w / 2 - 0.02):
            b.cyl("frame", (x, by, seat_h), (x, by + tilt, seat_h + back_h), 0.016, 6)
        for x in np.linspace(-w / 2 + 0.08, w / 2 - 0.08, 4):
            b.box("frame", (x, by + tilt * 0.5, seat_h + back_h * 0.5), (0.03, 0.02, back_h * 0.9))
        b.box("back", (0, by + tilt, seat_h + back_h - 0.04), (w, 0.03, 0.08))
    else:
        b.hull("back", [(x, by + dy + tilt * f, seat_h + back_h * f) for x in (-w / 2, w / 2)
                        for dy in (-bt / 2, bt / 2) for f in (0.0, 1.0)])
    b.kp("back_upper_left", (w / 2, by + tilt, seat_h + back_h))
    b.kp("back_upper_right", (-w / 2, by + tilt, seat_h + back_h))
    b.kp("seat_upper_left", (w / 2, d / 2, seat_h))
    b.kp("seat_upper_right", (-w / 2, d / 2, seat_h))
    b.kp("seat_lower_left", (w / 2, -d / 2, seat_h))
    b.kp("seat_lower_right", (-w / 2, -d / 2, seat_h))
    if kind == "office":
        b.cyl("metal", (0, 0, seat_h - th), (0, 0, 0.1), 0.025, 10)
        for k in range(5):
            a = 2 * np.pi * k / 5 + np.pi / 2
            tip = np.array([np.cos(a) * 0.3, np.sin(a) * 0.3, 0.06])
            b.cyl("dark", (0, 0, 0.1), tip, 0.018, 6)
            b.wheel("tyre", tip - [0, 0, 0.03], 0.03, 0.03, 8)
        for s in (-1, 1):
            b.cyl("dark", (s * w * 0.45, 0, seat_h), (s * w * 0.45, 0, seat_h + 0.2), 0.012, 6)
            b.box("dark", (s * w * 0.45, 0.0, seat_h + 0.2), (0.05, d * 0.6, 0.03))
        return
    lt = {"armchair": 0.05, "stool": 0.022}.get(kind, 0.025)
    for sx, name_x in ((1, "left"), (-1, "right")):
        for sy, name_y in ((1, "upper"), (-1, "lower")):
            x, y = sx * (w / 2 - lt), sy * (d / 2 - lt)
            splay = 1.08 if kind == "stool" else 1.0
            b.cyl("frame", (x, y, seat_h - th), (x * splay, y * splay, 0), lt, 6)
            b.kp(f"leg_{name_y}_{name_x}", (x * splay, y * splay, 0))
    if kind == "stool":
        for sy in (-1, 1):
            b.cyl("frame", (-w / 2, sy * (d / 2 - lt), 0.25), (w / 2, sy * (d / 2 - lt), 0.25), 0.012, 6)
    if kind == "armchair":
        for s in (-1, 1):
            b.box("seat", (s * (w / 2 - 0.04), 0, seat_h + 0.12), (0.08, d, 0.05))
            b.cyl("frame", (s * (w / 2 - 0.04), -d / 2 + 0.05, seat_h), (s * (w / 2 - 0.04), -d / 2 + 0.05, seat_h + 0.12), 0.02, 6)


def _diningtable(b: _Parts, rng: np.random.Generator, kind: str, index: int) -> None:
    if kind == "round":
        length = width = _u(rng, 0.9, 1.3)
    else:
        length, width = _u(rng, 1.2, 2.0), _u(rng, 0.8, 1.0)
        if index >= 3:
            width = length * _u(rng, 0.9, 1.0) * 0.6 + 0.3
    height = _u(rng, 0.72, 0.78)
    th = _u(rng, 0.03, 0.06)
    # the table's long side runs along x (seen from the front, its width spans the image)
    if kind == "round":
        b.cyl("top", (0, 0, height - th), (0, 0, height), length / 2, 24)
    else:
        b.box("top", (0, 0, height - th / 2), (length, width, th))
        b.box("trim", (0, 0, height - th - 0.04), (length * 0.92, width * 0.92, 0.08))
    hx, hy = length / 2, width / 2
    if kind == "pedestal" or (kind == "round" and index % 2 == 1):
        b.cyl("frame", (0, 0, height - th), (0, 0, 0.05), 0.06, 10)
        if kind == "round":
            b.cyl("frame", (0, 0, 0.0), (0, 0, 0.05), length * 0.25, 14)
        else:
            for s in (-1, 1):
                b.cyl("frame", (s * hx * 0.6, 0, height - th), (s * hx * 0.6, 0, 0.04), 0.05, 8)
                b.box("frame", (s * hx * 0.6, 0, 0.02), (0.08, width * 0.8, 0.04))
        legs = None
    else:
        inset = 0.06
        legs = {(sx, sy): (sx * (hx - inset) * (0.72 if kind == "round" else 1.0),
                           sy * (hy - inset) * (0.72 if kind == "round" else 1.0))
                for sx in (1, -1) for sy in (1, -1)}
        for x, y in legs.values():
            b.box("frame", (x, y, (height - th) / 2), (0.05, 0.05, height - th))
    for sx, name_x in ((1, "left"), (-1, "right")):
        for sy, name_y in ((1, "upper"), (-1, "lower")):
            if legs is not None:
                x, y = legs[(sx, sy)]
                b.kp(f"leg_{name_y}_{name_x}", (x, y, 0))
            b.kp(f"top_{name_y}_{name_x}", (sx * hx * (0.71 if kind == "round" else 1), sy * hy * (0.71 if kind == "round" else 1), height))
    b.kp("top_up", (0, hy, height))
    b.kp("top_down", (0, -hy, height))
    b.kp("top_left", (hx, 0, height))
    b.kp("top_right", (-hx, 0, height))


def _motorbike(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    wr = {"scooter": 0.22, "dirt": 0.36}.get(kind, 0.31) * _u(rng, 0.95, 1.05)
    tube = {"scooter": 0.06, "dirt": 0.05}.get(kind, 0.065)
    wb = {"sport": 1.4, "cruiser": 1.65, "dirt": 1.45, "scooter": 1.3, "touring": 1.6}[kind] * _u(rng, 0.95, 1.05)
    rear, front = np.array([0, wb / 2, wr]), np.array([0, -wb / 2, wr])
    b.tyre(rear, wr, tube)
    b.tyre(front, wr, tube)
    seat_h = {"sport": 0.82, "cruiser": 0.7, "dirt": 0.95, "scooter": 0.8, "touring": 0.85}[kind] * _u(rng, 0.95, 1.05)
    head = front + [0, wb * 0.17, seat_h * 0.55 + 0.2]
    for s in (-1, 1):
        b.cyl("metal", front + [s * 0.09, 0, 0], head + [s * 0.09, 0, 0], 0.022, 6)
    if kind == "scooter":
        b.box("body", (0, 0.1, 0.25), (0.3, wb * 0.55, 0.1))
        b.hull("body", [(x, y, z) for x in (-0.2, 0.2) for y, z in
                        ((wb * 0.05, 0.3), (wb / 2 + 0.1, 0.35), (wb / 2 + 0.05, seat_h - 0.1), (wb * 0.1, seat_h - 0.1))])
        b.hull("body", [(x, y, z) for x in (-0.18, 0.18) for y, z in
                        ((head[1] - 0.05, 0.3), (head[1] + 0.15, 0.3), (head[1] + 0.05, head[2]), (head[1] - 0.08, head[2]))])
    else:
        engine_c = np.array([0, 0.05, wr * 0.95])
        b.box("metal", engine_c, (0.32, 0.45, 0.35))
        tank = {"sport": (0.34, 0.5, 0.22), "cruiser": (0.32, 0.5, 0.2), "dirt": (0.26, 0.4, 0.18), "touring": (0.4, 0.55, 0.25)}[kind]
        b.hull("body", [(sx * tank[0] / 2 * f, y, z) for sx in (-1, 1) for f, y, z in
                        ((1.0, -0.3, seat_h - 0.15), (1.0, 0.15, seat_h - 0.1), (0.7, -0.25, seat_h + tank[2] * 0.6),
                         (0.7, 0.1, seat_h + tank[2] * 0.4))])
        b.cyl("frame", head, engine_c + [0, -0.15, 0.1], 0.03, 6)
        b.cyl("frame", engine_c + [0, 0.2, 0.1], rear, 0.03, 6)
        if kind == "sport":
            b.hull("body", [(x, y, z) for x in (-0.24, 0.24) for y, z in
                            ((head[1] - 0.15, wr + 0.1), (0.1, wr + 0.05), (-0.1, seat_h - 0.05),
                             (head[1] - 0.05, head[2] + 0.05), (head[1] + 0.05, head[2] + 0.12))])
        if kind == "touring":
            for s in (-1, 1):
                b.box("body", (s * 0.25, wb / 2 - 0.05, wr + 0.25), (0.18, 0.5, 0.35))
    seat_y0, seat_y1 = 0.05, wb / 2 - 0.05
    b.box("seat", (0, (seat_y0 + seat_y1) / 2, seat_h), (0.28, seat_y1 - seat_y0, 0.08))
    b.kp("front_seat", (0, seat_y0, seat_h + 0.04))
    b.kp("back_seat", (0, seat_y1, seat_h + 0.04))
    bar = head + [0, 0.05, 0.12]
    half = {"cruiser": 0.42, "dirt": 0.4}.get(kind, 0.33)
    b.cyl("dark", bar + [-half, 0, 0], bar + [half, 0, 0], 0.015, 6)
    b.kp("head_center", head)
    b.kp("left_handle_center", bar + [half, 0, 0])
    b.kp("right_handle_center", bar + [-half, 0, 0])
    lamp = head + [0, -0.12, -0.05]
    b.add("light", trimesh.creation.icosphere(1, 0.08 if kind != "dirt" else 0.06).apply_translation(lamp))
    b.kp("headlight_center", lamp + [0, -0.08, 0])
    b.cyl("metal", (-0.18, -0.05, wr * 0.6), (-0.2, wb / 2 + 0.1, wr * (0.75 if kind != "dirt" else 1.6)), 0.045, 8)
    b.box("taillight", (0, wb / 2 + 0.02, seat_h - 0.02), (0.12, 0.04, 0.05))
    for s, name in ((1, "left"), (-1, "right")):
        b.kp(f"{name}_back_wheel", rear + [s * tube, 0, 0])
        b.kp(f"{name}_front_wheel", front + [s * tube, 0, 0])


def _sofa(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    seats = {"two_seat": 2, "three_seat": 3, "corner": 3}[kind]
    seat_w = _u(rng, 0.55, 0.7)
    arm = _u(rng, 0.12, 0.25)
    width = seats * seat_w + 2 * arm
    depth = _u(rng, 0.8, 1.0)
    base_h, seat_h = _u(rng, 0.15, 0.3), _u(rng, 0.4, 0.48)
    back_h, back_t = _u(rng, 0.78, 0.95), _u(rng, 0.15, 0.25)
    arm_h = _u(rng, 0.55, 0.7)
    feet = 0.06
    b.box("body", (0, 0, feet + (base_h - feet) / 2), (width, depth, base_h - feet))
    b.box("body", (0, depth / 2 - back_t / 2, (back_h + base_h) / 2), (width, back_t, back_h - base_h))
    for s in (-1, 1):
        b.box("body", (s * (width / 2 - arm / 2), 0, (arm_h + base_h) / 2), (arm, depth, arm_h - base_h))
        for sy in (-1, 1):
            b.box("frame", (s * (width / 2 - 0.05), sy * (depth / 2 - 0.05), feet / 2), (0.05, 0.05, feet))
    inner = width - 2 * arm
    cushion_d = depth - back_t
    for k in range(seats):
        x = -inner / 2 + seat_w * (k + 0.5)
        b.box("seat", (x, -back_t / 2, (seat_h + base_h) / 2), (seat_w * 0.97, cushion_d * 0.98, seat_h - base_h))
        b.box("seat", (x, depth / 2 - back_t - 0.06, (back_h + seat_h) / 2 - 0.05),
              (seat_w * 0.95, 0.12, back_h - seat_h - 0.1))
    if kind == "corner":
        ext = _u(rng, 0.6, 0.9)
        x0 = width / 2 - arm - seat_w
        b.box("body", (x0 + (seat_w + arm) / 2, -depth / 2 - ext / 2, feet + (base_h - feet) / 2), (seat_w + arm, ext, base_h - feet))
        b.box("seat", (x0 + seat_w / 2, -depth / 2 - ext / 2, (seat_h + base_h) / 2), (seat_w * 0.97, ext, seat_h - base_h))
        b.box("body", (width / 2 - arm / 2, -depth / 2 - ext / 2, (arm_h + base_h) / 2), (arm, ext, arm_h - base_h))
    front_y = -depth / 2 - (ext if kind == "corner" else 0.0)
    b.kp("front_bottom_left", (width / 2, front_y, 0))
    b.kp("front_bottom_right", (-width / 2, -depth / 2, 0))
    b.kp("seat_bottom_left", (inner / 2, -depth / 2, seat_h))
    b.kp("seat_bottom_right", (-inner / 2, -depth / 2, seat_h))
    b.kp("left_bottom_back", (width / 2, depth / 2, 0))
    b.kp("right_bottom_back", (-width / 2, depth / 2, 0))
    b.kp("top_left_corner", (width / 2, depth / 2, back_h))
    b.kp("top_right_corner", (-width / 2, depth / 2, back_h))
    b.kp("seat_top_left", (inner / 2, depth / 2 - back_t, seat_h))
    b.kp("seat_top_right", (-inner / 2, depth / 2 - back_t, seat_h))


def _train(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    width = 3.0 * _u(rng, 0.95, 1.05)
    height = {"tram": 3.4}.get(kind, 4.0) * _u(rng, 0.95, 1.05)
    car_len = {"locomotive": 18.0, "carriages": 16.0, "highspeed": 20.0, "tram": 11.0}[kind] * _u(rng, 0.9, 1.1)
    n_cars = {"locomotive": 1, "carriages": 3, "highspeed": 2, "tram": 3}[kind]
    gap, clear = 0.8, 0.9
    total = n_cars * car_len + (n_cars - 1) * gap
    y = -total / 2
    nose = {"highspeed": 6.0, "locomotive": 2.0, "carriages": 1.0, "tram": 0.6}[kind]
    starts = []
    for k in range(n_cars):
        starts.append(y)
        y0, y1 = y, y + car_len
        if k == 0:
            prof = [(y0, clear), (y1, clear), (y1, height), (y0 + nose, height), (y0, clear + (height - clear) * (0.25 if kind == "highspeed" else 0.55))]
        else:
            prof = [(y0, clear), (y1, clear), (y1, height), (y0, height)]
        b.prism("body", prof, -width / 2, width / 2, taper=0.9)
        win_lo, win_hi = clear + (height - clear) * 0.45, clear + (height - clear) * 0.75
        wy0 = y0 + (nose + 0.5 if k == 0 else 0.8)
        b.box("window", (0, (wy0 + y1 - 0.8) / 2, (win_lo + win_hi) / 2), (width * 0.955, y1 - 0.8 - wy0, win_hi - win_lo))
        b.box("trim", (0, (y0 + y1) / 2, clear + 0.3), (width * 1.01, car_len * 0.99, 0.25))
        for by in (y0 + car_len * 0.18, y1 - car_len * 0.18):
            b.box("dark", (0, by, clear / 2), (width * 0.8, 2.5, clear))
        y = y1 + gap
    if kind in ("locomotive", "carriages", "tram"):
        wf = starts[0] + nose * 0.45
        b.box("window", (0, wf, (height + clear) / 2 + 0.6), (width * 0.8, nose * 0.95 if nose > 0.8 else 0.1, 0.9))
    else:
        b.prism("window", [(starts[0] + nose * 0.55, clear + (height - clear) * 0.62), (starts[0] + nose * 0.9, height - 0.05),
                           (starts[0] + nose * 0.98, height - 0.05), (starts[0] + nose * 0.7, clear + (height - clear) * 0.68)],
                -width * 0.38, width * 0.38)
    for s in (-1, 1):
        b.box("light", (s * width * 0.32, starts[0] + 0.05 + (nose * 0.1 if kind == "highspeed" else 0), clear + 0.6), (0.4, 0.1, 0.25))
    if kind == "tram":
        b.cyl("metal", (0, -total * 0.1, height), (0, -total * 0.1 + 1.5, height + 1.2), 0.05, 6)
    head, tail_y = starts[0], total / 2
    marks = {"head": head, "mid1": starts[1] if n_cars > 1 else -total / 6, "mid2": starts[2] if n_cars > 2 else total / 6,
             "tail": tail_y}
    if n_cars == 2:
        marks["mid1"], marks["mid2"] = starts[0] + car_len, starts[1]
    for label, yy in marks.items():
        for s, side in ((1, "left"), (-1, "right")):
            top_y = yy + (nose if label == "head" else 0.0)
            b.kp(f"{label}_{side}_bottom", (s * width / 2, yy, clear))
            b.kp(f"{label}_{side}_top", (s * width / 2, top_y, height))
    b.kp("head_top", (0, head + nose, height))


def _tvmonitor(b: _Parts, rng: np.random.Generator, kind: str) -> None:
    aspect = {"flat": 1.6, "crt": 1.33, "widescreen": 1.78, "bezel": 1.25}[kind] * _u(rng, 0.97, 1.03)
    w = {"flat": 0.55, "crt": 0.45, "widescreen": 0.9, "bezel": 0.42}[kind] * _u(rng, 0.9, 1.1)
    h = w / aspect
    depth = {"flat": 0.04, "crt": 0.12, "widescreen": 0.05, "bezel": 0.06}[kind]
    bezel = {"bezel": 0.045, "crt": 0.04}.get(kind, 0.015)
    stand = {"flat": 0.14, "crt": 0.0, "widescreen": 0.08, "bezel": 0.16}[kind] * _u(rng, 0.8, 1.2)
    z0 = stand + (0.02 if stand else 0.0)
    b.box("body", (0, 0, z0 + h / 2), (w, depth, h))
    b.box("screen", (0, -depth / 2 - 0.003, z0 + h / 2), (w - 2 * bezel, 0.006, h - 2 * bezel))
    back = depth
    if kind == "crt":
        back = w * _u(rng, 0.7, 0.9)
        b.hull("body", [(x, y, z) for x, y, z in
                        [(sx * w / 2, depth / 2, z0 + zz) for sx in (-1, 1) for zz in (0.0, h)] +
                        [(sx * w * 0.3, back, z0 + h * zz) for sx in (-1, 1) for zz in (0.15, 0.8)]])
    elif kind in ("flat", "bezel"):
        b.box("dark", (0, depth / 2 + 0.02, z0 + h * 0.5), (w * 0.4, 0.04, h * 0.4))
        b.box("dark", (0, depth / 2 + 0.04, (z0 + h * 0.45) / 2), (0.05, 0.03, z0 + h * 0.45))
        b.box("dark", (0, depth / 2 + 0.02, 0.01), (w * 0.45, w * 0.3, 0.02))
        back = max(depth, depth / 2 + 0.06 + w * 0.0)
    else:
        for s in (-1, 1):
            b.box("dark", (s * w * 0.38, 0, (z0) / 2), (0.03, 0.03, z0))
            b.box("dark", (s * w * 0.38, 0, 0.01), (0.05, w * 0.22, 0.02))
    for sx, side in ((1, "left"), (-1, "right")):
        for zz, vert in ((z0, "bottom"), (z0 + h, "top")):
            b.kp(f"front_{vert}_{side}", (sx * w / 2, -depth / 2, zz))
            b.kp(f"back_{vert}_{side}", (sx * w / 2, depth / 2 if kind != "crt" else back, zz))
    b.box("light", (w / 2 - bezel * 1.2, -depth / 2 - 0.004, z0 + bezel * 0.5), (0.012, 0.004, 0.008))


_BUILDERS: dict[str, Callable[..., None]] = {
    "aeroplane": _aeroplane, "bicycle": _bicycle, "boat": _boat, "bottle": _bottle, "bus": _bus,
    "car": _car, "chair": _chair, "motorbike": _motorbike, "sofa": _sofa, "train": _train,
    "tvmonitor": _tvmonitor,
}


EXTRA_STRETCH = (0.67, 1.5)    # per-axis stretch of the models beyond PASCAL3D+'s count (log-uniform)
EXTRA_TAPER = 0.3              # width change from the bottom to the top, up to +-30%
_HALTON_BASES = (2, 3, 5, 7)


def model_count(category: str, cad_scale: int = 1, models_per_category: int | None = None) -> int:
    """Models per category: ``models_per_category`` when given, else PASCAL3D+'s count times
    ``cad_scale``."""
    return int(models_per_category) if models_per_category is not None else CAD_COUNTS[category] * int(cad_scale)


def _radical_inverse(j: int, base: int) -> float:
    """The ``j``-th element of the van der Corput sequence in ``base`` (one Halton coordinate)."""
    value, scale = 0.0, 1.0 / base
    while j:
        j, digit = divmod(j, base)
        value += digit * scale
        scale /= base
    return value


def extra_deformation(category: str, index: int) -> tuple[np.ndarray, float] | None:
    """The stretch (3,) along x, y, z and the taper of model ``index`` of ``category``, or None for
    the first ``CAD_COUNTS[category]`` models (PASCAL3D+'s database, unchanged). Point ``j`` of a
    4-d Halton sequence, ``j`` the model's rank within its sub-type, so that the models of one
    sub-type are spread over the range."""
    if index < CAD_COUNTS[category]:
        return None
    j = index // len(SUBTYPES[category])
    u = [_radical_inverse(j, b) for b in _HALTON_BASES]
    lo, hi = np.log(EXTRA_STRETCH)
    stretch = np.exp(lo + (hi - lo) * np.array(u[:3]))
    return stretch, EXTRA_TAPER * (2.0 * u[3] - 1.0)


def _deform(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, stretch: np.ndarray,
            taper: float) -> np.ndarray:
    """``points`` stretched about the box (lo, hi)'s centre and tapered: x and y scaled by
    1 + taper * h, h in [-0.5, 0.5] the height within the box."""
    centre = (lo + hi) / 2
    height = (points[:, 2] - centre[2]) / max(hi[2] - lo[2], 1e-9)
    out = (points - centre) * stretch
    out[:, :2] *= (1.0 + taper * height)[:, None]
    return out + centre


def build_model(category: str, index: int) -> CadModel:
    """The ``index``-th (0-based) model of ``category``, normalised to the PASCAL3D+ frame."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {list(CATEGORIES)}")
    kinds = SUBTYPES[category]
    kind = kinds[index % len(kinds)]
    rng = np.random.default_rng([CATEGORIES.index(category), index, 20190527])
    parts = _Parts()
    if category == "diningtable":
        _diningtable(parts, rng, kind, index)
    else:
        _BUILDERS[category](parts, rng, kind)
    deformation = extra_deformation(category, index)
    if deformation is not None:
        raw = np.concatenate([p.vertices for p in parts.parts])
        box = raw.min(axis=0), raw.max(axis=0)
        parts.parts = [Part(p.name, _deform(p.vertices, *box, *deformation), p.faces) for p in parts.parts]
        parts.keypoints = {k: _deform(v[None], *box, *deformation)[0] for k, v in parts.keypoints.items()}
    points = np.concatenate([p.vertices for p in parts.parts])
    lo, hi = points.min(axis=0), points.max(axis=0)
    # math.hypot, not np.linalg.norm: that is a BLAS dot, whose rounding differs between CPUs
    centre, scale = (lo + hi) / 2, 1.0 / math.hypot(*(hi - lo))
    normalised = [Part(p.name, (p.vertices - centre) * scale, p.faces) for p in parts.parts]
    keypoints = {k: (v - centre) * scale for k, v in parts.keypoints.items()}
    ordered = {k: keypoints[k] for k in KEYPOINT_NAMES[category] if k in keypoints}
    return CadModel(category, index, kind, normalised, ordered)


def build_database(categories: list[str], cad_scale: int = 1,
                   models_per_category: int | None = None) -> dict[str, list[CadModel]]:
    """Every model of every category in ``categories`` (``model_count`` each)."""
    return {c: [build_model(c, i) for i in range(model_count(c, cad_scale, models_per_category))]
            for c in categories}
