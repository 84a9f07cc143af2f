"""The Stage I embedding network, its training stage and the target-embedding stage."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import trimesh
import yaml

from fixtures_training import write_params, write_stage_i_inputs
from shapepose.compose import compose_params
from shapepose.data.meshes import CadModel, write_cad_models
from shapepose.data.instances import ROTATION_COLUMNS
from shapepose.geometry.rotations import random_rotations
from shapepose.geometry.so3_grid import rotation_bins, write_bins
import torch.nn.functional as F

from shapepose.models.embedding import (EmbeddingNet, ExactMaxPool3d, SpaceToDepthConv3d,
                                         space_to_depth_conv3d)
from shapepose.train.embedding import epoch_samples

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("embedding,head_in", [("disentangled", 32), ("entangled", 64)])
def test_output_shapes_and_split(embedding: str, head_in: int) -> None:
    torch.manual_seed(0)
    net = EmbeddingNet(embedding, n_shapes=5, n_bins=8, dim=64).eval()
    vol = (torch.rand(3, 1, 32, 32, 32) > 0.8).float()
    out = net(vol)
    assert out["embedding"].shape == (3, 64)
    assert out["shape_logits"].shape == (3, 5)
    assert out["bin_logits"].shape == (3, 8) and out["sixd"].shape == (3, 8, 6)
    emb = out["embedding"]
    assert net.shape_vector(emb).shape == (3, head_in) and net.pose_vector(emb).shape == (3, head_in)
    assert torch.equal(net.embed(vol), emb)
    if embedding == "disentangled":
        assert torch.equal(torch.cat([net.shape_vector(emb), net.pose_vector(emb)], 1), emb)
        # the shape head reads only the shape half, the pose head only the pose half
        changed = emb.clone()
        changed[:, 32:] += 1.0
        assert torch.equal(net.shape_head(net.shape_vector(changed)), out["shape_logits"])
        assert not torch.equal(net.bin_head(net.pose_vector(changed)), out["bin_logits"])
    else:
        assert torch.equal(net.shape_vector(emb), emb) and torch.equal(net.pose_vector(emb), emb)


def test_without_classifier_the_network_has_no_shape_logits() -> None:
    net = EmbeddingNet("disentangled", n_shapes=5, n_bins=8, dim=64, classifier=False).eval()
    out = net((torch.rand(2, 1, 32, 32, 32) > 0.8).float())
    assert "shape_logits" not in out and net.shape_head is None
    assert EmbeddingNet(**net.constructor_args()).shape_head is None


@pytest.mark.parametrize("pose_hidden", [0, 16])
def test_the_pose_head_is_linear_in_the_pose_vector_only_without_a_hidden_layer(pose_hidden: int) -> None:
    torch.manual_seed(0)
    net = EmbeddingNet("disentangled", n_shapes=5, n_bins=8, dim=64, pose_hidden=pose_hidden).eval()
    head = lambda pose: net.bin_head(net.pose_features(pose))  # noqa: E731
    a, b, zero = torch.randn(4, 32), torch.randn(4, 32), torch.zeros(4, 32)
    affine = torch.allclose(head(a) + head(b) - head(zero), head(a + b), atol=1e-5)
    assert affine == (pose_hidden == 0)
    vol = (torch.rand(2, 1, 32, 32, 32) > 0.8).float()
    rebuilt = EmbeddingNet(**net.constructor_args())
    rebuilt.load_state_dict(net.state_dict())
    assert torch.equal(rebuilt.eval()(vol)["bin_logits"], net(vol)["bin_logits"])
    with pytest.raises(ValueError, match="pose_hidden"):
        EmbeddingNet("disentangled", n_shapes=5, n_bins=8, dim=64, pose_hidden=-1)


def test_triplet_epochs_hold_pairs_of_one_model_under_two_rotations() -> None:
    ids, R, _ = epoch_samples(n_shapes=7, count=64, seed=0, epoch=3, pairs=True)
    assert torch.equal(ids[0::2], ids[1::2])
    assert not torch.allclose(R[0::2], R[1::2])
    assert sorted(ids[0::2][:7].tolist()) == list(range(7))       # still balanced over models
    plain, _, _ = epoch_samples(n_shapes=7, count=64, seed=0, epoch=3)
    assert not torch.equal(plain[0::2], plain[1::2])


def test_the_bf16_max_pool_trains_to_the_same_bits_as_autocasts_fp32_one() -> None:
    """ExactMaxPool3d skips autocast's fp32 copy: the maximum and the scatter of its gradient are
    exact in bf16, so three training steps give bit-identical weights."""
    x = (torch.rand(8, 1, 32, 32, 32, generator=torch.Generator().manual_seed(0)) > 0.8).float()
    weights = []
    for pool in (ExactMaxPool3d(2), torch.nn.MaxPool3d(2)):
        torch.manual_seed(0)
        net = EmbeddingNet("disentangled", 5, 8, dim=32, dropout=False, pose_hidden=16)
        assert isinstance(net.trunk[5], ExactMaxPool3d)
        net.trunk[5] = pool
        opt = torch.optim.AdamW(net.parameters(), 1e-3)
        for _ in range(3):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                out = net(x)
            loss = out["embedding"].float().square().mean() + out["bin_logits"].float().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        weights.append([p.detach().clone() for p in net.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*weights))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pooled = ExactMaxPool3d(2)(torch.randn(2, 3, 4, 4, 4).bfloat16())
    assert pooled.dtype == torch.bfloat16


@pytest.mark.parametrize("kernel,stride,size", [(5, 2, (12, 8, 10)), (3, 2, (8, 8, 8)),
                                                 (4, 2, (10, 12, 8)), (5, 3, (9, 12, 15))])
def test_space_to_depth_is_the_strided_convolution(kernel: int, stride: int,
                                                   size: tuple[int, int, int]) -> None:
    """In fp64 the rearranged stride-1 convolution gives the strided one's output and gradients
    (the same products, summed in another order)."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 2, *size, dtype=torch.float64, generator=g, requires_grad=True)
    w = torch.randn(3, 2, kernel, kernel, kernel, dtype=torch.float64, generator=g, requires_grad=True)
    b = torch.randn(3, dtype=torch.float64, generator=g, requires_grad=True)
    grad = None
    results = []
    for conv in (lambda: F.conv3d(x, w, b, stride=stride), lambda: space_to_depth_conv3d(x, w, b, stride)):
        out = conv()
        grad = torch.randn(out.shape, dtype=torch.float64, generator=g) if grad is None else grad
        results.append([out, *torch.autograd.grad(out, (x, w, b), grad)])
    for ours, reference in zip(results[1], results[0]):
        assert ours.shape == reference.shape
        torch.testing.assert_close(ours, reference, rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="multiples of stride 2"):
        space_to_depth_conv3d(torch.zeros(1, 1, 9, 8, 8), torch.zeros(1, 1, 3, 3, 3), None, 2)


def test_the_first_layer_rearranges_in_bf16_on_cpu_only() -> None:
    """Stage I's conv1 is a plain nn.Conv3d in fp32 (bit-equal output, same state_dict keys) and
    takes the space-to-depth path under bf16 autocast, equal to the stock kernel up to bf16."""
    torch.manual_seed(0)
    ours = SpaceToDepthConv3d(1, 32, kernel_size=5, stride=2)
    stock = torch.nn.Conv3d(1, 32, kernel_size=5, stride=2)
    stock.load_state_dict(ours.state_dict())
    assert isinstance(EmbeddingNet("disentangled", 5, 8).trunk[0], SpaceToDepthConv3d)
    x = (torch.rand(4, 1, 32, 32, 32) > 0.8).float()
    assert not ours._rearranges(x) and torch.equal(ours(x), stock(x))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert ours._rearranges(x)
        fast, reference = ours(x), stock(x)
    assert fast.dtype == reference.dtype == torch.bfloat16 and fast.shape == (4, 32, 14, 14, 14)
    torch.testing.assert_close(fast.float(), stock(x), rtol=2e-2, atol=2e-2)
    torch.testing.assert_close(fast.float(), reference.float(), rtol=2e-2, atol=2e-2)
    fast.float().square().sum().backward()
    assert ours.weight.grad is not None and ours.weight.grad.dtype == torch.float32
    assert not SpaceToDepthConv3d(1, 32, kernel_size=5, stride=2, padding=1)._rearranges(x.bfloat16())


def test_trunk_is_voxnet_sized() -> None:
    net = EmbeddingNet("disentangled", n_shapes=79, n_bins=32)
    convs = [m for m in net.trunk if isinstance(m, torch.nn.Conv3d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (1, 32, (5, 5, 5), (2, 2, 2)), (32, 32, (3, 3, 3), (1, 1, 1))]
    linear = [m for m in net.trunk if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(6912, 1024)]
    with pytest.raises(ValueError, match="32,32,32"):
        net.embed(torch.zeros(1, 1, 16, 16, 16))


def _run_stage(script: str, *args: str) -> None:
    argv = sys.argv
    sys.argv = [script, *args]
    try:
        runpy.run_path(str(ROOT / "stages" / script), run_name="__main__")
    finally:
        sys.argv = argv


def _tiny_project(root: Path) -> None:
    """params.yaml (smoke profile shrunk further), a 4-model CAD store, bins and instances."""
    params = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    params["embedding"].update(dim=64, bins=8, epochs=2, samples_per_epoch=96, batch_size=32,
                               eval_samples=40)
    params["device"].update(workers=1, nproc=1)
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    meshes = [trimesh.creation.box((0.8, 0.4, 0.3)), trimesh.creation.cylinder(0.2, 0.9),
              trimesh.util.concatenate([trimesh.creation.box((0.9, 0.2, 0.2)),
                                        trimesh.creation.box((0.2, 0.2, 0.7))]),
              trimesh.creation.icosphere(2, radius=0.4).apply_translation((0.2, 0, 0))]
    models = [CadModel(k, "car", k, m) for k, m in enumerate(meshes)]
    write_cad_models(models, root / "data/prepared/cad")
    write_bins(root / "data/bins", rotation_bins(8, "hopf"))
    R = random_rotations(10, np.random.default_rng(5))
    table = pd.DataFrame({"shape_id": np.arange(10) % 4})
    for k, col in enumerate(ROTATION_COLUMNS):
        table[col] = R.reshape(10, 9)[:, k]
    table.to_parquet(root / "data/prepared/instances.parquet")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny project, voxelized and trained twice from scratch in two copies."""
    runs = {}
    mp = pytest.MonkeyPatch()
    try:
        for name in ("a", "b"):
            root = tmp_path_factory.mktemp(f"project_{name}")
            _tiny_project(root)
            mp.chdir(root)
            mp.setenv("SHAPEPOSE_DEVICE", "cpu")
            _run_stage("voxelize.py")
            _run_stage("train_embedding.py", "disentangled")
            runs[name] = root
        _run_stage("train_embedding.py", "entangled")
        for embedding in ("disentangled", "entangled"):
            _run_stage("embed_targets.py", embedding)
    finally:
        mp.undo()
    return runs


def test_voxelize_stage_outputs(trained: dict[str, Path]) -> None:
    root = trained["b"]
    vox = np.load(root / "data/voxels/voxels.npy")
    assert vox.shape == (4, 32, 32, 32) and vox.dtype == bool
    index = json.loads((root / "data/voxels/models.json").read_text())
    assert [m["shape_id"] for m in index] == [0, 1, 2, 3]
    from shapepose.data.voxels import read_binvox
    np.testing.assert_array_equal(read_binvox(root / "data/voxels/binvox/002.binvox"), vox[2])
    assert (root / "reports/figures/voxels.png").stat().st_size > 1000


def test_training_stage_outputs_and_determinism(trained: dict[str, Path]) -> None:
    a = json.loads((trained["a"] / "metrics/embedding/disentangled.json").read_text())
    b = json.loads((trained["b"] / "metrics/embedding/disentangled.json").read_text())
    assert a == b  # same seed, same metrics
    for key in ("shape_acc_rotated", "shape_retrieval_rotated_top1", "pose_med_err_deg",
                "pose_acc_pi6", "pose_vector_cross_model_med_err_deg"):
        assert key in a
    assert 0 <= a["shape_acc_rotated"] <= 1 and 0 <= a["pose_med_err_deg"] <= 180
    root = trained["b"]
    for embedding in ("disentangled", "entangled"):
        state = torch.load(root / f"models/embedding/{embedding}/model.pt", weights_only=True)
        assert state["extra"]["constructor"] == {"embedding": embedding, "n_shapes": 4, "n_bins": 8,
                                                 "dim": 64, "dropout": False, "classifier": True,
                                                 "pose_hidden": 512}
        assert not (root / f"checkpoints/train_embedding/{embedding}.pt").exists()  # removed
        assert (root / f"reports/figures/pose_independence_{embedding}.png").is_file()
        assert (root / f"metrics/train/embedding/{embedding}/metrics.json").is_file()
    wa = torch.load(trained["a"] / "models/embedding/disentangled/model.pt", weights_only=True)
    wb = torch.load(root / "models/embedding/disentangled/model.pt", weights_only=True)
    assert all(torch.equal(wa["model"][k], wb["model"][k]) for k in wa["model"])


def test_two_projects_write_the_same_bytes(trained: dict[str, Path]) -> None:
    """voxelize and train_embedding in two folders: byte-identical products (what dvc.lock hashes)."""
    def files(root: Path) -> dict[str, bytes]:
        paths = [*sorted((root / "data/voxels").rglob("*")),
                 *sorted((root / "models/embedding/disentangled").rglob("*")),
                 *sorted((root / "metrics/train/embedding/disentangled").rglob("*")),
                 root / "metrics/embedding/disentangled.json",
                 root / "reports/figures/pose_independence_disentangled.png",
                 root / "reports/figures/voxels.png"]
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in paths if p.is_file()}

    a, b = files(trained["a"]), files(trained["b"])
    assert "models/embedding/disentangled/model.pt" in a and "data/voxels/samples.npz" in a
    assert sorted(a) == sorted(b)
    assert [path for path in a if a[path] != b[path]] == []


def test_targets_are_the_rotated_ground_truth_embeddings(trained: dict[str, Path]) -> None:
    from shapepose.data.voxels import VolumeRotator
    from shapepose.train.embedding import DATABASE_STREAM, load_embedding_net

    root = trained["b"]
    table = pd.read_parquet(root / "data/prepared/instances.parquet")
    for embedding, half in (("disentangled", 32), ("entangled", 64)):
        out = root / "data/targets" / embedding
        targets, db = np.load(out / "targets.npy"), np.load(out / "shape_db.npy")
        meta = json.loads((out / "meta.json").read_text())
        assert targets.shape == (10, 64) and targets.dtype == np.float32 and db.shape == (4, 64)
        assert meta["embedding"] == embedding and meta["dim"] == 64 and meta["retrieval_slice"] == [0, half]
        net = load_embedding_net(root / f"models/embedding/{embedding}/model.pt", torch.device("cpu"))
        rotator = VolumeRotator.load(root / "data/voxels/samples.npz")
        row = 7
        R = torch.tensor(table[ROTATION_COLUMNS].to_numpy(np.float32)[row].reshape(1, 3, 3),
                            dtype=torch.float32)
        params = yaml.safe_load((root / "params.yaml").read_text())
        k = params["embedding"]["database_rotations"]
        poses = torch.as_tensor(random_rotations(k, np.random.default_rng([params["seed"], DATABASE_STREAM])),
                                dtype=torch.float32) if k else torch.eye(3)[None]
        with torch.no_grad():
            expected = net.embed(rotator(torch.tensor([table["shape_id"][row]]), R))
            model_1 = net.embed(rotator(torch.ones(len(poses), dtype=torch.long), poses)).mean(dim=0)
        np.testing.assert_allclose(targets[row], expected[0].numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(db[1], model_1.numpy(), rtol=1e-4, atol=1e-5)


def test_bad_embedding_exits_with_a_message(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        _run_stage("train_embedding.py", "sideways")
    assert exc.value.code == 2 and "disentangled" in capsys.readouterr().err


def test_held_out_evaluation_runs_every_eval_every_epochs_and_after_the_last(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """epochs 3, eval_every 2: the DVCLive log has train/ keys at every epoch (steps 0, 1, 2) and
    val/ keys at epochs 2 and 3 only (steps 1, 2); the stage's metrics are the last epoch's."""
    write_params(tmp_path, 3, {"embedding": {"eval_every": 2}})
    write_stage_i_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SHAPEPOSE_DEVICE", "cpu")
    _run_stage("train_embedding.py", "disentangled")
    plots = tmp_path / "metrics/train/embedding/disentangled/plots/metrics"

    def steps(key: str) -> list[int]:
        return pd.read_csv(plots / f"{key}.tsv", sep="\t")["step"].tolist()

    assert steps("train/loss") == [0, 1, 2]
    assert steps("val/pose_med_err_deg") == [1, 2]
    last = pd.read_csv(plots / "val/pose_med_err_deg.tsv", sep="\t")["pose_med_err_deg"].iloc[-1]
    metrics = json.loads((tmp_path / "metrics/embedding/disentangled.json").read_text())
    assert metrics["pose_med_err_deg"] == pytest.approx(last)
