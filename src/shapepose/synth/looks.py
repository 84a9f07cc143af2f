"""SynthPascal looks: the appearance distribution a split is drawn from.

A look decides how objects are painted, lit and shaded, where backgrounds and occluder textures
come from, and whether azimuths follow the category priors. The geometry of a scene (which models,
their sizes, placement, occluders, truncation, degradations) does not depend on the look, so the
test split's difficulty is the same whatever look the training split uses.

- ``default``: the look of the default test split (per-material colours, one light from the upper
  front, flat shading, the training photo family and four procedural kinds).
- ``randomized``: domain randomisation for training, a superset of ``default``: one plain colour per
  object, random colours per part or patterned parts as well as material colours; lights from any
  side with any ambient level; flat or smooth shading; three more procedural kinds. Pose and shape
  can then only be read off the geometry.
- ``shifted``: the appearance-shifted test split: one plain colour per object, light from below or
  the side, smooth shading, backgrounds from the held-out photo family and the held-out Voronoi kind,
  and azimuths uniform on the circle instead of the category priors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shapepose.synth.backgrounds import (DEFAULT_KINDS, HELD_OUT_KINDS, RANDOMIZED_KINDS, Surfaces,
                                         random_colour)
from shapepose.synth.cad import CadModel

FIXED_COLOURS = {"tyre": (0.08, 0.08, 0.08), "window": (0.12, 0.16, 0.24), "screen": (0.05, 0.06, 0.08),
                 "light": (0.95, 0.93, 0.8), "taillight": (0.8, 0.1, 0.08), "dark": (0.12, 0.12, 0.12)}
PAINT_SCHEMES = ("materials", "plain", "parts", "patterned")


@dataclass(frozen=True)
class Light:
    """One directional light (camera frame: x right, y up, z towards the viewer) and the ambient
    share of the shading."""

    direction: np.ndarray
    ambient: float


@dataclass(frozen=True)
class Look:
    """The appearance distribution of a split (see the module docstring)."""

    name: str
    paint: tuple[float, ...]         # probabilities of PAINT_SCHEMES
    light: str                       # "upper_front" | "any" | "low"
    smooth_p: float                  # probability of smooth (per-vertex) shading
    surfaces: Surfaces
    uniform_azimuth: bool = False


LOOKS = {
    "default": Look("default", (1.0, 0.0, 0.0, 0.0), "upper_front", 0.0, Surfaces("training", DEFAULT_KINDS)),
    "randomized": Look("randomized", (0.35, 0.3, 0.2, 0.15), "any", 0.5,
                       Surfaces("training", RANDOMIZED_KINDS, photo_share=0.7)),
    "shifted": Look("shifted", (0.0, 1.0, 0.0, 0.0), "low", 1.0, Surfaces("held_out", HELD_OUT_KINDS),
                    uniform_azimuth=True),
}


def look(name: str) -> Look:
    """The look called ``name``; a ValueError lists the known ones."""
    if name not in LOOKS:
        raise ValueError(f"unknown SynthPascal look {name!r}: expected one of {sorted(LOOKS)}")
    return LOOKS[name]


def sample_light(rng: np.random.Generator, kind: str) -> Light:
    """A light of the look's distribution: ``upper_front`` (the default look), ``any`` (half the
    time ``upper_front``, else any direction in front of the object with any ambient level) or
    ``low`` (from below and the side)."""
    if kind == "any" and rng.random() < 0.5:
        v = rng.normal(size=3)
        v[2] = abs(v[2]) - 0.2
        return Light(v / np.linalg.norm(v), float(rng.uniform(0.1, 0.7)))
    if kind == "low":
        side = rng.choice([-1.0, 1.0])
        return Light(np.array([side * rng.uniform(0.3, 1.0), rng.uniform(-0.8, -0.1), rng.uniform(0.3, 1.0)]),
                     float(rng.uniform(0.3, 0.5)))
    if kind not in ("upper_front", "any"):
        raise ValueError(f"unknown light kind {kind!r}")
    return Light(np.array([rng.uniform(-1, 1), rng.uniform(-0.2, 1.0), rng.uniform(0.3, 1.0)]),
                 float(rng.uniform(0.25, 0.55)))


def _pattern(rng: np.random.Generator, centroids: np.ndarray) -> np.ndarray:
    """A stripe, check or speckle mask over faces (by their centroids)."""
    freq = rng.uniform(15, 60)
    axis = rng.normal(size=3)
    kind = rng.integers(3)
    if kind == 0:
        return np.sin(centroids @ (axis / np.linalg.norm(axis)) * freq) > 0
    if kind == 1:
        return (np.floor(centroids * freq / 2).sum(axis=1) % 2) == 0
    return rng.random(len(centroids)) < 0.3


def paint(model: CadModel, vertices: np.ndarray, face_parts: np.ndarray, rng: np.random.Generator,
          scheme: str = "materials") -> np.ndarray:
    """Per-face colours ``(F,3)`` in [0, 1] by a paint scheme, with per-face grain:

    - ``materials``: one colour per material role (fixed-ish ones for tyres, glass, lights), a
      pattern on some parts;
    - ``plain``: one colour for the whole object;
    - ``parts``: an independent random colour per part, no fixed roles;
    - ``patterned``: material colours with a pattern on every part.
    """
    faces = model.faces
    if scheme not in PAINT_SCHEMES:
        raise ValueError(f"unknown paint scheme {scheme!r}: expected one of {PAINT_SCHEMES}")
    colours = np.empty((len(faces), 3))
    if scheme == "plain":
        colours[:] = random_colour(rng)
    elif scheme == "parts":
        for i in range(len(model.parts)):
            colours[face_parts == i] = random_colour(rng)
    else:
        palette = {}
        for role in sorted({p.name for p in model.parts}):
            fixed = role in FIXED_COLOURS
            base = np.asarray(FIXED_COLOURS[role]) * rng.uniform(0.8, 1.2) if fixed else random_colour(rng)
            palette[role] = np.clip(base, 0, 1)
        centroids = vertices[faces].mean(axis=1)
        for i, part in enumerate(model.parts):
            sel = face_parts == i
            colour = palette[part.name] * np.ones((int(sel.sum()), 3))
            if scheme == "patterned" or (part.name not in FIXED_COLOURS and rng.random() < 0.35):
                second = random_colour(rng)
                colour[_pattern(rng, centroids[sel])] = second
            colours[sel] = colour
    grain = rng.uniform(0.0, 0.1)
    colours *= 1.0 + rng.uniform(-grain, grain, (len(faces), 1))
    return np.clip(colours, 0.0, 1.0)


def paint_scheme(rng: np.random.Generator, look_: Look) -> str:
    """A paint scheme drawn from the look's probabilities."""
    return PAINT_SCHEMES[int(rng.choice(len(PAINT_SCHEMES), p=np.asarray(look_.paint)))]
