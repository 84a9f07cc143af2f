"""Voxelization, the binvox format and online voxel rotation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from trimesh.exchange.binvox import load_binvox

from shapepose.checks.symmetry import HALF_TURNS, half_turn_iou
from shapepose.data.voxels import (VolumeRotator, iou, mesh_radius, read_binvox, voxel_centres,
                                   voxelize_mesh, voxelize_models, winding_number, write_binvox)
from shapepose.errors import DataError
from shapepose.geometry.rotations import random_rotations, rot_x, rot_z

D = 32


def _rotated(mesh: trimesh.Trimesh, R: np.ndarray) -> trimesh.Trimesh:
    T = np.eye(4)
    T[:3, :3] = R
    return mesh.copy().apply_transform(T)


def _voxels_meeting_box(lo: np.ndarray, hi: np.ndarray, r: float) -> int:
    """Exact number of grid voxels over [-r, r]³ that intersect the axis-aligned box [lo, hi]."""
    edges = np.linspace(-r, r, D + 1)
    per_axis = [np.sum((edges[1:] > lo[k]) & (edges[:-1] < hi[k])) for k in range(3)]
    return int(np.prod(per_axis))


def _voxels_meeting_ball(radius: float, r: float) -> int:
    """Exact number of grid voxels over [-r, r]³ that intersect the ball |x| <= radius."""
    lo = (np.arange(D) / D) * 2 * r - r
    lo3 = np.stack(np.meshgrid(lo, lo, lo, indexing="ij"), -1)
    nearest = np.clip(0.0, lo3, lo3 + 2 * r / D)
    return int((np.linalg.norm(nearest, axis=-1) <= radius).sum())


def test_box_fills_the_voxels_it_meets() -> None:
    box = trimesh.creation.box((1.0, 0.6, 0.4)).apply_translation((0.1, -0.05, 0.02))
    occ = voxelize_mesh(box, D)
    r = mesh_radius(box)
    expected = _voxels_meeting_box(box.bounds[0], box.bounds[1], r)
    assert occ.dtype == bool and occ.shape == (D, D, D)
    assert abs(occ.sum() / expected - 1) < 0.05
    # and its interior is solid: the voxels wholly inside the box are all occupied
    c = voxel_centres(D) * r
    deep = np.all((c > box.bounds[0] + 2 * r / D) & (c < box.bounds[1] - 2 * r / D), axis=-1)
    assert deep.sum() > 500 and occ[deep].all()
    # and nothing far outside it is
    far = np.any((c < box.bounds[0] - 2 * r / D) | (c > box.bounds[1] + 2 * r / D), axis=-1)
    assert not occ[far].any()


def test_sphere_fills_the_voxels_it_meets() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    occ = voxelize_mesh(sphere, D)
    expected = _voxels_meeting_ball(0.8 * 0.995, mesh_radius(sphere))  # inscribed polyhedron
    assert abs(occ.sum() / expected - 1) < 0.05


def test_grid_convention_index_is_xyz() -> None:
    # a small cube on the +x side, offset in y: occupies high ix and iy near the middle
    part = trimesh.creation.box((0.2, 0.2, 0.2)).apply_translation((0.7, 0.0, 0.0))
    anchor = trimesh.creation.box((0.05, 0.05, 0.05)).apply_translation((-0.95, 0.0, 0.0))
    occ = voxelize_mesh(trimesh.util.concatenate([part, anchor]), D)
    ix, iy, iz = np.nonzero(occ)
    main = ix > D // 2
    assert main.sum() > 20 and ix[main].min() > 0.7 * D and abs(iy[main].mean() - D / 2 + 0.5) < 1.5


def test_union_of_overlapping_parts_is_filled() -> None:
    # two crossing bars and a post: their overlaps make a parity test fail, the winding number not
    parts = [trimesh.creation.box((1.2, 0.3, 0.3)), trimesh.creation.box((0.3, 1.2, 0.3)),
             trimesh.creation.cylinder(radius=0.12, height=1.0, sections=24)]
    union = trimesh.util.concatenate(parts)
    occ = voxelize_mesh(union, D)
    c = voxel_centres(D) * mesh_radius(union)
    inside_any = np.zeros(c.shape[:3], dtype=bool)
    for p in parts:
        inside_any |= p.contains(c.reshape(-1, 3)).reshape(c.shape[:3])
    assert inside_any.sum() > 300
    assert occ[inside_any].all()  # every voxel whose centre is in some part is filled
    centre = (D // 2 - 1, D // 2, D // 2)  # inside all three parts
    assert occ[centre]


def test_mesh_with_a_missing_face_is_still_filled() -> None:
    box = trimesh.creation.box((1.0, 0.7, 0.5))
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    assert not holed.is_watertight
    full, leaky = voxelize_mesh(box, D), voxelize_mesh(holed, D)
    assert iou(full, leaky) > 0.97


def test_winding_number_inside_outside() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=2)
    w = winding_number(sphere.vertices, sphere.faces, np.array([[0, 0, 0], [0.3, 0.2, 0], [2, 0, 0]]))
    np.testing.assert_allclose(w, [1, 1, 0], atol=1e-3)


def test_empty_mesh_is_a_data_error() -> None:
    with pytest.raises(DataError, match="faces"):
        voxelize_mesh(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)))


def test_binvox_round_trip_and_trimesh_reads_it(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    vox = rng.random((D, D, D)) < 0.3
    vox[:, :, :4] = True  # long runs (> 255) too
    vox[5, 7, 9] = False
    path = tmp_path / "a.binvox"
    write_binvox(path, vox, scale=1.6, translate=(-0.8, -0.8, -0.8))
    np.testing.assert_array_equal(read_binvox(path), vox)
    with open(path, "rb") as fh:
        grid = load_binvox(fh)  # trimesh's independent parser, xzy order
    np.testing.assert_array_equal(grid.matrix, vox)
    text = path.read_bytes()[:80].decode("ascii", "replace")
    assert text.startswith("#binvox 1\ndim 32 32 32\ntranslate -0.8 -0.8 -0.8\nscale 1.6\ndata\n")


def test_read_binvox_written_by_trimesh(tmp_path: Path) -> None:
    from trimesh.exchange.binvox import export_binvox
    from trimesh.voxel import VoxelGrid

    vox = np.zeros((16, 16, 16), dtype=bool)
    vox[2:9, 4:6, 1:15] = True
    vox[12, 3, 7] = True
    path = tmp_path / "t.binvox"
    path.write_bytes(export_binvox(VoxelGrid(vox)))
    np.testing.assert_array_equal(read_binvox(path), vox)


def test_read_binvox_rejects_other_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.binvox"
    bad.write_bytes(b"hello")
    with pytest.raises(DataError, match="bad.binvox"):
        read_binvox(bad)


@pytest.fixture(scope="module")
def models() -> list[trimesh.Trimesh]:
    chair_like = trimesh.util.concatenate(
        [trimesh.creation.box((0.8, 0.8, 0.1))]
        + [trimesh.creation.cylinder(0.04, 0.7, sections=12).apply_translation((x, y, -0.35))
           for x in (-0.35, 0.35) for y in (-0.35, 0.35)]
        + [trimesh.creation.box((0.8, 0.08, 0.7)).apply_translation((0, 0.36, 0.35))])
    return [chair_like, trimesh.creation.box((1.0, 0.5, 0.3)).apply_translation((0.2, 0, 0)),
            trimesh.creation.icosphere(2, radius=0.5).apply_translation((0, 0.3, 0))]


def test_rotator_matches_voxelizing_the_rotated_mesh(models: list[trimesh.Trimesh]) -> None:
    rotator = VolumeRotator.from_meshes(models)
    R = random_rotations(6, np.random.default_rng(3))
    ids = torch.tensor([0, 1, 2, 0, 1, 2])
    out = rotator(ids, torch.as_tensor(R, dtype=torch.float32))
    assert out.shape == (6, 1, D, D, D) and out.dtype == torch.float32
    for k in range(6):
        direct = voxelize_mesh(_rotated(models[int(ids[k])], R[k]), D)
        assert iou(out[k, 0].numpy() > 0, direct) > 0.95
    identity = rotator(torch.arange(3), torch.eye(3).expand(3, 3, 3))
    grids, _, _ = voxelize_models(models)
    for k in range(3):
        assert iou(identity[k, 0].numpy() > 0, grids[k]) > 0.97


def test_rotating_by_r_moves_occupancy_where_r_says(models: list[trimesh.Trimesh]) -> None:
    rotator = VolumeRotator.from_meshes(models[1:2])
    # +90 deg about z maps +x to +y: the box shifted along +x ends up on the +y side
    Rz = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    vol = rotator(torch.tensor([0]), Rz)[0, 0].numpy()
    ix, iy, _ = np.nonzero(vol)
    assert iy.mean() > D / 2 + 2 and abs(ix.mean() - (D - 1) / 2) < 1


def test_rotator_save_load_and_errors(tmp_path: Path, models: list[trimesh.Trimesh]) -> None:
    rotator = VolumeRotator.from_meshes(models)
    rotator.save(tmp_path / "samples.npz")
    again = VolumeRotator.load(tmp_path / "samples.npz")
    R = torch.as_tensor(random_rotations(3, np.random.default_rng(0)), dtype=torch.float32)
    assert torch.equal(rotator(torch.arange(3), R), again(torch.arange(3), R))
    np.savez(tmp_path / "broken.npz", points=np.zeros((4, 3)))
    with pytest.raises(DataError, match="offsets"):
        VolumeRotator.load(tmp_path / "broken.npz")


def test_rotator_ignores_autocast(models: list[trimesh.Trimesh]) -> None:
    # volumes made inside a bf16 autocast region must be the fp32 ones (bf16 cannot hold indices)
    rotator = VolumeRotator.from_meshes(models)
    R = torch.as_tensor(random_rotations(3, np.random.default_rng(1)), dtype=torch.float32)
    plain = rotator(torch.arange(3), R)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.equal(rotator(torch.arange(3), R), plain)


@pytest.mark.parametrize("name,R", [("z (up)", rot_z(np.pi)), ("x", rot_x(np.pi)),
                                    ("y", rot_z(np.pi / 2) @ rot_x(np.pi) @ rot_z(-np.pi / 2))])
def test_the_symmetry_checks_half_turns_are_the_rotators(name: str, R: np.ndarray) -> None:
    """``shapepose check symmetry`` turns a canonical grid half a turn about an axis by reversing
    two index axes; the online rotator, which builds Stage I's inputs, must give that very grid."""

    points = np.random.default_rng(3).uniform(-0.9, 0.9, (400, 3))
    rotator = VolumeRotator([points], resolution=16)
    volume = rotator(torch.tensor([0]), torch.eye(3)[None])[0, 0].numpy().astype(bool)
    turned = rotator(torch.tensor([0]), torch.as_tensor(R, dtype=torch.float32)[None])[0, 0].numpy()
    assert np.array_equal(turned.astype(bool), np.flip(volume, axis=HALF_TURNS[name]))
    assert half_turn_iou(volume[None], HALF_TURNS[name])[0] < 0.5  # random points: no symmetry
    symmetric = volume | np.flip(volume, axis=HALF_TURNS[name])
    assert half_turn_iou(symmetric[None], HALF_TURNS[name])[0] == 1.0


def test_rotator_marks_the_voxel_of_every_rotated_point() -> None:
    """Each rotated point lands in the voxel floor(R·x·D/2 + D/2) of its own volume (clamped to
    the grid), and nothing else is marked; volumes above 256³ are refused (fp32 indices)."""
    rng = np.random.default_rng(5)
    D = 8
    samples = [rng.uniform(-1.2, 1.2, (n, 3)) for n in (30, 55)]
    R = random_rotations(3, rng)
    ids = torch.tensor([1, 0, 1])
    volumes = VolumeRotator(samples, resolution=D)(ids, torch.as_tensor(R, dtype=torch.float32))
    assert volumes.shape == (3, 1, D, D, D) and volumes.dtype == torch.float32
    for b, k in enumerate(ids.tolist()):
        cells = np.clip(np.floor(samples[k] @ R[b].T * D / 2 + D / 2), 0, D - 1).astype(int)
        expected = np.zeros((D, D, D))
        expected[tuple(cells.T)] = 1.0
        assert np.array_equal(volumes[b, 0].numpy(), expected)
    with pytest.raises(ValueError, match="resolution 512"):
        VolumeRotator(samples, resolution=512)
