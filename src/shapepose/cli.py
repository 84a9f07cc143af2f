"""``shapepose`` command line: run a trained model on your own photos, and check the trained models.

``shapepose predict IMAGE --box x1,y1,x2,y2 [--box ...] [--boxes FILE.json] [--model DIR] [--out DIR]
[--index auto]``
prints, for every box, the retrieved CAD model, its top-5, the rotation (matrix and PASCAL3D+ angles),
the up-to-scale translation and the bin confidence, and writes an overlay PNG per image and the
retrieved CAD model per box. Boxes are pixel coordinates, 0-based, x2/y2 exclusive (as in the
instance table). Bad input exits with status 2 and one line naming what was wrong.

``shapepose check {fit,retrieval,metric,symmetry,oracle,gradients} [options]`` runs one of the checks of
:mod:`shapepose.checks` on the trained models of the last ``dvc repro`` (from the project root) and
prints Markdown tables; ``shapepose check NAME --help`` says what each one answers.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch

from shapepose.data.augment import cut_crops, normalize, object_boxes
from shapepose.data.crops import build_crop_cache
from shapepose.data.meshes import CadModel, read_cad_models
from shapepose.data.prepared import cad_index
from shapepose.decoding import decode
from shapepose.errors import ConfigError, DataError
from shapepose.evaluation.inference import TrainedRegressor, load_regressor
from shapepose.geometry.camera import translation_to_camera
from shapepose.geometry.rotations import matrix_to_euler
from shapepose.retrieval_index import INDEX_KINDS
from shapepose.retrieval_metric import METRICS
from shapepose.runtime import autocast, resolve_dtype, select_device

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
FOCAL_PX = 3000.0   # PASCAL3D+ viewport x focal: the "common camera model" of the up-to-scale pose


class UsageError(ValueError):
    """A bad command-line input (exit status 2)."""


def parse_box(text: str) -> tuple[float, float, float, float]:
    """``"x1,y1,x2,y2"`` -> a tuple of floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise UsageError(f"--box {text!r}: expected four numbers x1,y1,x2,y2")
    return values  # type: ignore[return-value]


def collect_images(paths: list[str]) -> list[Path]:
    """The images named on the command line, folders expanded to the images inside them."""
    images: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            images += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        elif p.is_file():
            images.append(p)
        else:
            raise UsageError(f"{p}: no such file or folder")
    if not images:
        raise UsageError(f"{', '.join(paths)}: no images found")
    return images


def boxes_for(images: list[Path], cli_boxes: list[str], boxes_file: str | None) -> dict[Path, list]:
    """Boxes per image from ``--box`` (applies to every image) and/or a JSON file mapping image file
    names (or paths) to lists of ``[x1, y1, x2, y2]``."""
    table = {img: [parse_box(b) for b in cli_boxes] for img in images}
    if boxes_file:
        path = Path(boxes_file)
        try:
            raw = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"{path}: not a readable JSON file ({exc})") from None
        if isinstance(raw, list):
            raw = {str(images[0]): raw} if len(images) == 1 else None
        if not isinstance(raw, dict):
            raise UsageError(f"{path}: expected an object mapping image names to lists of boxes")
        for img in images:
            for key in (str(img), img.name):
                for box in raw.get(key, []):
                    if not (isinstance(box, list) and len(box) == 4):
                        raise UsageError(f"{path}: box {box!r} of {key}: expected [x1, y1, x2, y2]")
                    table[img].append(tuple(float(v) for v in box))
    for img, boxes in table.items():
        if not boxes:
            raise UsageError(f"{img}: no box given (use --box x1,y1,x2,y2 or --boxes FILE.json)")
    return table


def read_image(path: Path) -> np.ndarray:
    """RGB uint8 image, or a UsageError naming the file."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise UsageError(f"{path}: not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def check_box(path: Path, box: tuple[float, ...], width: int, height: int) -> None:
    x1, y1, x2, y2 = box
    if not (x2 > x1 and y2 > y1):
        raise UsageError(f"{path}: box {box}: empty (need x2 > x1 and y2 > y1)")
    if x1 < 0 or y1 < 0 or x2 > width or y2 > height:
        raise UsageError(f"{path}: box {box}: outside the {width}x{height} image")


def default_model(metrics_dir: Path = Path("metrics/eval"),
                  models_dir: Path = Path("models/regressor")) -> Path:
    """The best variant of the last ``dvc repro``: highest Acc_pi/6 + Top-1 (class means)."""
    best, best_score = None, -1.0
    for path in sorted(metrics_dir.glob("*.json")):
        m = json.loads(path.read_text())
        score = (m["pose"]["mean"]["acc_pi6"] or 0.0) + (m["retrieval"]["mean"]["top1"] or 0.0)
        if (models_dir / path.stem / "meta.json").is_file() and score > best_score:
            best, best_score = models_dir / path.stem, score
    if best is None:
        raise UsageError(f"no trained model found ({metrics_dir}, {models_dir}): run `dvc repro` "
                         "or pass --model DIR")
    return best


def predict_image(trained: TrainedRegressor, models: list[CadModel], image_path: Path,
                  boxes: list[tuple[float, ...]], crop_size: int, margin: float,
                  device: torch.device, dtype: torch.dtype | None) -> list[dict]:
    """Predictions for the boxes of one image, through the same crop path and precision as the
    ``evaluate`` stage (so the two agree on the same objects)."""
    image = read_image(image_path)
    h, w = image.shape[:2]
    for box in boxes:
        check_box(image_path, box, w, h)
    df = pd.DataFrame([{"image_path": image_path.name, "x1": b[0], "y1": b[1], "x2": b[2], "y2": b[3],
                        "img_w": w, "img_h": h} for b in boxes])
    crops, cache_boxes = build_crop_cache(image_path.parent, df, crop_size, margin)
    net_boxes = object_boxes(df)
    images = cut_crops(torch.from_numpy(crops), cache_boxes, net_boxes, trained.image_size)
    images = normalize(images).to(device).contiguous(memory_format=torch.channels_last)
    with torch.no_grad(), autocast(device, dtype):
        out = trained.model(images)
    pred = decode(out, trained.decoder)
    R = pred["rotation"].cpu().numpy().astype(np.float64)
    t = pred["translation"].cpu().numpy().astype(np.float64)
    side = net_boxes[:, 2]
    px, py, dist = translation_to_camera(t, net_boxes[:, 0] - side / 2, net_boxes[:, 1] - side / 2,
                                         side, side, np.full(len(boxes), FOCAL_PX))
    az, el, th = matrix_to_euler(R)
    by_embedding = "embedding_top" in pred
    top = (pred["embedding_top"] if by_embedding else pred["classifier_top"]).cpu().numpy()
    scores = (-pred["embedding_dist"] if by_embedding else pred["classifier_scores"]).cpu().numpy()
    results = []
    for k, box in enumerate(boxes):
        shape = models[int(pred["shape"][k])]
        results.append({
            "image": str(image_path), "box": list(box), "category": shape.category,
            "shape": {"shape_id": shape.shape_id, "category": shape.category,
                      "cad_index": shape.cad_index},
            "top5": [{"shape_id": int(s), "category": models[int(s)].category,
                      "cad_index": models[int(s)].cad_index, "score": float(sc)}
                     for s, sc in zip(top[k], scores[k])],
            "rotation": R[k].round(6).tolist(),
            "azimuth": float(az[k]), "elevation": float(el[k]), "theta": float(th[k]),
            "translation": t[k].round(6).tolist(),
            "camera": {"px": float(px[k]), "py": float(py[k]), "distance": float(dist[k]),
                       "focal": 1.0, "viewport": FOCAL_PX},
            "bin_index": int(pred["bin_index"][k]), "bin_confidence": float(pred["bin_score"][k]),
        })
    return results


def write_outputs(results: list[dict], models: list[CadModel], out_dir: Path) -> None:
    """The overlay PNG of each image and the retrieved CAD model of each box."""
    from shapepose.synth.render import RenderItem, overlay

    out_dir.mkdir(parents=True, exist_ok=True)
    by_image: dict[str, list[dict]] = {}
    for r in results:
        by_image.setdefault(r["image"], []).append(r)
    for image_name, rows in by_image.items():
        canvas = read_image(Path(image_name))
        stem = Path(image_name).stem
        for k, r in enumerate(rows):
            mesh = models[r["shape"]["shape_id"]].mesh
            item = RenderItem(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
                              rotation=np.asarray(r["rotation"]), distance=r["camera"]["distance"],
                              px=r["camera"]["px"], py=r["camera"]["py"])
            canvas = overlay(canvas, item)
            mesh_path = out_dir / f"{stem}_box{k}_{r['category']}_{r['shape']['cad_index'] + 1:02d}.ply"
            mesh.export(mesh_path)
            r["overlay"] = str(out_dir / f"{stem}_overlay.png")
            r["mesh"] = str(mesh_path)
        cv2.imwrite(str(out_dir / f"{stem}_overlay.png"), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))


def cmd_predict(args: argparse.Namespace) -> None:
    images = collect_images(args.images)
    boxes = boxes_for(images, args.box or [], args.boxes)
    model_dir = Path(args.model) if args.model else default_model()
    if not model_dir.is_dir():
        raise UsageError(f"--model {model_dir}: no such model directory")
    device = select_device()
    try:
        trained = load_regressor(model_dir, device, args.index, args.metric)
        n_shapes, fingerprint = cad_index(args.cad)
    except (FileNotFoundError, DataError) as exc:
        raise UsageError(str(exc)) from None
    if fingerprint != trained.cad_fingerprint or n_shapes != trained.n_shapes:
        raise UsageError(f"--model {model_dir} was trained on another CAD database than {args.cad} "
                         f"({trained.n_shapes} models, fingerprint {trained.cad_fingerprint} vs "
                         f"{n_shapes}, {fingerprint})")
    models = read_cad_models(args.cad)
    meta = json.loads((model_dir / "meta.json").read_text())
    results = []
    for img in images:
        results += predict_image(trained, models, img, boxes[img], meta["crop_size"],
                                 meta["crop_margin"], device, resolve_dtype(meta["precision"], device))
    if not args.no_outputs:
        write_outputs(results, models, Path(args.out))
    print(json.dumps(results, indent=2))


def first_sentence(doc: str) -> str:
    """The first sentence of a docstring's first paragraph, on one line."""
    paragraph = " ".join(doc.split("\n\n")[0].split())
    return re.split(r"(?<=[.?])\s", paragraph, maxsplit=1)[0]


def cmd_check(args: argparse.Namespace) -> None:
    """One check of :mod:`shapepose.checks`; a request it refuses, or a workspace it cannot read,
    is a usage error."""
    from shapepose.checks.workspace import CheckError

    try:
        args.run(args)
    except (CheckError, ConfigError, DataError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None


def add_checks(parser: argparse.ArgumentParser) -> None:
    """The subcommands of ``shapepose check``, one per module of :mod:`shapepose.checks`, their
    help its docstring. Imported here only: ``shapepose predict`` starts without what the checks
    import (OmegaConf, matplotlib, DVCLive)."""
    from shapepose.checks import fit, gradients, metric, oracle, retrieval, symmetry

    checks = parser.add_subparsers(dest="check", required=True)
    for module in (fit, retrieval, metric, symmetry, oracle, gradients):
        doc = module.__doc__
        c = checks.add_parser(module.__name__.rsplit(".", 1)[1], help=first_sentence(doc),
                              description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(c)
        c.set_defaults(func=cmd_check, run=module.run)


def build_parser(with_checks: bool = True) -> argparse.ArgumentParser:
    """The command line; ``with_checks=False`` leaves the subcommands of ``check`` out."""
    parser = argparse.ArgumentParser(prog="shapepose", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("predict", help="retrieve and pose the objects in boxes of your own images")
    p.add_argument("images", nargs="+", help="image files or folders of images")
    p.add_argument("--box", action="append", help="x1,y1,x2,y2 (0-based pixels, x2/y2 exclusive)")
    p.add_argument("--boxes", help="JSON file: {image name: [[x1,y1,x2,y2], ...]}")
    p.add_argument("--model", help="a model directory (default: best variant of the last dvc repro)")
    p.add_argument("--cad", default="data/prepared/cad", help="the CAD database the model was trained on")
    p.add_argument("--out", default="predictions", help="where overlays and meshes are written")
    p.add_argument("--index", default="auto", choices=INDEX_KINDS,
                   help="how the shape database is searched (shapepose.retrieval_index; default auto: "
                        "exact search for small databases)")
    p.add_argument("--metric", default="l2", choices=METRICS,
                   help="the distance of retrieval by the embedding (shapepose.retrieval_metric; "
                        "default l2, the paper's; mahalanobis needs the metric train_regressor "
                        "fitted in the model directory, and retrieves only models it was fitted on)")
    p.add_argument("--no-outputs", action="store_true", help="print JSON only")
    p.set_defaults(func=cmd_predict)
    p = sub.add_parser("check", help="check the trained models of the last dvc repro",
                       description="Checks of the trained models of the last `dvc repro`, run from "
                                   "the project root; each prints Markdown tables (docs/checks.md).")
    if with_checks:
        add_checks(p)
    return parser


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(with_checks=argv[:1] == ["check"]).parse_args(argv)
    try:
        args.func(args)
    except UsageError as exc:
        print(f"shapepose: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
