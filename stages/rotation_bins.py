"""Stage ``rotation_bins@N``: the N SO(3) bins and how well they cover SO(3).

Usage: ``python stages/rotation_bins.py N``. Writes ``data/bins/so3_N.npy`` (N, 3, 3) float64 and
``metrics/bins/N.json`` (method and spacing statistics in degrees).
"""

from __future__ import annotations

import sys

from shapepose.atomic import write_json
from shapepose.config import load_params
from shapepose.errors import ConfigError, stage_main
from shapepose.geometry.so3_grid import rotation_bins, spacing_stats, write_bins


def main() -> None:
    if len(sys.argv) != 2 or not sys.argv[1].isdigit():
        raise ConfigError(f"usage: rotation_bins.py N (a positive bin count), got {sys.argv[1:]}")
    n = int(sys.argv[1])
    cfg = load_params()
    try:
        bins = rotation_bins(n, cfg.bins.method)
    except ValueError as exc:
        raise ConfigError(f"params.yaml 'bins.sizes': {exc}") from None
    stats = spacing_stats(bins, seed=cfg.seed)
    path = write_bins("data/bins", bins)
    write_json(f"metrics/bins/{n}.json", {"method": cfg.bins.method, **stats})
    spacing = stats["nn_spacing_deg"]["mean"]
    spacing_text = "none (one bin)" if spacing is None else f"{spacing:.1f} deg"
    print(f"rotation_bins: {n} {cfg.bins.method} bins, mean nearest-neighbour spacing {spacing_text}; "
          f"wrote {path} and metrics/bins/{n}.json")


if __name__ == "__main__":
    stage_main(main)
