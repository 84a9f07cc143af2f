"""Stage II regression network: a torchvision ResNet mapping an object crop to the embedding space.

The backbone's pooled feature is mapped linearly to a predicted embedding (``dim``, the size of the
Stage I embedding). As in Stage I, the shape classifier and the rotation bin-and-delta head read the
predicted embedding: for ``disentangled`` the shape head reads the first half and the pose head the
second; otherwise (``entangled``, ``none``) both read all of it. The variants therefore share one
architecture and differ only in their embedding target (L1 loss) or its absence (``none``). A
network trained with the triplet shape loss has no shape classifier (``classifier = False``): it
retrieves by the nearest embedding only.
Translation is not part of the embedding (paper §3.1): its bin-and-delta head reads the feature.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn
from torchvision.models import resnet
from torchvision.models.resnet import BasicBlock

from shapepose.models.window_conv import use_window_weight_grad

FEATURE_DIMS = {"resnet8s4": 256, "resnet10": 512, "resnet10s": 256, "resnet10s4": 256,
                "resnet18": 512, "resnet34": 512, "resnet50": 2048}


@dataclass
class RegressorSpec:
    """Everything needed to rebuild a regression network (stored in its checkpoint)."""

    backbone: str
    embedding: str          # none | entangled | disentangled
    n_shapes: int
    n_bins: int
    n_translation_bins: int
    dim: int = 1024
    classifier: bool = True  # the shape classifier head (cross-entropy); False with a triplet loss

    def to_dict(self) -> dict:
        return asdict(self)


def _slim_last_stage(net: resnet.ResNet) -> None:
    """Make the last stage 256 channels wide instead of 512 (He et al.'s initialisation).

    At 64 px the last stage works on 2x2 maps, where a 512-channel 3x3 convolution runs several
    times slower on CPU than its FLOPs predict; at 256 channels the network trains about 1.7x
    faster (benchmarks/bench_backbones.py)."""
    width = 256
    net.layer4 = nn.Sequential(BasicBlock(256, width, stride=2, downsample=nn.Sequential(
        resnet.conv1x1(256, width, stride=2), nn.BatchNorm2d(width))))
    for module in net.layer4.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(module, nn.BatchNorm2d):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)


def _stride4_stem(net: resnet.ResNet) -> None:
    """Replace the 7x7 stride-2 convolution and the 3x3 stride-2 max-pool by one 7x7 convolution of
    stride 4 (He et al.'s initialisation): the first stage sees the same 1/4-size maps.

    At 64 px the stock stem's BatchNorm, ReLU and max-pool run on 32x32 maps of 64 channels:
    memory-bound element-wise work. Without it a bf16 training step of ResNet-10s runs about 1.3x
    as fast on this CPU (``python benchmarks/bench_backbones.py``: resnet10s4 against resnet10s)."""
    net.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=4, padding=3, bias=False)
    nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
    net.maxpool = nn.Identity()


def build_backbone(name: str, pretrained_weights: str | Path | None = None) -> nn.Module:
    """A torchvision ResNet without its classifier; ``resnet10`` is BasicBlock [1, 1, 1, 1],
    ``resnet10s`` the same with a 256-channel last stage (:func:`_slim_last_stage`),
    ``resnet10s4`` ``resnet10s`` with a stride-4 stem (:func:`_stride4_stem`), and ``resnet8s4``
    ``resnet10s4`` without its last stage (the 256-channel feature of the third stage, on 4x4 maps
    at 64 px).

    ``pretrained_weights`` is a local torchvision ``state_dict`` file (e.g. ImageNet weights); its
    ``fc`` entries are ignored. Its convolutions train on CPU with the matrix-product weight
    gradient on small maps (:mod:`shapepose.models.window_conv`).
    """
    if name in ("resnet10", "resnet10s", "resnet10s4", "resnet8s4"):
        net = resnet.ResNet(BasicBlock, [1, 1, 1, 1])
        if name in ("resnet10s", "resnet10s4"):
            _slim_last_stage(net)
        if name in ("resnet10s4", "resnet8s4"):
            _stride4_stem(net)
        if name == "resnet8s4":
            net.layer4 = nn.Identity()
    elif name in ("resnet18", "resnet34", "resnet50"):
        net = getattr(resnet, name)(weights=None)
    else:
        raise ValueError(f"unknown backbone {name!r}: expected one of {sorted(FEATURE_DIMS)}")
    if pretrained_weights is not None:
        state = torch.load(pretrained_weights, map_location="cpu", weights_only=True)
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        missing, unexpected = net.load_state_dict(state, strict=False)
        if unexpected or [k for k in missing if not k.startswith("fc.")]:
            raise ValueError(f"{pretrained_weights}: not a {name} state_dict "
                             f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    net.fc = nn.Identity()
    return use_window_weight_grad(net)


class RegressionNet(nn.Module):
    """ResNet -> predicted embedding -> shape / rotation heads; feature -> translation head."""

    def __init__(self, spec: RegressorSpec, pretrained_weights: str | Path | None = None) -> None:
        super().__init__()
        self.spec = spec
        feat = FEATURE_DIMS[spec.backbone]
        self.backbone = build_backbone(spec.backbone, pretrained_weights)
        self.to_embedding = nn.Linear(feat, spec.dim)
        half = spec.dim // 2 if spec.embedding == "disentangled" else spec.dim
        self.shape_head = nn.Linear(half, spec.n_shapes) if spec.classifier else None
        self.bin_head = nn.Linear(half, spec.n_bins)
        self.delta_head = nn.Linear(half, spec.n_bins * 6)
        self.t_bin_head = nn.Linear(feat, spec.n_translation_bins)
        self.t_delta_head = nn.Linear(feat, spec.n_translation_bins * 3)

    def shape_vector(self, emb: torch.Tensor) -> torch.Tensor:
        """The part of the embedding that encodes shape (all of it unless disentangled)."""
        return emb[:, : self.spec.dim // 2] if self.spec.embedding == "disentangled" else emb

    def pose_vector(self, emb: torch.Tensor) -> torch.Tensor:
        """The part of the embedding that encodes pose (all of it unless disentangled)."""
        return emb[:, self.spec.dim // 2:] if self.spec.embedding == "disentangled" else emb

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        feature = self.backbone(images)
        emb = self.to_embedding(feature)
        pose = self.pose_vector(emb)
        b = images.shape[0]
        out = {
            "embedding": emb,
            "bin_logits": self.bin_head(pose),
            "sixd": self.delta_head(pose).view(b, self.spec.n_bins, 6),
            "t_logits": self.t_bin_head(feature),
            "t_residual": self.t_delta_head(feature).view(b, self.spec.n_translation_bins, 3),
        }
        if self.shape_head is not None:
            out["shape_logits"] = self.shape_head(self.shape_vector(emb))
        return out
