"""EfficientNet-B0 image trunks (DESIGN.md section 4, "EfficientNet-B0 trunks").

The trunks come from `efficientnet-pytorch`, untrained. STRNet and NoMaD swap every BatchNorm2d for
GroupNorm(C // 16) (the state-dict keys keep their `_bn*` names); ViNT keeps BatchNorm. The classifier
`_fc` is removed: the reference checkpoints carry it but no forward pass uses it, and a parameter
without a gradient breaks DistributedDataParallel.
"""

from __future__ import annotations

import torch
from efficientnet_pytorch import EfficientNet
from torch import nn

FEATURES_PER_GROUP = 16


def _swap_batchnorm_for_groupnorm(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            groups = child.num_features // FEATURES_PER_GROUP
            setattr(module, name, nn.GroupNorm(groups, child.num_features))
        else:
            _swap_batchnorm_for_groupnorm(child)


class EfficientNetTrunk(EfficientNet):
    """EfficientNet feature extractor: image (N, C, H, W) -> pooled features (N, 1280)."""

    num_features = 1280

    @classmethod
    def create(
        cls, in_channels: int, group_norm: bool, dropout: bool, model_name: str = "efficientnet-b0"
    ) -> "EfficientNetTrunk":
        trunk = cls.from_name(model_name, in_channels=in_channels)
        if group_norm:
            _swap_batchnorm_for_groupnorm(trunk)
        del trunk._fc
        # NoMaD and ViNT apply the trunk's dropout after pooling (the library's `include_top`
        # branch); the STRNet reference feeds the pooled map to its adapter without it.
        trunk.apply_dropout = dropout
        return trunk

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        features = self._avg_pooling(self.extract_features(images)).flatten(start_dim=1)
        if self.apply_dropout:
            features = self._dropout(features)
        return features

    def export_friendly(self) -> None:
        """Use plain swish so the graph traces to ONNX (numerically identical)."""
        self.set_swish(memory_efficient=False)
