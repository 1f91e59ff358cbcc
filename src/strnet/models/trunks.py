"""Image trunks: the per-image CNNs of every architecture, looked up by the `obs_encoder` key.

A trunk maps images (N, C, H, W) to pooled features (N, num_features). The reference trunk, and the
default everywhere, is EfficientNet-B0 (`efficientnet-b0`; any `efficientnet-bN` of
efficientnet-pytorch works). `convnet-small` is a light alternative for CPU training: four strided
3x3 convolution stages (32, 64, 128, 256 channels, each conv + normalisation + SiLU twice) and global
average pooling, 256 features; `convnet-tiny` is the same with half the channels (16 ... 128, 128
features), about a quarter of the FLOPs. `convnet-small-2x2` is `convnet-small` with its last map
average-pooled to a 2 x 2 grid instead of one cell (4 x 256 = 1,024 features): global pooling keeps
what the image holds but not where, and whether the open floor lies left or right of the view is
what a turn depends on. They have no official checkpoint layout; a policy built with
one saves and loads through strnet's own checkpoints only. The same key and trunk apply to STRNet, NoMaD and
ViNT alike, so a comparison made with it stays a like-for-like comparison.
"""

from __future__ import annotations

import torch
from torch import nn

from strnet.models.efficientnet import EfficientNetTrunk
from strnet.registry import Registry

TRUNKS: Registry = Registry("image trunk (obs_encoder)")


class SmallConvTrunk(nn.Module):
    """Strided conv stages + average pooling to a grid: (N, C, H, W) -> (N, stage_channels[-1] * grid**2).

    grid 1 is global average pooling; grid 2 keeps the four quadrants' averages apart (the last map
    must be at least 2 x 2: images above 16 pixels a side)."""

    def __init__(self, in_channels: int, group_norm: bool = True, dropout: bool = False,
                 stage_channels: tuple[int, ...] = (32, 64, 128, 256), grid: int = 1) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        previous = in_channels
        for channels in stage_channels:
            for stride, inputs in ((2, previous), (1, channels)):
                layers += [
                    nn.Conv2d(inputs, channels, 3, stride=stride, padding=1, bias=False),
                    nn.GroupNorm(max(1, channels // 16), channels) if group_norm else nn.BatchNorm2d(channels),
                    nn.SiLU(),
                ]
            previous = channels
        self.features = nn.Sequential(*layers)
        self.grid = grid
        self.num_features = previous * grid * grid
        self.dropout = nn.Dropout(0.2) if dropout else nn.Identity()

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        maps = self.features(images)
        if self.grid == 1:
            return self.dropout(maps.mean(dim=(2, 3)))
        if min(maps.shape[-2:]) < self.grid:
            raise ValueError(f"SmallConvTrunk: a {self.grid} x {self.grid} grid needs a last map of at least that size "
                             f"(images above {16 * (self.grid - 1)} pixels a side), got {tuple(images.shape[-2:])} pixels, "
                             f"a {tuple(maps.shape[-2:])} map")
        return self.dropout(nn.functional.adaptive_avg_pool2d(maps, self.grid).flatten(1))

    def export_friendly(self) -> None:
        """Nothing to switch: every layer traces to ONNX as it is (the trunks' export interface)."""


@TRUNKS.register("convnet-small")
def _small_convnet(in_channels: int, group_norm: bool, dropout: bool) -> nn.Module:
    return SmallConvTrunk(in_channels, group_norm, dropout)


@TRUNKS.register("convnet-small-2x2")
def _small_convnet_grid(in_channels: int, group_norm: bool, dropout: bool) -> nn.Module:
    return SmallConvTrunk(in_channels, group_norm, dropout, grid=2)


@TRUNKS.register("convnet-tiny")
def _tiny_convnet(in_channels: int, group_norm: bool, dropout: bool) -> nn.Module:
    return SmallConvTrunk(in_channels, group_norm, dropout, stage_channels=(16, 32, 64, 128))


def is_known_trunk(name: str) -> bool:
    return name.startswith("efficientnet-b") or name in TRUNKS


def build_trunk(name: str, in_channels: int, group_norm: bool, dropout: bool) -> nn.Module:
    """The trunk called `name` for `in_channels`-channel images; it has a `num_features` attribute.

    `group_norm` swaps BatchNorm for GroupNorm (STRNet, NoMaD) or keeps BatchNorm (ViNT); `dropout`
    applies dropout to the pooled features (NoMaD, ViNT)."""
    if name.startswith("efficientnet-b"):
        return EfficientNetTrunk.create(in_channels, group_norm=group_norm, dropout=dropout, model_name=name)
    return TRUNKS.build(name, in_channels, group_norm, dropout)


def trunk_modules(model: nn.Module) -> list[nn.Module]:
    """The image trunks inside `model` (for per-trunk learning rates)."""
    return [m for m in model.modules() if isinstance(m, (EfficientNetTrunk, SmallConvTrunk))]
