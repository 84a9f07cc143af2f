"""SynthPascal: CAD builders, the on-disk format, determinism and the official reader on the output."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import trimesh

from shapepose.categories import CAD_COUNTS, CATEGORIES
from shapepose.config import SynthConfig
from shapepose.data.pascal3d import load_instances
from shapepose.synth.cad import KEYPOINT_NAMES, build_database, build_model, extra_deformation, model_count
from shapepose.synth.backgrounds import (DEFAULT_KINDS, HELD_OUT_KINDS, RANDOMIZED_KINDS, background,
                                         photos)
from shapepose.synth import mat5, writer
from shapepose.synth.generate import generate_dataset, plan_jobs, plan_shifted_jobs
from shapepose.synth.looks import LOOKS, PAINT_SCHEMES, paint
from shapepose.synth.scenes import sample_viewpoint

# (category, keypoint that must be higher, keypoint that must be lower)
ABOVE = [("car", "upper_left_windshield", "left_front_wheel"), ("bottle", "mouth", "bottom"),
         ("chair", "back_upper_left", "seat_upper_left"), ("bus", "body_front_left_upper", "left_front_wheel"),
         ("tvmonitor", "front_top_left", "front_bottom_left"), ("sofa", "top_left_corner", "front_bottom_left"),
         ("aeroplane", "rudder_upper", "tail"), ("bicycle", "head_center", "left_front_wheel"),
         ("motorbike", "left_handle_center", "left_front_wheel"), ("train", "head_top", "head_left_bottom"),
         ("diningtable", "top_up", "leg_upper_left"), ("boat", "head", "head_down")]
# (category, keypoint at the front (y < 0), keypoint at the back (y > 0))
FRONT = [("car", "left_front_light", "left_back_trunk"), ("bus", "body_front_left_lower", "body_back_left_lower"),
         ("aeroplane", "noselanding", "tail"), ("bicycle", "left_front_wheel", "left_back_wheel"),
         ("motorbike", "headlight_center", "back_seat"), ("boat", "head", "tail"),
         ("chair", "seat_lower_left", "back_upper_left"), ("sofa", "seat_bottom_left", "left_bottom_back"),
         ("tvmonitor", "front_top_left", "back_top_left"), ("train", "head_left_bottom", "tail_left_bottom")]


@pytest.fixture(scope="module")
def database():
    return build_database(list(CATEGORIES))


def test_database_counts(database) -> None:
    assert {c: len(m) for c, m in database.items()} == CAD_COUNTS
    assert sum(len(m) for m in database.values()) == 79
    assert model_count("car", 3) == 30
    assert len(build_database(["train"], cad_scale=3)["train"]) == 12


@pytest.mark.parametrize("category", CATEGORIES)
def test_builders_give_valid_normalised_meshes(database, category: str) -> None:
    for model in database[category]:
        v, f = model.vertices, model.faces
        assert len(v) > 0 and len(f) > 0 and np.isfinite(v).all()
        assert f.min() >= 0 and f.max() < len(v)
        lo, hi = v.min(axis=0), v.max(axis=0)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)
        assert np.allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert set(model.keypoints) <= set(KEYPOINT_NAMES[category])
        assert len(model.keypoints) >= len(KEYPOINT_NAMES[category]) // 2
        if category not in ("boat", "aeroplane"):  # z up: stands on a base as wide as itself
            bottom = v[v[:, 2] < lo[2] + 0.05 * (hi[2] - lo[2])]
            spread = (bottom[:, :2].max(axis=0) - bottom[:, :2].min(axis=0)) / (hi - lo)[:2]
            assert spread.max() > 0.3, (model.subtype, spread)


@pytest.mark.parametrize("category,high,low", ABOVE)
def test_z_is_up(database, category: str, high: str, low: str) -> None:
    for model in database[category]:
        if high in model.keypoints and low in model.keypoints:
            assert model.keypoints[high][2] > model.keypoints[low][2], (model.subtype, high, low)


@pytest.mark.parametrize("category,front,back", FRONT)
def test_front_is_minus_y(database, category: str, front: str, back: str) -> None:
    for model in database[category]:
        assert model.keypoints[front][1] < 0, (model.subtype, front)
        assert model.keypoints[front][1] < model.keypoints[back][1], (model.subtype, front, back)
        # left is +x (the object's own left when it faces -y)
        left = [p for n, p in model.keypoints.items() if "left" in n]
        right = [p for n, p in model.keypoints.items() if "right" in n]
        assert np.mean([p[0] for p in left]) > 0 > np.mean([p[0] for p in right])


def test_asymmetric_details_define_the_front(database) -> None:
    bottle = database["bottle"][0]
    label = next(p for p in bottle.parts if p.name == "label")
    assert label.vertices[:, 1].mean() < -0.01          # the label faces the front
    monitor = database["tvmonitor"][0]
    screen = next(p for p in monitor.parts if p.name == "screen")
    stand = [p for p in monitor.parts if p.name == "dark"]
    assert screen.vertices[:, 1].mean() < 0 < np.mean([p.vertices[:, 1].mean() for p in stand])


def test_models_within_a_category_differ(database) -> None:
    for category, models in database.items():
        extents = np.array([m.vertices.max(0) - m.vertices.min(0) for m in models])
        for i in range(len(models)):
            for j in range(i + 1, len(models)):
                same_shape = len(models[i].vertices) == len(models[j].vertices) and \
                    np.allclose(models[i].vertices, models[j].vertices)
                assert not same_shape, (category, i, j)
        assert extents.std(axis=0).max() > 0.005, category


def test_build_model_is_deterministic() -> None:
    a, b = build_model("car", 3), build_model("car", 3)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_viewpoint_priors_are_biased() -> None:
    rng = np.random.default_rng(0)
    car = np.array([sample_viewpoint("car", rng) for _ in range(2000)])
    bottle = np.array([sample_viewpoint("bottle", rng) for _ in range(2000)])
    aero = np.array([sample_viewpoint("aeroplane", rng) for _ in range(2000)])
    frontal = lambda az: np.mean(np.minimum(az % 360, 360 - az % 360) < 30)  # noqa: E731
    assert frontal(bottle[:, 0]) > 0.6 > frontal(car[:, 0])
    assert abs(np.median(car[:, 1]) - 7) < 3 and np.std(aero[:, 1]) > np.std(car[:, 1])
    assert np.abs(car[:, 2]).max() <= 15
    for ang in (car, bottle, aero):
        assert ((ang[:, 0] >= 0) & (ang[:, 0] < 360)).all()


def test_uniform_azimuth_keeps_the_elevation_prior() -> None:
    rng = np.random.default_rng(0)
    car = np.array([sample_viewpoint("car", rng, uniform_azimuth=True) for _ in range(4000)])
    counts, _ = np.histogram(car[:, 0], bins=8, range=(0, 360))
    assert counts.min() > 0.8 * len(car) / 8          # flat, where the prior peaks at 0/90/180/270
    assert abs(np.median(car[:, 1]) - 7) < 3


@pytest.mark.parametrize("look", sorted(LOOKS))
def test_backgrounds_are_never_flat(look: str) -> None:
    rng = np.random.default_rng(3)
    for _ in range(12):
        img = background(rng, 96, 72, LOOKS[look].surfaces)
        assert img.shape == (72, 96, 3) and img.dtype == np.uint8
        assert img.reshape(-1, 3).std(axis=0).max() > 3


def test_the_shifted_look_holds_out_its_surfaces() -> None:
    assert len(photos("training")) >= 10 and len(photos("held_out")) >= 5
    training = {p.tobytes()[:4096] for p in photos("training")}
    assert not training & {p.tobytes()[:4096] for p in photos("held_out")}
    trained_on = set(LOOKS["randomized"].surfaces.kinds) | set(LOOKS["default"].surfaces.kinds)
    assert set(LOOKS["shifted"].surfaces.kinds) == set(HELD_OUT_KINDS) and not trained_on & set(HELD_OUT_KINDS)
    assert LOOKS["shifted"].surfaces.photos == "held_out" and LOOKS["randomized"].surfaces.photos == "training"
    assert set(DEFAULT_KINDS) < set(RANDOMIZED_KINDS)


@pytest.mark.parametrize("scheme", PAINT_SCHEMES)
def test_paint_schemes(database, scheme: str) -> None:
    model = database["car"][0]
    colours = paint(model, model.vertices, model.face_parts, np.random.default_rng(1), scheme)
    assert colours.shape == (len(model.faces), 3) and (colours >= 0).all() and (colours <= 1).all()
    spread = colours.max(axis=0) - colours.min(axis=0)
    if scheme == "plain":      # one colour, up to the per-face grain (at most +-10 %)
        assert (colours / np.maximum(colours.mean(axis=0), 1e-6)).std(axis=0).max() < 0.07
    else:
        assert spread.max() > 0.2


def _tree_digest(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


TINY = SynthConfig(train_images=14, test_images=10, width=96, height=72, max_objects=3, cad_scale=1,
                   models_per_category=None,
                   train_look="randomized", shifted_images=0)
CATS = ["car", "chair", "bottle", "tvmonitor"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("synth") / "a"
    return out, generate_dataset(TINY, CATS, 0, out, workers=1)


def test_same_seed_identical_files_any_worker_count(tiny, tmp_path: Path) -> None:
    out, _ = tiny
    again = tmp_path / "b"
    generate_dataset(TINY, CATS, 0, again, workers=2)
    assert _tree_digest(out) == _tree_digest(again)
    other = tmp_path / "c"
    generate_dataset(TINY, CATS, 1, other, workers=1)
    assert _tree_digest(out) != _tree_digest(other)


def test_test_split_is_the_same_whatever_the_training_split(tiny, tmp_path: Path) -> None:
    out, _ = tiny
    bigger = dataclasses.replace(TINY, train_images=TINY.train_images + 9)
    other = tmp_path / "bigger"
    stats = generate_dataset(bigger, CATS, 0, other, workers=1)
    test_ids = {img["image_id"] for img in stats["images"] if img["split"] == "test"}
    main = "PASCAL/VOCdevkit/VOC2012/ImageSets/Main"
    files = [p.relative_to(out) for p in sorted(out.rglob("*")) if p.is_file()
             and (p.stem in test_ids or (p.parent == out / main and p.stem.endswith("val")))]
    assert len(files) >= 2 * len(test_ids) + len(CATS) + 1
    for rel in files:   # test images, their annotations and the VOC val lists, byte for byte
        assert (out / rel).read_bytes() == (other / rel).read_bytes(), rel
    assert plan_jobs(bigger, CATS, 0)[-TINY.test_images:] == plan_jobs(TINY, CATS, 0)[-TINY.test_images:]


def test_shifted_root(tmp_path: Path) -> None:
    shifted_cfg = dataclasses.replace(TINY, shifted_images=8)
    stats = generate_dataset(shifted_cfg, CATS, 0, tmp_path / "shifted", workers=1, shifted=True)
    assert {j.look for j in plan_shifted_jobs(shifted_cfg, CATS)} == {"shifted"}
    assert all(img["split"] == "test" for img in stats["images"]) and len(stats["images"]) == 8
    reader_table = load_instances(tmp_path / "shifted", CATS)
    assert set(reader_table.split) == {"test"} and len(reader_table) > 0


def test_layout_and_splits(tiny) -> None:
    out, stats = tiny
    jobs = plan_jobs(TINY, CATS, 0)
    assert len(jobs) == 24 and all(j.split == "test" for j in jobs[14:])
    assert {j.look for j in jobs[:14]} == {TINY.train_look} and {j.look for j in jobs[14:]} == {"default"}
    assert {j.source for j in jobs[:14]} == {"imagenet", "pascal"}
    main = out / "PASCAL/VOCdevkit/VOC2012/ImageSets/Main"
    for cat in CATS:
        assert (out / "CAD" / f"{cat}.mat").is_file()
        assert len(list((out / "CAD" / cat).glob("*.off"))) == CAD_COUNTS[cat]
        for split in ("train", "val"):
            assert (out / "Image_sets" / f"{cat}_imagenet_{split}.txt").is_file()
            assert (main / f"{cat}_{split}.txt").is_file()
    val_ids = (main / "val.txt").read_text().split()
    assert len(val_ids) == sum(1 for img in stats["images"] if img["split"] == "test" and img["present"])
    for line in (main / "car_val.txt").read_text().splitlines():
        image_id, label = line.split()
        present = (out / "Annotations" / "car_pascal" / f"{image_id}.mat").is_file()
        assert (label in ("1", "0")) == present
    for img in stats["images"]:
        for cat in img["present"]:
            folder = f"{cat}_{img['source']}"
            assert (out / "Images" / folder / f"{img['image_id']}.{img['ext']}").is_file()
            assert (out / "Annotations" / folder / f"{img['image_id']}.mat").is_file()


def test_annotation_nesting_and_cad_mat(tiny) -> None:
    out, stats = tiny
    img = next(i for i in stats["images"] if i["present"])
    cat = img["present"][0]
    record = scipy.io.loadmat(out / "Annotations" / f"{cat}_{img['source']}" / f"{img['image_id']}.mat")["record"]
    objects = record["objects"][0][0]
    assert objects.shape == (1, len(img["objects"]))
    for obj, summary in zip(objects[0], img["objects"]):
        assert str(obj["class"][0]) == summary["category"]
        x1, y1, x2, y2 = obj["bbox"][0]
        assert [int(x1) - 1, int(y1) - 1, int(x2), int(y2)] == summary["bbox"]
        if summary["azimuth"] is None:
            assert obj["viewpoint"].size == 0 and obj["cad_index"].size == 0
        else:
            assert float(obj["viewpoint"]["azimuth"][0][0][0][0]) == pytest.approx(summary["azimuth"])
            assert int(obj["cad_index"][0][0]) == summary["cad_index"] + 1
    cad = scipy.io.loadmat(out / "CAD" / "car.mat")["car"]
    assert cad.shape == (1, CAD_COUNTS["car"])
    first = cad[0, 0]
    mesh = trimesh.load(out / "CAD" / "car" / "01.off", process=False)
    assert np.allclose(first["vertices"], mesh.vertices, atol=1e-7)
    assert np.array_equal(first["faces"].astype(int) - 1, mesh.faces)
    assert [str(n[0]) for n in first["pnames"][0]] == list(KEYPOINT_NAMES["car"])
    assert first["left_front_light"].shape == (1, 3) and first["left_front_light"][0, 1] < 0


def test_mat_files_are_the_bytes_savemat_writes(tmp_path: Path, monkeypatch) -> None:
    """The MAT encoder writes, for every annotation and CAD file of a generation, what
    scipy.io.savemat writes for the same variables (with the fixed header text)."""
    written = []
    real = writer.write_mat

    def spy(path: Path, variables: dict) -> None:
        written.append((path, variables))
        real(path, variables)

    monkeypatch.setattr(writer, "write_mat", spy)
    generate_dataset(TINY, CATS, 0, tmp_path / "a", workers=1)
    assert {p.parent.name for p, _ in written} >= {"CAD", "car_imagenet", "car_pascal"}
    assert any(isinstance(o["viewpoint"], np.ndarray)   # an unposed (other-class) object
               for _, v in written if "record" in v for o in v["record"]["objects"][0])
    for path, variables in written:
        buffer = io.BytesIO()
        scipy.io.savemat(buffer, variables, format="5", do_compression=False, oned_as="row")
        assert path.read_bytes() == writer.MAT_HEADER.ljust(116, b" ") + buffer.getvalue()[116:], path


@pytest.mark.parametrize("value", [3, True, np.zeros((1, 2), np.float32), np.zeros(2, bool), {}])
def test_mat_encoder_refuses_what_it_does_not_write(value: object) -> None:
    with pytest.raises(TypeError, match="SynthPascal"):
        mat5.encode({"x": value}, b"header")


def test_official_reader_reads_the_generation(tiny) -> None:
    out, stats = tiny
    table = load_instances(out, CATS)
    posed = [(img, o) for img in stats["images"] for o in img["objects"] if o["azimuth"] is not None]
    assert len(table) == len(posed)
    assert set(table.split) == {"train", "test"}
    assert (table.split == "test").sum() == sum(1 for img, _ in posed if img["split"] == "test")
    assert ((table.x2 > table.x1) & (table.y2 > table.y1)).all()
    assert table.x1.min() >= 0 and table.x2.max() <= TINY.width and table.y2.max() <= TINY.height


def test_models_beyond_pascal3d_counts_are_deformed_apart_and_the_first_ones_unchanged() -> None:
    """50 models per category must be 50 shapes: the extra models of a sub-type are stretched and
    tapered apart, so that no two of them voxelize alike (without it they shared their voxels)."""
    from shapepose.data.voxels import voxelize_mesh

    assert extra_deformation("tvmonitor", CAD_COUNTS["tvmonitor"] - 1) is None
    assert extra_deformation("tvmonitor", CAD_COUNTS["tvmonitor"]) is not None
    assert model_count("car", 3, models_per_category=50) == 50
    grids = np.stack([voxelize_mesh(build_model("tvmonitor", i).mesh(), 32).ravel() for i in range(10)])
    inter = (grids[:, None] & grids[None]).sum(-1)
    iou = inter / (grids[:, None] | grids[None]).sum(-1)
    np.fill_diagonal(iou, 0.0)
    assert iou.max() < 0.95


def test_cad_files_beyond_99_are_read_in_numeric_order(tmp_path: Path) -> None:
    from shapepose.data.meshes import numbered_off_files

    for i in range(1, 102):
        (tmp_path / f"{i:02d}.off").write_text("")
    names = [p.name for p in numbered_off_files(tmp_path)]
    assert names[98:] == ["99.off", "100.off", "101.off"] and len(names) == 101


_DIGEST_SCRIPT = """
import hashlib, sys
from pathlib import Path
import numpy as np
from shapepose.config import SynthConfig
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.data.pascal3d import load_instances
from shapepose.synth.generate import generate_dataset
out = Path(sys.argv[1])
cfg = SynthConfig(train_images=6, test_images=4, width=96, height=72, max_objects=3, cad_scale=1,
                  models_per_category=None, train_look="randomized", shifted_images=0)
generate_dataset(cfg, ["car", "chair", "aeroplane"], 0, out, workers=1)
h = hashlib.sha256()
for path in sorted(p for p in out.rglob("*") if p.is_file()):
    h.update(str(path.relative_to(out)).encode()); h.update(path.read_bytes())
table = load_instances(out, ["car", "chair", "aeroplane"])
h.update(np.ascontiguousarray(table[ROTATION_COLUMNS].to_numpy(np.float64)).tobytes())
print(h.hexdigest())
"""


def _has_avx2() -> bool:
    try:
        return " avx2 " in Path("/proc/cpuinfo").read_text() + " "
    except OSError:
        return False


def _other_machine() -> dict[str, str]:
    """The environment of another x86-64 CPU, as far as the libraries let one CPU stand in:
    OpenBLAS's Sandy Bridge kernels (AVX without FMA: they round a product otherwise than the FMA
    kernels of Haswell, Zen or SkylakeX, whichever this CPU has), NumPy's baseline elementwise loops
    instead of those it dispatches for this CPU (AVX2, AVX-512), and a 128-bit software rasteriser
    (Mesa's llvmpipe compiles its shaders for the host's vector width)."""
    from numpy._core import _multiarray_umath

    return {"OPENBLAS_CORETYPE": "Sandybridge", "LP_NATIVE_VECTOR_WIDTH": "128",
            "NPY_DISABLE_CPU_FEATURES": " ".join(_multiarray_umath.__cpu_dispatch__)}


@pytest.mark.skipif(not _has_avx2(), reason="needs an x86-64 CPU with AVX2 (OpenBLAS's Haswell kernels)")
def test_what_synthesize_and_prepare_write_does_not_depend_on_the_cpus_kernels(tmp_path: Path) -> None:
    """OpenBLAS picks its kernels by CPU (SkylakeX on an AVX-512 Intel, Haswell or Zen on an AMD
    Zen 3), NumPy its elementwise loops, llvmpipe its vector width, and each may round otherwise:
    the images, the annotations and the instance table must not depend on them. This CPU's own
    kernels against :func:`_other_machine`'s stand in for two machines. The check can fail: with
    ``geometry.rotations.matmul`` as a BLAS ``a @ b`` the two digests differ (checked on an AMD
    Zen 3, whose own kernels use FMA as the Intel Ice Lake's do)."""
    digests = set()
    for name, extra in (("own", {}), ("other", _other_machine())):
        env = {k: v for k, v in os.environ.items() if k not in _other_machine()} | extra
        run = subprocess.run([sys.executable, "-c", _DIGEST_SCRIPT, str(tmp_path / name)],
                             env=env, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr[-3000:]
        digests.add(run.stdout.strip().splitlines()[-1])
    assert len(digests) == 1
