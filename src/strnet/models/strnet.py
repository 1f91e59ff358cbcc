"""The STRNet spatio-temporal encoder (paper section 3; docs/design.md, "STRNet encoder").

Each frame feature of size D is viewed as a 1 x A x A map (A = sqrt(D), element c at row c // A,
column c % A). A stack of spatio-temporal blocks aggregates every map spatially with a soft-edge
axial graph and mixes the T = context_size + 2 tokens (observations oldest first, goal last) over
time with a hybrid temporal shift, a temporal convolution and a multi-resolution difference
convolution. The paper's ablations are flags: `spatial_aggregation=False` drops the spatial grapher,
`temporal_fusion=False` drops the temporal shift, temporal conv, difference conv and fusion.

Goal masking is our extension: the reference ignores the mask and cannot explore. With `goal_mask`
1 the goal token is replaced by a learned null token; with the mask absent or 0 the output equals the
reference. The null token is not part of the official key layout (see `models/official.py`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from strnet.models.trunks import build_trunk
from strnet.models.encoder import FactorisedEncoder

SOFT_EDGE_TEMPERATURE = 0.1
SHIFT_RATIO = 0.125


class ConditionalPositionEncoding(nn.Module):
    """Depthwise k x k convolution added to its input: (N, C, H, W) -> (N, C, H, W)."""

    def __init__(self, channels: int, kernel_size: int = 7) -> None:
        super().__init__()
        self.pe = nn.Conv2d(channels, channels, kernel_size, padding=kernel_size // 2, groups=channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.pe(x)


def soft_edge_axial_difference(x: torch.Tensor, stride: int, dim: int) -> torch.Tensor:
    """Soft-edge aggregation of circular differences along one spatial axis.

    x: (N, C, H, W). For every shift s in range(stride, size, stride): d_s = roll(x, s) - x and
    w_s = exp(-|d_s|_1 / tau) (Eq. soft edge weight, |.|_1 summed over channels). Returns
    sum_s d_s w_s / (sum_s w_s + 1e-6), zeros when there is no shift.
    """
    shifts = range(stride, x.shape[dim], stride)
    if len(shifts) == 0:
        return torch.zeros_like(x)
    weighted = torch.zeros_like(x)
    weight_sum = torch.zeros_like(x[:, :1])
    for s in shifts:
        diff = torch.roll(x, shifts=s, dims=dim) - x
        weight = torch.exp(-diff.abs().sum(dim=1, keepdim=True) / SOFT_EDGE_TEMPERATURE)
        weighted = weighted + diff * weight
        weight_sum = weight_sum + weight
    return weighted / (weight_sum + 1e-6)


class SoftEdgeAxialAggregation(nn.Module):
    """Max of the height- and width-axis soft-edge aggregates, fused with x: (N, C, H, W) -> same."""

    def __init__(self, channels: int, stride: int) -> None:
        super().__init__()
        self.stride = stride
        self.conv = nn.Sequential(nn.Conv2d(2 * channels, channels, 1), nn.BatchNorm2d(channels), nn.GELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        neighbours = torch.maximum(
            soft_edge_axial_difference(x, self.stride, dim=2),
            soft_edge_axial_difference(x, self.stride, dim=3),
        )
        return self.conv(torch.cat([x, neighbours], dim=1))


class SpatialGrapher(nn.Module):
    """Dynamic axial graph over one feature map: (N, C, H, W) -> (N, C, H, W), no shortcut."""

    def __init__(self, channels: int, stride: int) -> None:
        super().__init__()
        self.cpe = ConditionalPositionEncoding(channels, kernel_size=7)
        self.fc1 = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))
        self.graph_conv = SoftEdgeAxialAggregation(channels, stride)
        self.fc2 = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.graph_conv(self.fc1(self.cpe(x))))


def hybrid_temporal_shift(x: torch.Tensor, group: int) -> torch.Tensor:
    """Hybrid temporal shift of channel groups: (B, T, D) -> (B, T, D).

    Group 0 takes token t-1, group 1 token t+1, group 2 the mean of t-1 and t+1; entries without a
    source are zero. As in the reference (whose output the golden fixture records), the channels
    past the three shifted groups are zero in the shifted tensor; they reach the block's output only
    through the residual connection around the temporal fusion.
    """
    shifted = torch.zeros_like(x)
    g0, g1, g2 = slice(0, group), slice(group, 2 * group), slice(2 * group, 3 * group)
    shifted[:, 1:, g0] = x[:, :-1, g0]
    shifted[:, :-1, g1] = x[:, 1:, g1]
    shifted[:, 1:-1, g2] = (x[:, :-2, g2] + x[:, 2:, g2]) / 2
    return shifted


class HybridTemporalShift(nn.Module):
    """Temporal shift followed by a residual temporal fusion: (B, T, D) -> (B, T, D)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.group = int(channels * SHIFT_RATIO)
        hidden = channels // 2
        self.temporal_fusion = nn.Sequential(
            nn.Conv3d(channels, hidden, kernel_size=(3, 1, 1), padding=(1, 0, 0)),
            nn.GroupNorm(32, hidden),
            nn.GELU(),
            nn.Conv3d(hidden, channels, kernel_size=1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shifted = hybrid_temporal_shift(x, self.group)
        # Conv3d over (B, D, T, 1, 1): D is the channel axis, T the depth axis.
        fused = self.temporal_fusion(shifted.transpose(1, 2)[..., None, None])
        return x + fused[..., 0, 0].transpose(1, 2)


class MultiResolutionDifferenceConv(nn.Module):
    """Multi-resolution difference convolution: (B, 1, T, A, A) -> (B, 1, T, A, A).

    For scale k the map is average-pooled to a_k = max(A >> k, 4), rolled by a_k // 2 on both spatial
    axes and upsampled back (u_k). Where u_k agrees with x more than on average (cosine similarity over
    channels above its mean over T, H, W), beta_k (u_k - x) is accumulated into x_j.
    """

    def __init__(self, scales: int) -> None:
        super().__init__()
        self.scales = scales
        self.scale_weights = nn.Parameter(torch.ones(scales))
        self.nn = nn.Sequential(nn.Conv3d(2, 1, 1), nn.BatchNorm3d(1), nn.GELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, _, t, h, w = x.shape
        x_j = torch.zeros_like(x)
        for k in range(self.scales):
            size_h, size_w = max(h >> k, 4), max(w >> k, 4)
            pooled = F.adaptive_avg_pool3d(x, (t, size_h, size_w))
            rolled = torch.roll(pooled, shifts=(size_h // 2, size_w // 2), dims=(3, 4))
            upsampled = F.interpolate(rolled, size=(t, h, w), mode="trilinear", align_corners=False)
            similarity = F.cosine_similarity(x, upsampled, dim=1)  # (B, T, H, W)
            mask = (similarity > similarity.mean(dim=(1, 2, 3), keepdim=True)).to(x.dtype)
            x_j = x_j + self.scale_weights[k] * (upsampled - x) * mask[:, None]
        return self.nn(torch.cat([x, x_j], dim=1))


def _conv3d_bn_gelu(in_channels: int, kernel_size: tuple[int, int, int], padding: tuple[int, int, int]) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(in_channels, 1, kernel_size=kernel_size, padding=padding), nn.BatchNorm3d(1), nn.GELU()
    )


class SpatioTemporalBlock(nn.Module):
    """One STRNet block over the token sequence: (B, T, D) -> (B, T, D), D = A * A."""

    def __init__(self, channels: int, stride: int, spatial_aggregation: bool = True, temporal_fusion: bool = True) -> None:
        super().__init__()
        side = math.isqrt(channels)
        if side * side != channels:
            raise ValueError(f"encoding_size must be a perfect square for STRNet, got {channels}")
        self.side = side
        self.spatial_grapher = SpatialGrapher(1, stride) if spatial_aggregation else None
        if temporal_fusion:
            self.tsm = HybridTemporalShift(channels)
            self.temporal_conv = _conv3d_bn_gelu(1, (3, 1, 1), (1, 0, 0))
            self.mr_conv = MultiResolutionDifferenceConv(stride)
            self.fusion = _conv3d_bn_gelu(2, (1, 1, 1), (0, 0, 0))
        else:
            self.tsm = None

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        b, t, d = tokens.shape
        x = tokens
        if self.spatial_grapher is not None:
            maps = x.reshape(b * t, 1, self.side, self.side)
            x = self.spatial_grapher(maps).reshape(b, t, d)
        if self.tsm is None:
            return x
        shifted = self.tsm(x)
        volume = shifted.reshape(b, t, 1, self.side, self.side).transpose(1, 2)  # (B, 1, T, A, A)
        difference = self.mr_conv(self.temporal_conv(volume))
        fused = self.fusion(torch.cat([volume, difference], dim=1))
        return fused.transpose(1, 2).reshape(b, t, d)


def _adapter(in_features: int, out_features: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_features, out_features, 1), nn.GroupNorm(32, out_features), nn.GELU())


class STRNetEncoder(FactorisedEncoder):
    """Observation frames + goal image -> condition vector (B, D).

    Factorised for deployment caching: `encode_observations` (per frame), `encode_goals` (per
    candidate goal), `fuse` (tokens -> condition); `forward` is their composition.
    """

    def __init__(
        self,
        context_size: int = 3,
        encoding_size: int = 256,
        gnn_layers: int = 2,
        K_list: tuple[int, ...] = (8, 4, 2, 1),
        spatial_aggregation: bool = True,
        temporal_fusion: bool = True,
        obs_encoder: str = "efficientnet-b0",
        trunk_norm: str = "group",
        goal_frames: int = 1,
    ) -> None:
        super().__init__()
        self.context_size = context_size
        self.goal_frames = goal_frames
        self.encoding_size = self.token_size = encoding_size
        self.obs_encoder = build_trunk(obs_encoder, 3, group_norm=trunk_norm == "group", dropout=False)
        num_features = self.obs_encoder.num_features
        self.obs_adapter = _adapter(num_features, encoding_size)
        self.goal_encoder = build_trunk(obs_encoder, 3 * (goal_frames + 1), group_norm=trunk_norm == "group", dropout=False)
        self.goal_adapter = _adapter(num_features, encoding_size)
        blocks = []
        if spatial_aggregation or temporal_fusion:
            blocks = [
                SpatioTemporalBlock(encoding_size, K_list[i], spatial_aggregation, temporal_fusion)
                for i in range(gnn_layers)
            ]
        self.st_gnn = nn.Sequential(*blocks)
        tokens = context_size + 2
        self.final_proj = nn.Sequential(
            nn.Flatten(), nn.Linear(tokens * encoding_size, encoding_size), nn.BatchNorm1d(encoding_size), nn.GELU()
        )
        # Our extension (not in the official layout): the goal token used when the goal is masked.
        self.goal_null_token = nn.Parameter(torch.zeros(encoding_size))

    def encode_observations(self, frames: torch.Tensor) -> torch.Tensor:
        """frames (N, 3, H, W) -> observation tokens (N, D)."""
        features = self.obs_encoder(frames)[..., None, None]
        return self.obs_adapter(features).flatten(start_dim=1)

    def encode_goals(self, recent: torch.Tensor, goal_img: torch.Tensor) -> torch.Tensor:
        """recent (B, 3*goal_frames, H, W), the newest frames oldest first; goal_img (B, 3, H', W') -> goal tokens (B, D)."""
        if goal_img.shape[-2:] != recent.shape[-2:]:
            goal_img = F.interpolate(goal_img, size=recent.shape[-2:], mode="bilinear", align_corners=False)
        features = self.goal_encoder(torch.cat([recent, goal_img], dim=1))[..., None, None]
        return self.goal_adapter(features).flatten(start_dim=1)

    def fuse(self, obs_tokens: torch.Tensor, goal_tokens: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_tokens (B, c+1, D), goal_tokens (B, D), goal_mask (B,) of 0/1 or None -> (B, D)."""
        if goal_mask is not None:
            masked = goal_mask.reshape(-1, 1).to(torch.bool)
            goal_tokens = torch.where(masked, self.goal_null_token.to(goal_tokens.dtype), goal_tokens)
        tokens = torch.cat([obs_tokens, goal_tokens[:, None]], dim=1)
        return self.final_proj(self.st_gnn(tokens))

    def forward(self, obs_img: torch.Tensor, goal_img: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.encode(obs_img, goal_img, goal_mask)
