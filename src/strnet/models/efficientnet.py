"""EfficientNet-B0 image trunks (docs/design.md section 3, "EfficientNet-B0 trunks").

The trunks come from `efficientnet-pytorch`, untrained. STRNet and NoMaD swap every BatchNorm2d for
GroupNorm(C // 16) (the state-dict keys keep their `_bn*` names); ViNT keeps BatchNorm. The classifier
`_fc` is removed: the reference checkpoints carry it but no forward pass uses it, and a parameter
without a gradient breaks DistributedDataParallel.

Fast training kernels (`set_fast_kernels(True)`, used by the trainer; eval mode never uses them, so
everything computed in eval mode is bit for bit the library's computation). On small feature maps
(32x32 images end on 1x1 maps) the library's convolutions are dominated by fixed costs: oneDNN takes
~20-50 ms for a forward + backward of a 5x5 depthwise convolution over 64 x 1152 maps of 1x1 pixels
(padded to 5x5 by the static "same" padding), a few hundred thousand multiply-adds. In training mode
with fast kernels on, the same mathematics runs as matrix products instead:
* a depthwise convolution whose (output pixels x input pixels) is at most `TAP_MATRIX_MAX_ENTRIES`
  (by kernel size) becomes one batched product with a per-channel (HoWo, HW) matrix gathered from the kernel taps
  (zero where an output pixel does not see an input pixel, which also drops the taps that only
  ever see padding);
* a 1x1 convolution over 1x1 maps becomes a linear layer;
* symmetric "same" padding is the convolution's own padding instead of a padded copy of the input;
* swish is `F.silu` (one kernel each way) instead of the library's Python autograd function.
They differ from the library's kernels only by float rounding (summation order).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from efficientnet_pytorch import EfficientNet
from efficientnet_pytorch.utils import Conv2dStaticSamePadding, MemoryEfficientSwish, SwishImplementation
from torch import nn

FEATURES_PER_GROUP = 16
# Depthwise convolutions run as tap matrices up to this many (output pixel, input pixel) pairs per
# channel, by kernel size; above it oneDNN is faster. Measured per layer shape on the 2-core CPU
# (forward + backward, 64 maps): oneDNN's 3x3 depthwise kernels are fast from 3x3 maps up, but its
# 5x5 weight gradient falls back to a generic grouped kernel (~8x slower than 3x3), so 5x5 layers
# gain up to 6x6 maps (1x1 maps: ~50x; 6x6 maps: 1.3x) and 3x3 layers only on 1x1 and 2x2 maps.
TAP_MATRIX_MAX_ENTRIES = {3: 16, 5: 36 * 36}


def _swap_batchnorm_for_groupnorm(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            groups = child.num_features // FEATURES_PER_GROUP
            setattr(module, name, nn.GroupNorm(groups, child.num_features))
        else:
            _swap_batchnorm_for_groupnorm(child)


def tap_index(height: int, width: int, kernel: int, stride: int, padding: tuple[int, int, int, int],
              device: torch.device) -> tuple[torch.Tensor, int, int]:
    """Which kernel tap joins output pixel o and input pixel i of a zero-padded convolution.

    padding is (left, right, top, bottom). Returns (index (Ho*Wo, H*W) into the kernel's k*k taps,
    k*k where no tap joins them; Ho; Wo). Each (o, i) pair has at most one tap.
    """
    left, right, top, bottom = padding
    out_h, out_w = (height + top + bottom - kernel) // stride + 1, (width + left + right - kernel) // stride + 1
    oy = torch.arange(out_h).view(out_h, 1, 1, 1)
    ox = torch.arange(out_w).view(1, out_w, 1, 1)
    dy = torch.arange(height).view(1, 1, height, 1) - oy * stride + top
    dx = torch.arange(width).view(1, 1, 1, width) - ox * stride + left
    inside = (dy >= 0) & (dy < kernel) & (dx >= 0) & (dx < kernel)
    index = torch.where(inside, dy * kernel + dx, kernel * kernel)
    return index.reshape(out_h * out_w, height * width).to(device), out_h, out_w


def depthwise_conv_as_matmul(x: torch.Tensor, weight: torch.Tensor, index: torch.Tensor, out_h: int, out_w: int) -> torch.Tensor:
    """Depthwise convolution x (N, C, H, W), weight (C, 1, k, k) -> (N, C, Ho, Wo) via `tap_index`."""
    n, c, h, w = x.shape
    taps = torch.cat([weight.reshape(c, -1), weight.new_zeros(c, 1)], dim=1)  # the last column is the "no tap" zero
    matrices = taps[:, index]  # (C, Ho*Wo, H*W)
    # Contiguous operands: torch's CPU bmm runs batch by batch (thousands of `select`s) on these
    # small matrices when the batch stride is not the matrix size.
    rows = x.reshape(n, c, h * w).transpose(0, 1).contiguous()
    out = torch.bmm(rows, matrices.transpose(1, 2).contiguous())  # (C, N, Ho*Wo)
    return out.transpose(0, 1).reshape(n, c, out_h, out_w)


class SamePaddingConv2d(nn.Conv2d):
    """The library's `Conv2dStaticSamePadding` (zero padding (left, right, top, bottom), then a
    convolution without padding) with the fast training kernels of the module docstring.

    Same parameters and state-dict keys; without fast kernels, or in eval mode, it runs exactly the
    library's two operations.
    """

    fast_kernels = False

    @classmethod
    def from_library(cls, conv: Conv2dStaticSamePadding) -> "SamePaddingConv2d":
        new = torch.nn.utils.skip_init(
            cls, conv.in_channels, conv.out_channels, conv.kernel_size, stride=conv.stride, dilation=conv.dilation, groups=conv.groups,
            bias=conv.bias is not None, device=conv.weight.device, dtype=conv.weight.dtype,
        )
        new.weight, new.bias = conv.weight, conv.bias
        pad = conv.static_padding
        new.same_padding = tuple(pad.padding) if isinstance(pad, nn.ZeroPad2d) else (0, 0, 0, 0)
        new._tap_indices = {}
        return new

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fast_kernels and self.training:
            fast = self._fast_forward(x)
            if fast is not None:
                return fast
        if any(self.same_padding):
            x = F.pad(x, self.same_padding)
        return F.conv2d(x, self.weight, self.bias, self.stride, 0, self.dilation, self.groups)

    def _fast_forward(self, x: torch.Tensor) -> torch.Tensor | None:
        h, w = x.shape[-2:]
        if self.groups == self.in_channels == self.out_channels and self.groups > 1 and self.bias is None:
            key = (h, w, x.device)
            if key not in self._tap_indices:
                self._tap_indices[key] = tap_index(h, w, self.kernel_size[0], self.stride[0], self.same_padding, x.device)
            index, out_h, out_w = self._tap_indices[key]
            if index.numel() <= TAP_MATRIX_MAX_ENTRIES.get(self.kernel_size[0], 0):
                return depthwise_conv_as_matmul(x, self.weight, index, out_h, out_w)
        elif self.kernel_size == (1, 1) and self.groups == 1 and h == w == 1:
            out = F.linear(x.reshape(x.shape[0], -1), self.weight.reshape(self.out_channels, -1), self.bias)
            return out.reshape(x.shape[0], self.out_channels, 1, 1)
        left, right, top, bottom = self.same_padding
        if left == right and top == bottom:
            # The convolution's own zero padding: the same sums without a padded copy of x.
            return F.conv2d(x, self.weight, self.bias, self.stride, (top, left), self.dilation, self.groups)
        return None

    def extra_repr(self) -> str:
        return super().extra_repr() + f", same_padding={self.same_padding}"


class TrunkSwish(nn.Module):
    """x * sigmoid(x): the library's memory-efficient autograd function, or `F.silu` in training
    mode with fast kernels on."""

    fast_kernels = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fast_kernels and self.training:
            return F.silu(x)
        return SwishImplementation.apply(x)


def _use_trunk_modules(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, Conv2dStaticSamePadding):
            setattr(module, name, SamePaddingConv2d.from_library(child))
        elif isinstance(child, MemoryEfficientSwish):
            setattr(module, name, TrunkSwish())
        else:
            _use_trunk_modules(child)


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
        _use_trunk_modules(trunk)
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

    def set_fast_kernels(self, enabled: bool) -> None:
        """Use the fast training kernels of the module docstring in training mode (eval mode never does)."""
        for module in self.modules():
            if isinstance(module, (SamePaddingConv2d, TrunkSwish)):
                module.fast_kernels = enabled

    def export_friendly(self) -> None:
        """Use plain swish so the graph traces to ONNX (numerically identical)."""
        self.set_swish(memory_efficient=False)
