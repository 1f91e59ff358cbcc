"""ViNT, the regression baseline (Shah et al. 2023; docs/design.md, "ViNT").

EfficientNet trunks with BatchNorm, Linear 1280 -> 512 token compressions, positional encoding,
a pre-norm transformer over the c+2 tokens, an MLP 512 -> 256 -> 128 -> 64 -> 32 with ReLU after every
layer, and two linear heads: temporal distance, and len_traj_pred waypoints (x, y, cos, sin with
learn_angle) whose positions are cumulative sums and whose angle vector is unit-normalised.
The module's attribute names give the official key layout (keys at the top level, no prefix).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from strnet.models.trunks import build_trunk
from strnet.models.encoder import FactorisedEncoder
from strnet.models.transformer import PositionalEncoding, pre_norm_transformer

OUTPUT_LAYERS = (256, 128, 64, 32)


class MultiLayerDecoder(nn.Module):
    """Tokens (B, T, D) -> features (B, 32): positions, transformer, flatten, ReLU MLP."""

    def __init__(self, dim: int, tokens: int, heads: int, layers: int, ff_factor: int) -> None:
        super().__init__()
        self.positional_encoding = PositionalEncoding(dim, tokens)
        self.sa_decoder = pre_norm_transformer(dim, heads, layers, ff_factor)
        sizes = [tokens * dim, dim, *OUTPUT_LAYERS]
        self.output_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        x = self.sa_decoder(self.positional_encoding(tokens)).flatten(start_dim=1)
        for layer in self.output_layers:
            x = F.relu(layer(x))
        return x


class ViNT(FactorisedEncoder):
    """forward(obs_img (B, 3*(c+1), H, W), goal_img (B, 3, H, W)) -> (distance (B, 1), actions (B, L, 4 or 2))."""

    def __init__(
        self,
        context_size: int = 5,
        len_traj_pred: int = 5,
        learn_angle: bool = True,
        obs_encoding_size: int = 512,
        late_fusion: bool = False,
        mha_num_attention_heads: int = 4,
        mha_num_attention_layers: int = 4,
        mha_ff_dim_factor: int = 4,
        obs_encoder: str = "efficientnet-b0",
        trunk_norm: str = "batch",
        goal_frames: int = 1,
    ) -> None:
        super().__init__()
        self.context_size = context_size
        self.goal_frames = goal_frames
        self.len_traj_pred = len_traj_pred
        self.learn_angle = learn_angle
        self.late_fusion = late_fusion
        self.obs_encoding_size = self.token_size = obs_encoding_size
        self.num_action_params = 4 if learn_angle else 2
        self.obs_encoder = build_trunk(obs_encoder, 3, group_norm=trunk_norm == "group", dropout=True)
        self.goal_encoder = build_trunk(obs_encoder, 3 if late_fusion else 3 * (goal_frames + 1), group_norm=trunk_norm == "group", dropout=True)
        num_features = self.obs_encoder.num_features
        self.compress_obs_enc = nn.Linear(num_features, obs_encoding_size)
        self.compress_goal_enc = nn.Linear(num_features, obs_encoding_size)
        self.decoder = MultiLayerDecoder(
            obs_encoding_size, context_size + 2, mha_num_attention_heads, mha_num_attention_layers, mha_ff_dim_factor
        )
        self.dist_predictor = nn.Sequential(nn.Linear(OUTPUT_LAYERS[-1], 1))
        self.action_predictor = nn.Sequential(nn.Linear(OUTPUT_LAYERS[-1], len_traj_pred * self.num_action_params))

    def encode_observations(self, frames: torch.Tensor) -> torch.Tensor:
        """frames (N, 3, H, W) -> observation tokens (N, D)."""
        return self.compress_obs_enc(self.obs_encoder(frames))

    def encode_goals(self, recent: torch.Tensor, goal_img: torch.Tensor) -> torch.Tensor:
        """recent (B, 3*goal_frames, H, W), the newest frames oldest first; goal_img (B, 3, H, W) -> goal tokens (B, D)."""
        goal_input = goal_img if self.late_fusion else torch.cat([recent, goal_img], dim=1)
        return self.compress_goal_enc(self.goal_encoder(goal_input))

    def fuse(self, obs_tokens: torch.Tensor, goal_tokens: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_tokens (B, c+1, D), goal_tokens (B, D) -> features (B, 32). ViNT has no goal masking."""
        if goal_mask is not None and bool(goal_mask.bool().any()):
            raise ValueError("ViNT cannot mask the goal (it was never trained to explore); use nomad or strnet")
        return self.decoder(torch.cat([obs_tokens, goal_tokens[:, None]], dim=1))

    def predict_distance(self, cond: torch.Tensor) -> torch.Tensor:
        """features (B, 32) -> temporal distance (B, 1)."""
        return self.dist_predictor(cond)

    def predict_actions(self, cond: torch.Tensor) -> torch.Tensor:
        """features (B, 32) -> waypoints (B, L, 4 or 2): cumulative (x, y), unit (cos, sin)."""
        raw = self.action_predictor(cond).reshape(cond.shape[0], self.len_traj_pred, self.num_action_params)
        positions = torch.cumsum(raw[..., :2], dim=1)
        if not self.learn_angle:
            return positions
        return torch.cat([positions, F.normalize(raw[..., 2:], dim=-1)], dim=-1)

    def forward(self, obs_img: torch.Tensor, goal_img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cond = self.encode(obs_img, goal_img)
        return self.predict_distance(cond), self.predict_actions(cond)
