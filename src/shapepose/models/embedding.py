"""Stage I embedding network (paper §3.1): a VoxNet-style 3D CNN from a 32³ occupancy grid to a
shape/pose embedding, with a shape classifier and a bin-and-delta pose head.

The pose head is linear in the pose vector (``pose_hidden = 0``), or reads it through one hidden
layer (``pose_hidden`` units, LeakyReLU): the embedding itself is linear in the pooled convolution
features, so without the hidden layer the bin logits are one linear map of those features.

``disentangled``: the embedding splits into a shape half (read only by the shape classifier) and a
pose half (read only by the pose head). ``entangled``: both heads read the whole embedding. Without
the classifier (``classifier=False``, trained with a triplet loss on the shape vector instead) the
network has no shape logits: shapes are told apart by the distance between shape vectors alone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from shapepose.config import EMBEDDING_KINDS

INPUT_SIZE = 32
TRUNK_FEATURES = 32 * 6 * 6 * 6  # after conv5/2 (14³), conv3 (12³) and max-pool 2 (6³)


class ExactMaxPool3d(nn.MaxPool3d):
    """Max-pooling in the dtype of its input. CPU autocast runs ``max_pool3d`` in fp32, which
    copies the bf16 maps to fp32 and the gradient back, 5 to 8% of a bf16 training step
    (``python benchmarks/bench_voxel_rotation.py``), for the same values: a maximum, and the
    scatter of its gradient, are exact in any precision."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return super().forward(x)


def space_to_depth_conv3d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                          stride: int) -> torch.Tensor:
    """``conv3d(x, weight, bias, stride)`` (no padding) as a stride-1 convolution: each stride³
    block of voxels becomes stride³ channels, and the kernel, zero-padded to a multiple of the
    stride, a kernel over them. The same products, summed in another order. Every spatial size of
    ``x`` must be a multiple of ``stride``."""
    b, c, *size = x.shape
    if any(n % stride for n in size):
        raise ValueError(f"space-to-depth: input sizes {size} are not multiples of stride {stride}")
    cells = [n // stride for n in size]
    blocks = x.reshape(b, c, cells[0], stride, cells[1], stride, cells[2], stride)
    blocks = blocks.permute(0, 1, 3, 5, 7, 2, 4, 6).reshape(b, c * stride ** 3, *cells)
    kernel = weight.shape[2:]
    taps = [-(-k // stride) for k in kernel]
    padded = F.pad(weight, [p for k, t in zip(kernel[::-1], taps[::-1]) for p in (0, t * stride - k)])
    out = weight.shape[0]
    padded = padded.reshape(out, c, taps[0], stride, taps[1], stride, taps[2], stride)
    padded = padded.permute(0, 1, 3, 5, 7, 2, 4, 6).reshape(out, c * stride ** 3, *taps)
    return F.conv3d(blocks.contiguous(memory_format=torch.channels_last_3d), padded, bias)


class SpaceToDepthConv3d(nn.Conv3d):
    """A strided 3D convolution that runs, in bf16 on CPU, as :func:`space_to_depth_conv3d`.

    Stage I's first layer (5³, stride 2, one input channel) is oneDNN's slowest case: one channel
    gives its bf16 kernels nothing to vectorise over. As 8 channels and a 3³ kernel it costs 1.7x
    the multiply-adds, yet a bf16 training step of the network runs about 1.4x as fast
    (``python benchmarks/bench_voxel_rotation.py``: against the stock strided conv1). In fp32 the extra multiply-adds cost more
    than they save, so fp32 (the target embeddings) keeps the stock kernel. Parameters and
    ``state_dict`` are a plain ``nn.Conv3d``'s."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self._rearranges(x):
            return super().forward(x)
        return space_to_depth_conv3d(x.to(torch.bfloat16), self.weight, self.bias, self.stride[0])

    def _rearranges(self, x: torch.Tensor) -> bool:
        """Whether ``x`` takes the space-to-depth path: a CPU input computed in bf16 (its dtype or
        autocast's), one stride on every axis dividing every size, no padding, dilation or
        groups."""
        s = self.stride[0]
        bf16 = x.dtype == torch.bfloat16 or (torch.is_autocast_enabled("cpu")
                                             and torch.get_autocast_dtype("cpu") == torch.bfloat16)
        return (x.device.type == "cpu" and bf16 and s > 1 and set(self.stride) == {s}
                and all(n % s == 0 for n in x.shape[2:]) and self.padding_mode == "zeros"
                and set(self.padding) == {0} and set(self.dilation) == {1} and self.groups == 1)


class EmbeddingNet(nn.Module):
    """VoxNet trunk -> ``dim`` embedding -> shape logits, N bin logits and N 6D deltas."""

    def __init__(self, embedding: str, n_shapes: int, n_bins: int, dim: int = 1024,
                 dropout: bool = True, classifier: bool = True, pose_hidden: int = 0):
        """``dropout``: VoxNet's dropout after each block (0.2, 0.3); without it the same trunk
        learns pose faster from the endless online rotations, which cannot be overfitted.
        ``classifier``: the shape classifier head (the paper's cross-entropy); none for a triplet
        loss. ``pose_hidden``: the pose head's hidden layer width (0: a linear head)."""
        super().__init__()
        if embedding not in EMBEDDING_KINDS:
            raise ValueError(f"embedding must be one of {EMBEDDING_KINDS}, got {embedding!r}")
        if dim < 2 or dim % 2:
            raise ValueError(f"embedding dim must be an even number >= 2, got {dim}")
        if pose_hidden < 0:
            raise ValueError(f"pose_hidden must be >= 0, got {pose_hidden}")
        self.embedding, self.n_shapes, self.n_bins, self.dim = embedding, n_shapes, n_bins, dim
        self.dropout, self.classifier, self.pose_hidden = bool(dropout), bool(classifier), int(pose_hidden)
        self.trunk = nn.Sequential(
            SpaceToDepthConv3d(1, 32, kernel_size=5, stride=2), nn.LeakyReLU(0.1), nn.Dropout(0.2 * dropout),
            nn.Conv3d(32, 32, kernel_size=3), nn.LeakyReLU(0.1),
            ExactMaxPool3d(2), nn.Dropout(0.3 * dropout),
            nn.Flatten(), nn.Linear(TRUNK_FEATURES, dim),
        )
        head_in = dim // 2 if embedding == "disentangled" else dim
        self.shape_head = nn.Linear(head_in, n_shapes) if classifier else None
        self.pose_features = (nn.Sequential(nn.Linear(head_in, pose_hidden), nn.LeakyReLU(0.1))
                              if pose_hidden else nn.Identity())
        pose_in = pose_hidden or head_in
        self.bin_head = nn.Linear(pose_in, n_bins)
        self.delta_head = nn.Linear(pose_in, n_bins * 6)

    def constructor_args(self) -> dict:
        """The arguments that rebuild this network (stored with its weights)."""
        return {"embedding": self.embedding, "n_shapes": self.n_shapes, "n_bins": self.n_bins,
                "dim": self.dim, "dropout": self.dropout, "classifier": self.classifier,
                "pose_hidden": self.pose_hidden}

    def embed(self, volume: torch.Tensor) -> torch.Tensor:
        """(B,1,32,32,32) occupancy -> (B, dim) embedding."""
        if volume.ndim != 5 or tuple(volume.shape[1:]) != (1,) + (INPUT_SIZE,) * 3:
            raise ValueError(f"expected volumes (B,1,32,32,32), got {tuple(volume.shape)}")
        return self.trunk(volume)

    def shape_vector(self, emb: torch.Tensor) -> torch.Tensor:
        """The part of the embedding the shape classifier (and retrieval) reads."""
        return emb[:, : self.dim // 2] if self.embedding == "disentangled" else emb

    def pose_vector(self, emb: torch.Tensor) -> torch.Tensor:
        """The part of the embedding the pose head reads."""
        return emb[:, self.dim // 2:] if self.embedding == "disentangled" else emb

    def forward(self, volume: torch.Tensor) -> dict[str, torch.Tensor]:
        """embedding (B,dim), shape_logits (B,n_shapes; with the classifier only), bin_logits
        (B,N), sixd (B,N,6)."""
        emb = self.embed(volume)
        pose = self.pose_features(self.pose_vector(emb))
        out = {"embedding": emb, "bin_logits": self.bin_head(pose),
               "sixd": self.delta_head(pose).view(-1, self.n_bins, 6)}
        if self.shape_head is not None:
            out["shape_logits"] = self.shape_head(self.shape_vector(emb))
        return out
