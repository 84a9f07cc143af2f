"""Stage ``voxelize``: 32³ occupancy grids of the CAD models and the point sets for online rotation.

Reads ``data/prepared/cad/``. Writes ``data/voxels/`` (``voxels.npy`` (M,D,D,D) bool, ``radius.npy``
(M,) grid half extents, ``samples.npz`` for :class:`shapepose.data.voxels.VolumeRotator`,
``binvox/{shape_id:03d}.binvox``, ``models.json``) and ``reports/figures/voxels.png``.
"""

from __future__ import annotations

from shapepose.atomic import atomic_path
from shapepose.config import load_params
from shapepose.data.meshes import read_cad_models
from shapepose.data.voxels import plot_voxels, voxelize_models, write_voxel_store
from shapepose.errors import stage_main
from shapepose.runtime import set_threads


def main() -> None:
    cfg = load_params()
    set_threads(cfg.device.workers)
    models = read_cad_models("data/prepared/cad")
    grids, radii, samples = voxelize_models([m.mesh for m in models], cfg.voxelize.resolution)
    with atomic_path("data/voxels", directory=True) as tmp:
        write_voxel_store(tmp, models, grids, radii, samples)
    first = {}
    for model, grid in zip(models, grids):
        first.setdefault(model.category, (grid, f"{model.category} {model.cad_index + 1}"))
    with atomic_path("reports/figures/voxels.png") as tmp:
        plot_voxels([g for g, _ in first.values()], [t for _, t in first.values()], tmp)
    print(f"voxelize: {len(models)} models at {cfg.voxelize.resolution}^3, mean occupancy "
          f"{grids.mean():.3f}, {sum(len(s) for s in samples)} rotation samples; wrote data/voxels "
          "and reports/figures/voxels.png")


if __name__ == "__main__":
    stage_main(main)
