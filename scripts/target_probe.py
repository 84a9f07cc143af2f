"""Does the pose-dependence of Stage I's shape vector limit retrieval by the regressed embedding?

The paper's Stage II target is the Stage I embedding of the object's model *in the object's pose*;
retrieval compares the regressed shape vector with the database (the model's vector averaged over
`embedding.database_rotations` poses). Were Stage I's shape vector pose-invariant, as the paper
intends, the two would coincide. `shapepose check retrieval` shows how far apart they are: the mean
L2 of a target to its own model's database vector, beside the median distance from a database
vector to the nearest other model's. This probe retrains one disentangled variant with the shape
half of every target replaced by its model's database vector (the pose half unchanged) and prints
its validation figures beside the committed run's: if the pose noise of the targets were what
limits retrieval, Top-1 would rise.

Trains in `experiments/target_probe/` (its own `data/targets`, checkpoints and model; the committed
`data/prepared`, `data/bins` and `models/pretrain` linked in), about as long as the variant's
`train_regressor` stage. Run after `dvc repro`:
`python scripts/target_probe.py [--variant full-b32]`
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import numpy as np

from shapepose.config import Config, load_params
from shapepose.data.prepared import Prepared, load_prepared
from shapepose.data.targets import read_targets, write_targets
from shapepose.distributed import data_parallel
from shapepose.evaluation.inference import load_regressor, other_searches
from shapepose.evaluation.protocol import evaluate_variant
from shapepose.runtime import resolve_dtype, select_device
from shapepose.train.regressor import train_regressor


def invariant_targets(source: Path, destination: Path, shape_id: np.ndarray, n_shapes: int) -> None:
    """Write ``source``'s targets into ``destination`` with each row's retrieval slice replaced by
    its model's database vector."""
    targets = read_targets(source, len(shape_id), n_shapes)
    vectors = targets.vectors.copy()
    vectors[:, targets.shape_slice] = targets.shape_db[shape_id][:, targets.shape_slice]
    write_targets(destination, targets.embedding, vectors, targets.shape_db, targets.retrieval_slice)


def link(root: Path, path: str, source: Path | None = None) -> None:
    """``root/path`` as a symbolic link to ``source`` (default: the committed workspace's
    ``path``), replacing a link already there."""
    (root / path).parent.mkdir(parents=True, exist_ok=True)
    if (root / path).is_symlink():
        (root / path).unlink()
    (root / path).symlink_to(source if source is not None else Path(path).resolve())


def retrain(cfg: Config, variant: str, root: Path, linked: tuple[str, ...]) -> dict[str, float]:
    """Train ``variant`` by ``cfg`` in ``root``, with the committed workspace's ``linked`` paths
    linked in and its own checkpoints, model (``root/models/<variant>``) and DVCLive log
    (``root/live/<variant>``); returns the last epoch's validation figures. The working directory
    is ``root`` while it trains (so that its checkpoints/ stay apart from the pipeline's and from
    other runs') and the caller's again afterwards."""
    for path in linked:
        link(root, path)
    with contextlib.chdir(root):
        return train_regressor(cfg, variant, Path("data/prepared"), Path("data/bins"),
                               Path("data/targets"), Path("models/pretrain"), Path("models") / variant,
                               Path("live") / variant, data_parallel(1, cfg.device.workers))


def evaluate_on_test(model_dir: Path, cfg: Config, data: Prepared, metric: str) -> dict:
    """The ``evaluate`` stage's metrics of the model in ``model_dir`` on the default test set of
    ``data``, retrieving under ``metric`` (and, as the stage does, under the others it serves)."""
    device = select_device()
    trained = load_regressor(model_dir, device, cfg.retrieval.index, metric)
    return evaluate_variant(trained, data, list(cfg.data.categories), cfg.regressor.batch_size,
                            resolve_dtype(cfg.device.precision, device), device, metric,
                            other_searches(trained, model_dir, metric, device))[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="full-b32")
    parser.add_argument("--root", type=Path, default=Path("experiments/target_probe"))
    args = parser.parse_args()
    cfg = load_params()
    if args.variant not in cfg.variants:
        parser.error(f"--variant {args.variant}: not a variant of params.yaml ({sorted(cfg.variants)})")
    embedding = cfg.variants[args.variant].embedding
    if embedding != "disentangled":
        parser.error(f"--variant {args.variant}: embedding {embedding!r}; the probe needs a "
                     "disentangled variant (an entangled vector has no pose-free part to replace)")
    committed = json.loads(Path(f"metrics/train/regressor/{args.variant}/metrics.json").read_text())["val"]
    data = load_prepared(Path("data/prepared"))
    root = args.root.resolve()
    invariant_targets(Path("data/targets") / embedding, root / "data/targets" / embedding,
                      data.table["shape_id"].to_numpy(np.int64), data.n_shapes)
    probe = retrain(cfg, args.variant, root, ("data/prepared", "data/bins", "models/pretrain"))
    print(f"\n{args.variant}, validation rows held out of the training split (Top-1 by embedding):\n")
    print("| Stage II shape target | MedErr | Acc_π/6 | Top-1 |\n|---|---|---|---|")
    for name, figures in (("the model in the object's pose (paper, committed)", committed),
                          ("the model's database vector (pose-free)", probe)):
        print(f"| {name} | {figures['med_err_deg']:.1f}° | {figures['acc_pi6']:.3f} | "
              f"{figures['top1']:.3f} |")


if __name__ == "__main__":
    main()
