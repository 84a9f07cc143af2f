"""Occupancy grids of CAD models, the binvox format, and online rotation of the training volumes.

Occupancy semantics (binvox's, which the paper uses): a voxel is occupied when the model's surface
passes through it or its centre lies inside the model. Thin parts (bicycle tubes, chair legs) thus
survive at 32³, where a pure centre-inside test would drop or fragment them.

The grid of a model is centred on the model origin (the point its pose refers to) and spans
``[-r, r]³`` with ``r`` its largest vertex radius, so any rotation of the model stays inside. Index
``[ix, iy, iz]`` maps to ``(x, y, z)``; voxel centres lie at ``(i + 0.5) / D * 2r - r``.

Inside test: the generalised winding number (Jacobson et al. 2013), which is robust to what CAD
meshes are made of: unions of overlapping closed parts (the numbers add up to >= 1), missing faces
(the number stays near 1 inside) and open sheets (they are caught by the surface test instead).

Online rotation (:class:`VolumeRotator`) scatters a fixed point set per model: surface samples at
most half a voxel apart plus the inside points of the body-centred cubic lattice of voxel centres and
corners (its covering radius, 0.56 voxel, leaves practically no voxel inside the model without a
point, whatever the rotation). Rotating the points and marking the voxels they fall in reproduces the
voxelization of the rotated mesh (mean IoU 0.985, see benchmarks/bench_voxel_rotation.py) at the
cost of one small matrix product per sample and one scatter per batch.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy import ndimage
from tqdm import tqdm

from shapepose.errors import DataError

_WINDING_CHUNK = 1 << 22  # point x face pairs evaluated at once (bounds memory to ~0.5 GB)
_SURFACE_SPACING = 0.5  # surface samples no further apart than this fraction of a voxel
_MARGIN = 0.2  # winding numbers agree when all are above 1 - margin or all below margin


def mesh_radius(mesh: trimesh.Trimesh) -> float:
    """The largest vertex distance from the model origin (the grid's half extent)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if len(vertices) == 0 or len(mesh.faces) == 0:
        raise DataError("mesh: 'faces' is empty; expected a triangle mesh with at least one face")
    radius = float(np.linalg.norm(vertices, axis=1).max())
    if not np.isfinite(radius) or radius <= 0:
        raise DataError(f"mesh: 'vertices' have radius {radius}; expected finite and > 0")
    return radius


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of a triangle soup at ``points`` (P,3) -> (P,): ~1 inside, ~0 out.

    Sum over faces of the signed solid angle (Van Oosterom & Strackee) divided by 4π. Every term is
    affine in the point's products with per-face vectors, so a chunk is four matrix products plus
    element-wise work on (P,F) arrays.
    """
    V = torch.as_tensor(np.asarray(vertices), dtype=torch.float32)
    F = torch.as_tensor(np.asarray(faces, dtype=np.int64))
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    normal = torch.cross(A, B, dim=-1) + torch.cross(B, C, dim=-1) + torch.cross(C, A, dim=-1)
    triple = (A * torch.cross(B, C, dim=-1)).sum(-1)
    AA, BB, CC = (A * A).sum(-1), (B * B).sum(-1), (C * C).sum(-1)
    AB, BC, CA = (A * B).sum(-1), (B * C).sum(-1), (C * A).sum(-1)
    corners = torch.stack([A, B, C, normal]).transpose(1, 2)  # (4,3,F)
    pts = torch.as_tensor(np.asarray(points), dtype=torch.float32).reshape(-1, 3)
    out = torch.zeros(len(pts), dtype=torch.float32)
    step = max(1, _WINDING_CHUNK // len(F))
    with torch.no_grad():
        for start in range(0, len(pts), step):
            p = pts[start:start + step]
            pp = (p * p).sum(-1, keepdim=True)
            pa, pb, pc, pn = (p @ corners).unbind(0)  # each (P,F)
            la = (AA - 2 * pa + pp).clamp_min_(0).sqrt_()
            lb = (BB - 2 * pb + pp).clamp_min_(0).sqrt_()
            lc = (CC - 2 * pc + pp).clamp_min_(0).sqrt_()
            den = (la * lb * lc + (AB - pa - pb + pp) * lc + (BC - pb - pc + pp) * la
                   + (CA - pc - pa + pp) * lb)
            out[start:start + step] = torch.atan2(triple - pn, den).sum(-1)
    return (out / (2 * np.pi)).numpy()


def voxel_centres(resolution: int) -> np.ndarray:
    """Centres of a ``resolution``³ grid over [-1, 1]³, shape (D,D,D,3), index [ix, iy, iz]."""
    axis = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def _voxel_index(points: np.ndarray, resolution: int) -> np.ndarray:
    """Integer voxel index (P,3) of points in [-1, 1]³ (the boundary folds into the edge voxels)."""
    idx = np.floor((points + 1.0) * 0.5 * resolution).astype(np.int64)
    return np.clip(idx, 0, resolution - 1)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the surface no further than ``spacing`` apart (subdivided mesh vertices), thinned
    to one per cell of half that size."""
    dense, _ = trimesh.remesh.subdivide_to_size(vertices, faces, max_edge=spacing, max_iter=16)
    dense = np.asarray(dense, dtype=np.float64)
    _, keep = np.unique(np.floor(dense / (0.5 * spacing)).astype(np.int64), axis=0,
                        return_index=True)
    return dense[np.sort(keep)]


class _Voxelization:
    """Surface voxels and inside test of one mesh, normalised to the unit ball.

    Voxels the surface does not touch form 6-connected regions that lie wholly inside or outside
    (no surface separates two adjacent such voxels); each region is classified by the winding number
    at its voxels next to the surface, and only a region where they disagree (a hole in the mesh
    joins inside and outside) is evaluated voxel by voxel. Points in surface voxels use the winding
    number directly.
    """

    def __init__(self, mesh: trimesh.Trimesh, resolution: int):
        self.radius = mesh_radius(mesh)
        self.resolution = resolution
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64) / self.radius
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.surface = surface_samples(self.vertices, self.faces,
                                       _SURFACE_SPACING * 2.0 / resolution)
        self.shell = np.zeros((resolution,) * 3, dtype=bool)
        ix, iy, iz = _voxel_index(self.surface, resolution).T
        self.shell[ix, iy, iz] = True
        self.inside = self._classify_free()

    def _winding_inside(self, points: np.ndarray) -> np.ndarray:
        return winding_number(self.vertices, self.faces, points) > 0.5

    def _classify_free(self) -> np.ndarray:
        centres = voxel_centres(self.resolution).reshape(-1, 3)
        free = ~self.shell
        labels, count = ndimage.label(free)
        labels = labels.ravel()
        # probe the free voxels next to the surface: a hole joining inside and outside shows there
        border = np.flatnonzero((free & ndimage.binary_dilation(self.shell)).ravel())
        w_border = winding_number(self.vertices, self.faces, centres[border])
        inside = np.zeros(labels.shape, dtype=bool)
        for region in range(1, count + 1):
            voxels = np.flatnonzero(labels == region)
            w = w_border[labels[border] == region]
            if len(w) == 0:  # a region with no surface beside it: the surface is empty
                w = winding_number(self.vertices, self.faces, centres[voxels[:1]])
            if np.all(w > 1 - _MARGIN) or np.all(w < _MARGIN):
                inside[voxels] = w[0] > 0.5
            else:
                inside[voxels] = self._winding_inside(centres[voxels])
        return inside.reshape(self.shell.shape)

    def occupancy(self) -> np.ndarray:
        """Surface voxels plus the voxels whose centre is inside the model."""
        return self.shell | self.inside

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Inside test for points in [-1, 1]³: free voxels answer for their points."""
        ix, iy, iz = _voxel_index(points, self.resolution).T
        result = self.inside[ix, iy, iz]
        near = self.shell[ix, iy, iz]
        result[near] = self._winding_inside(points[near])
        return result

    def rotation_samples(self) -> np.ndarray:
        """Surface samples plus the inside points of the body-centred cubic lattice made of the
        voxel centres and corners (unit-ball coordinates)."""
        D = self.resolution
        corners = (np.stack(np.meshgrid(*[np.arange(D + 1)] * 3, indexing="ij"), -1)
                   .reshape(-1, 3) * (2.0 / D) - 1.0)
        lattice = np.concatenate([voxel_centres(D).reshape(-1, 3), corners])
        lattice = lattice[np.linalg.norm(lattice, axis=1) <= 1.0 + 1e-9]
        inner = lattice[self.contains(lattice)]
        return np.concatenate([self.surface, inner]).astype(np.float32)


def voxelize_mesh(mesh: trimesh.Trimesh, resolution: int = 32) -> np.ndarray:
    """Occupancy (D,D,D) bool of ``mesh`` over [-r, r]³, r = largest vertex radius.

    A voxel is occupied when the surface passes through it or its centre is inside the model.
    """
    return _Voxelization(mesh, resolution).occupancy()


def voxelize_models(meshes: Sequence[trimesh.Trimesh], resolution: int = 32,
                    ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Voxelize every mesh: grids (M,D,D,D) bool, radii (M,), rotation samples per model."""
    grids, radii, samples = [], [], []
    for mesh in tqdm(meshes, desc="voxelize", unit="model", disable=not os.isatty(2)):
        vox = _Voxelization(mesh, resolution)
        grids.append(vox.occupancy())
        radii.append(vox.radius)
        samples.append(vox.rotation_samples())
    return np.stack(grids), np.asarray(radii, dtype=np.float64), samples


def write_voxel_store(directory: str | Path, models: Sequence, grids: np.ndarray, radii: np.ndarray,
                      samples: Sequence[np.ndarray]) -> None:
    """Write the ``voxelize`` products into ``directory`` (the caller makes it atomic).

    ``models`` are :class:`shapepose.data.meshes.CadModel` (shape_id, category, cad_index).
    """
    directory = Path(directory)
    (directory / "binvox").mkdir(parents=True, exist_ok=True)
    np.save(directory / "voxels.npy", grids)
    np.save(directory / "radius.npy", radii)
    VolumeRotator(samples, grids.shape[1]).save(directory / "samples.npz")
    index = []
    for model, grid, radius, pts in zip(models, grids, radii, samples):
        name = f"binvox/{model.shape_id:03d}.binvox"
        write_binvox(directory / name, grid, scale=2 * radius, translate=(-radius,) * 3)
        index.append({"shape_id": int(model.shape_id), "category": model.category,
                      "cad_index": int(model.cad_index), "radius": float(radius),
                      "occupancy": float(grid.mean()), "n_samples": int(len(pts)), "binvox": name})
    (directory / "models.json").write_text(json.dumps(index, indent=2) + "\n")


def voxel_categories(directory: str | Path) -> list[str]:
    """The category of every voxelized model, in ``shape_id`` order (``models.json``)."""
    path = Path(directory) / "models.json"
    if not path.is_file():
        raise DataError(f"{path}: missing (run the voxelize stage)")
    index = json.loads(path.read_text())
    if [entry.get("shape_id") for entry in index] != list(range(len(index))):
        raise DataError(f"{path}: field 'shape_id' must run 0..{len(index) - 1} in order")
    return [str(entry["category"]) for entry in index]


# --------------------------------------------------------------------------------------- binvox

def write_binvox(path: str | Path, vox: np.ndarray, scale: float,
                 translate: Sequence[float]) -> None:
    """Write a cubic bool grid (index [x, y, z]) as a binvox file (run-length encoded, xzy order).

    ``scale`` is the grid's edge length and ``translate`` its minimum corner, so that voxel ``i``
    has its centre at ``(i + 0.5) / D * scale + translate`` (binvox's convention).
    """
    vox = np.asarray(vox, dtype=bool)
    if vox.ndim != 3 or len(set(vox.shape)) != 1:
        raise DataError(f"{path}: voxel grid has shape {vox.shape}; expected a cube (D,D,D)")
    flat = vox.transpose(0, 2, 1).ravel().astype(np.uint8)  # binvox: y fastest, then z, then x
    change = np.flatnonzero(np.diff(flat)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [flat.size]]))
    values = flat[starts]
    # runs longer than 255 split into 255-chunks plus a remainder
    reps = (lengths + 254) // 255
    run_values = np.repeat(values, reps)
    run_lengths = np.full(reps.sum(), 255, dtype=np.int64)
    ends = np.cumsum(reps) - 1
    run_lengths[ends] = lengths - (reps - 1) * 255
    body = np.stack([run_values, run_lengths], axis=1).astype(np.uint8).tobytes()
    d = vox.shape[0]
    tx, ty, tz = (float(t) for t in translate)
    header = (f"#binvox 1\ndim {d} {d} {d}\ntranslate {tx!r} {ty!r} {tz!r}\n"
              f"scale {float(scale)!r}\ndata\n").encode("ascii")
    with open(path, "wb") as fh:
        fh.write(header + body)


def read_binvox(path: str | Path) -> np.ndarray:
    """Read a binvox file into a bool grid indexed [x, y, z]."""
    path = Path(path)
    raw = path.read_bytes()
    marker = raw.find(b"\ndata\n")
    if not raw.startswith(b"#binvox") or marker < 0:
        raise DataError(f"{path}: header: expected '#binvox 1' ... 'data', not a binvox file")
    fields = dict(line.split(" ", 1) for line in raw[:marker].decode("ascii").splitlines()[1:]
                  if " " in line)
    try:
        dims = [int(v) for v in fields["dim"].split()]
    except (KeyError, ValueError):
        raise DataError(f"{path}: header field 'dim': expected three integers") from None
    runs = np.frombuffer(raw[marker + 6:], dtype=np.uint8)
    if runs.size % 2:
        raise DataError(f"{path}: data: expected (value, count) byte pairs, got an odd length")
    flat = np.repeat(runs[0::2].astype(bool), runs[1::2])
    if flat.size != int(np.prod(dims)):
        raise DataError(f"{path}: data: decodes to {flat.size} voxels, expected {np.prod(dims)}")
    return flat.reshape(dims[0], dims[2], dims[1]).transpose(0, 2, 1).copy()


# ------------------------------------------------------------------------------ online rotation

MAX_ROTATED_RESOLUTION = 256  # D³ ≤ 2^24: every voxel index of a volume is exact in fp32


class VolumeRotator:
    """Occupancy volumes of models rotated by arbitrary rotations, computed on the fly.

    Each model is a point set in unit-ball coordinates (:func:`voxelize_models`), kept as one
    (3, P_i) tensor pre-scaled to voxel units; a batch rotates each sample's own points (no
    padding to the largest model) and marks the voxels they land in.
    """

    def __init__(self, samples: Sequence[np.ndarray], resolution: int = 32,
                 device: str | torch.device = "cpu"):
        if len(samples) == 0 or any(len(s) == 0 for s in samples):
            raise DataError("rotation samples: expected a non-empty point set for every model")
        if not 1 <= resolution <= MAX_ROTATED_RESOLUTION:
            raise ValueError(f"rotation samples: resolution {resolution}; expected 1 to "
                             f"{MAX_ROTATED_RESOLUTION} (voxel indices exact in fp32)")
        self.resolution = resolution
        self.device = torch.device(device)
        self.samples = [np.asarray(s, dtype=np.float32) for s in samples]
        half = 0.5 * resolution
        self.points = [torch.as_tensor(s.T * half, device=self.device).contiguous()
                       for s in self.samples]

    @property
    def n_shapes(self) -> int:
        """Number of CAD models (``shape_id`` 0..n_shapes-1)."""
        return len(self.points)

    @classmethod
    def from_meshes(cls, meshes: Sequence[trimesh.Trimesh], resolution: int = 32,
                    device: str | torch.device = "cpu") -> "VolumeRotator":
        return cls(voxelize_models(meshes, resolution)[2], resolution, device)

    def save(self, path: str | Path) -> None:
        """Write the point sets as ``points`` (concatenated) and ``offsets`` (M+1) to an npz."""
        offsets = np.concatenate([[0], np.cumsum([len(s) for s in self.samples])])
        with open(path, "wb") as fh:
            np.savez(fh, points=np.concatenate(self.samples), offsets=offsets,
                     resolution=self.resolution)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> "VolumeRotator":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: rotation samples not found (run the voxelize stage)")
        with np.load(path) as data:
            missing = {"points", "offsets", "resolution"} - set(data.files)
            if missing:
                raise DataError(f"{path}: fields {sorted(missing)} missing; expected points, "
                                "offsets, resolution")
            points, offsets = data["points"], data["offsets"]
            resolution = int(data["resolution"])
        if points.ndim != 2 or points.shape[1] != 3 or offsets[-1] != len(points):
            raise DataError(f"{path}: 'points' {points.shape} / 'offsets' end {offsets[-1]}: "
                            "expected (P,3) points and offsets ending at P")
        return cls([points[a:b] for a, b in zip(offsets[:-1], offsets[1:])], resolution, device)

    def __call__(self, shape_ids: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """(B,) long model ids and (B,3,3) rotations -> (B,1,D,D,D) float32 occupancy of the
        models rotated by ``R`` (a point x of the model lands at R·x)."""
        D = self.resolution
        rot = R.to(self.device, torch.float32)
        # A voxel's index (x·D + y)·D + z in its volume as one product with its cell: a whole
        # number below D³ (exact in fp32 up to D = 256), converted to integers once a model.
        place = torch.tensor([[D * D, D, 1]], dtype=torch.float32, device=self.device)
        out = torch.zeros(len(shape_ids), D ** 3, dtype=torch.float32, device=self.device)
        with torch.autocast(self.device.type, enabled=False):  # fp32 coordinates, always
            for b, shape_id in enumerate(shape_ids.tolist()):
                cell = (rot[b] @ self.points[shape_id]).add_(0.5 * D).floor_().clamp_(0, D - 1)
                out[b, (place @ cell).view(-1).long()] = 1.0
        return out.view(len(shape_ids), 1, D, D, D)


def iou(a: np.ndarray | torch.Tensor, b: np.ndarray | torch.Tensor) -> float:
    """Intersection over union of two occupancy arrays."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def plot_voxels(grids: Sequence[np.ndarray], titles: Sequence[str], path: str | Path,
                columns: int = 6, resolution: int = 16) -> None:
    """A grid of 3D voxel renderings (matplotlib ``ax.voxels``), max-pooled to ``resolution``³."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = (len(grids) + columns - 1) // columns
    fig = plt.figure(figsize=(2.2 * columns, 2.3 * rows))
    for k, (grid, title) in enumerate(zip(grids, titles)):
        f = grid.shape[0] // resolution
        small = grid.reshape(resolution, f, resolution, f, resolution, f).any(axis=(1, 3, 5))
        ax = fig.add_subplot(rows, columns, k + 1, projection="3d")
        ax.voxels(small, facecolors="#4c72b0", edgecolor="#1f2f4f", linewidth=0.1)
        ax.set(xlim=(0, resolution), ylim=(0, resolution), zlim=(0, resolution))
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=20, azim=-60)
        ax.set_axis_off()
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png", metadata={"Software": None})
    plt.close(fig)
