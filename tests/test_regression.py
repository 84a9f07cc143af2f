"""Stage II pieces: crop resampling, translation targets, the network's heads and its decoding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch

from shapepose.config import LossWeights
from shapepose.data.augment import cut_crops, jitter_boxes, object_boxes, translation_targets
from shapepose.data.targets import Targets
from shapepose.decoding import Decoder, decode
from shapepose.geometry.bins import RotationCodec, TranslationCodec
from shapepose.geometry.camera import translation_to_camera
from shapepose.geometry.rotations import matrix_to_sixd, random_rotations
from shapepose.geometry.so3_grid import rotation_bins
from shapepose.losses import rotation_bin_loss
from shapepose.models.regression import FEATURE_DIMS, RegressionNet, RegressorSpec, build_backbone
from shapepose.train.regressor import ShapeRanking, total_loss


def _table() -> pd.DataFrame:
    return pd.DataFrame({"x1": [10.0, 40.0], "y1": [20.0, 5.0], "x2": [50.0, 100.0], "y2": [40.0, 95.0],
                         "px": [31.0, 70.0], "py": [29.0, 52.0], "distance": [5.0, 8.0],
                         "focal": [1.0, 1.0], "viewport": [3000.0, 3000.0]})


def _ramp(size: int) -> torch.Tensor:
    """A linear ramp image (bilinear resampling reproduces linear functions exactly)."""
    u = np.arange(size, dtype=np.float64)
    img = np.stack(np.broadcast_arrays(u[None, :] * 4, u[:, None] * 3, np.full((size, size), 100.0)), -1)
    return torch.from_numpy(img.astype(np.uint8))[None]


def test_cutting_the_cached_box_itself_gives_the_cached_crop_back() -> None:
    cache = _ramp(32)
    cache_boxes = np.array([[50.0, 60.0, 80.0]])
    out = cut_crops(cache, cache_boxes, cache_boxes, 32)
    expected = cache.permute(0, 3, 1, 2).float() / 255
    assert torch.allclose(out[..., 1:-1, 1:-1], expected[..., 1:-1, 1:-1], atol=1e-5)


def test_cutting_the_centre_half_is_a_2x_zoom() -> None:
    cache = _ramp(32)
    cache_boxes = np.array([[15.5, 15.5, 32.0]])      # cache pixel i <-> image pixel i
    out = cut_crops(cache, cache_boxes, np.array([[15.5, 15.5, 16.0]]), 32)
    # the box covers image x in [7.5, 23.5); output pixel j covers [7.5 + j/2, 8 + j/2)
    centres = 7.75 + np.arange(32) / 2
    expected_red = centres * 4 / 255
    assert np.allclose(out[0, 0, 5, 1:-1].numpy(), expected_red[1:-1], atol=1e-4)


def test_translation_targets_invert_to_the_camera() -> None:
    df = _table()
    boxes = jitter_boxes(df, object_boxes(df), 0.05, np.random.default_rng(1))
    t = translation_targets(df, boxes)
    side = boxes[:, 2]
    px, py, d = translation_to_camera(t, boxes[:, 0] - side / 2, boxes[:, 1] - side / 2, side, side,
                                      np.full(2, 3000.0))
    assert np.allclose(px, df["px"], atol=1e-3) and np.allclose(py, df["py"], atol=1e-3)
    assert np.allclose(d, df["distance"], rtol=1e-5)


def test_jitter_stays_within_five_percent() -> None:
    df = _table()
    base = object_boxes(df)
    jit = jitter_boxes(df, base, 0.05, np.random.default_rng(2))
    w = (df["x2"] - df["x1"]).to_numpy()
    assert np.all(np.abs(jit[:, 0] - base[:, 0]) <= 0.05 * w + 1e-9)
    assert np.all(np.abs(jit[:, 2] / base[:, 2] - 1) <= 0.05 + 1e-9)


@pytest.mark.parametrize("embedding", ["none", "entangled", "disentangled"])
def test_output_shapes(embedding: str) -> None:
    spec = RegressorSpec("resnet10", embedding, n_shapes=7, n_bins=8, n_translation_bins=27, dim=64)
    out = RegressionNet(spec)(torch.randn(3, 3, 32, 32))
    assert out["embedding"].shape == (3, 64)
    assert out["shape_logits"].shape == (3, 7)
    assert out["bin_logits"].shape == (3, 8) and out["sixd"].shape == (3, 8, 6)
    assert out["t_logits"].shape == (3, 27) and out["t_residual"].shape == (3, 27, 3)


@pytest.mark.parametrize("name", ["resnet10s", "resnet10s4", "resnet8s4"])
def test_backbones_give_their_feature_at_the_profiles_input_sizes(name: str) -> None:
    net = build_backbone(name).eval()
    for size in (32, 64):
        assert net(torch.randn(2, 3, size, size)).shape == (2, FEATURE_DIMS[name])


def test_the_stride4_stem_sees_the_first_stage_at_a_quarter_size() -> None:
    """``resnet10s4`` feeds its first stage the stock stem's 1/4-size maps from one convolution,
    and ``resnet8s4`` ends at the third stage: 4x4 maps at 64 px."""
    stock, fast, short = (build_backbone(n) for n in ("resnet10s", "resnet10s4", "resnet8s4"))
    x = torch.randn(1, 3, 64, 64)
    stem_out = fast.conv1(x)
    assert stem_out.shape == stock.maxpool(stock.relu(stock.bn1(stock.conv1(x)))).shape == (1, 64, 16, 16)
    assert isinstance(fast.maxpool, torch.nn.Identity)
    maps = short.layer3(short.layer2(short.layer1(short.relu(short.bn1(short.conv1(x))))))
    assert maps.shape == (1, 256, 4, 4) and isinstance(short.layer4, torch.nn.Identity)
    assert sum(p.numel() for p in short.parameters()) < sum(p.numel() for p in fast.parameters())


def test_a_saved_backbone_loads_back_into_its_own_kind_only(tmp_path) -> None:
    net = build_backbone("resnet8s4")
    path = tmp_path / "backbone.pt"
    torch.save(net.state_dict(), path)
    again = build_backbone("resnet8s4", path)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), again.state_dict().values()))
    with pytest.raises(ValueError, match="not a resnet10s4 state_dict"):
        build_backbone("resnet10s4", path)


def test_disentangled_heads_read_only_their_half() -> None:
    spec = RegressorSpec("resnet10", "disentangled", n_shapes=5, n_bins=8, n_translation_bins=8, dim=16)
    net = RegressionNet(spec)
    emb = torch.randn(2, 16, requires_grad=True)
    net.shape_head(net.shape_vector(emb)).sum().backward()
    assert torch.all(emb.grad[:, 8:] == 0) and torch.any(emb.grad[:, :8] != 0)
    emb.grad = None
    net.bin_head(net.pose_vector(emb)).sum().backward()
    assert torch.all(emb.grad[:, :8] == 0)


def test_decoding_perfect_outputs_recovers_pose_and_shape() -> None:
    R = torch.from_numpy(random_rotations(4, np.random.default_rng(3))).float()
    codec = RotationCodec(rotation_bins(32))
    labels, deltas = codec.encode(R)
    tcodec = TranslationCodec([0.0, 0.0, 0.5], [1.0, 1.0, 3.0], 3)
    t = torch.tensor([[0.5, 0.4, 1.2], [0.1, 0.9, 2.9], [0.7, 0.2, 0.6], [0.33, 0.66, 2.0]])
    idx, res = tcodec.encode(t)
    db = torch.randn(6, 16)
    shapes = torch.tensor([0, 5, 2, 3])
    emb = torch.cat([db[shapes, :8], torch.randn(4, 8)], dim=1)
    out = {
        "bin_logits": (labels * 20 - 10), "sixd": matrix_to_sixd(deltas),
        "t_logits": torch.nn.functional.one_hot(idx, tcodec.n).float() * 10,
        "t_residual": res[:, None, :].expand(-1, tcodec.n, -1),
        "shape_logits": torch.randn(4, 6), "embedding": emb,
    }
    pred = decode(out, Decoder(codec, tcodec, db, (0, 8)))
    assert torch.allclose(pred["rotation"], R, atol=1e-4)
    assert torch.allclose(pred["translation"], t, atol=1e-5)
    assert torch.equal(pred["shape"], shapes)


def test_a_network_without_classifier_retrieves_by_the_nearest_embedding_only() -> None:
    spec = RegressorSpec("resnet10", "disentangled", n_shapes=6, n_bins=8, n_translation_bins=27,
                         dim=16, classifier=False)
    net = RegressionNet(spec).eval()
    out = net(torch.randn(2, 3, 32, 32))
    assert "shape_logits" not in out and net.shape_head is None
    db = torch.randn(6, 16)
    out["embedding"] = torch.cat([db[[4, 1], :8], torch.randn(2, 8)], dim=1)
    codec, tcodec = RotationCodec(rotation_bins(8)), TranslationCodec([0.0] * 3, [1.0] * 3, 3)
    pred = decode(out, Decoder(codec, tcodec, db, (0, 8), index="flat"))
    assert "classifier_top" not in pred and pred["shape"].tolist() == [4, 1]
    with pytest.raises(ValueError, match="nothing to retrieve"):
        decode(out, Decoder(codec, tcodec, None, (0, 16)))


def test_triplet_margin_is_relative_to_the_database_spacing() -> None:
    db = np.array([[0.0, 0.0, 9.0], [2.0, 0.0, 9.0], [0.0, 4.0, 9.0]], np.float32)
    targets = Targets("disentangled", np.zeros((1, 3), np.float32), db, (0, 2))
    ranking = ShapeRanking.from_targets(targets, 0.5, torch.device("cpu"))
    # nearest-neighbour distances of the retrieval slice (first two entries): 2, 2, 4 -> median 2
    assert ranking.margin == pytest.approx(1.0) and ranking.database.shape == (3, 2)
    assert ranking.part == slice(0, 2)


def test_loss_weights_scale_their_own_terms() -> None:
    terms = {"embed": torch.tensor(2.0), "cls": torch.tensor(3.0), "bin_r": torch.tensor(0.5),
             "delta_r": torch.tensor(0.25), "bin_t": torch.tensor(1.0), "delta_t": torch.tensor(0.125)}
    ones = LossWeights(1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    assert float(total_loss(terms, ones)) == pytest.approx(6.875)
    assert float(total_loss(terms, dataclasses.replace(ones, embed=10.0))) == pytest.approx(24.875)
    assert float(total_loss(terms, dataclasses.replace(ones, bin_r=32.0, bin_t=0.0))) == pytest.approx(21.375)


def test_bin_loss_sum_is_n_times_the_mean() -> None:
    logits, labels = torch.randn(5, 32), (torch.rand(5, 32) > 0.8).float()
    mean, total = rotation_bin_loss(logits, labels, "mean"), rotation_bin_loss(logits, labels, "sum")
    assert float(total) == pytest.approx(32 * float(mean), rel=1e-6)
    with pytest.raises(ValueError, match="reduction"):
        rotation_bin_loss(logits, labels, "max")


def test_batched_blur_equals_torchvisions_gaussian_blur_per_image() -> None:
    from torchvision.transforms.functional import gaussian_blur

    from shapepose.data.augment import blur
    images = torch.rand(6, 3, 20, 20, generator=torch.Generator().manual_seed(0))
    sigmas = np.array([0.0, 0.7, 0.0, 1.5, 1.1, 0.0])
    out = blur(images, sigmas)
    for i, sigma in enumerate(sigmas):
        expected = gaussian_blur(images[i], kernel_size=5, sigma=float(sigma)) if sigma else images[i]
        assert torch.allclose(out[i], expected, atol=1e-6)
    assert torch.equal(blur(images, np.zeros(6)), images)
