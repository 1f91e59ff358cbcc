"""The NoMaD transformer encoder with goal masking (Sridhar et al. 2024; docs/design.md, "NoMaD encoder").

Tokens: one per observation frame (obs trunk, Linear 1280 -> D) and a goal token from the 6-channel
trunk on (newest frame, goal image); sinusoidal positions; pre-norm transformer; mean over tokens.
With goal_mask 1 the goal token is a key-padding position and the output is the mean of the c+1
observation tokens. `context_size: 0` gives NoMaD without history.
"""

from __future__ import annotations

import torch
from torch import nn

from strnet.models.trunks import build_trunk
from strnet.models.encoder import FactorisedEncoder
from strnet.models.transformer import PositionalEncoding, pre_norm_transformer


class NoMaDEncoder(FactorisedEncoder):
    """Observation frames + goal image -> condition vector (B, D), factorised like STRNetEncoder."""

    def __init__(
        self,
        context_size: int = 3,
        encoding_size: int = 256,
        mha_num_attention_heads: int = 4,
        mha_num_attention_layers: int = 4,
        mha_ff_dim_factor: int = 4,
        obs_encoder: str = "efficientnet-b0",
        trunk_norm: str = "group",
        goal_frames: int = 1,
    ) -> None:
        super().__init__()
        self.context_size = context_size
        self.goal_frames = goal_frames
        self.encoding_size = self.token_size = encoding_size
        self.obs_encoder = build_trunk(obs_encoder, 3, group_norm=trunk_norm == "group", dropout=True)
        self.goal_encoder = build_trunk(obs_encoder, 3 * (goal_frames + 1), group_norm=trunk_norm == "group", dropout=True)
        num_features = self.obs_encoder.num_features
        self.compress_obs_enc = nn.Linear(num_features, encoding_size)
        self.compress_goal_enc = nn.Linear(num_features, encoding_size)
        tokens = context_size + 2
        self.positional_encoding = PositionalEncoding(encoding_size, tokens)
        self.sa_encoder = pre_norm_transformer(
            encoding_size, mha_num_attention_heads, mha_num_attention_layers, mha_ff_dim_factor
        )
        # Row 0: no mask; row 1: goal token masked. The pooling weights rescale the mean over all
        # tokens so that it becomes the mean over the c+1 observation tokens.
        padding = torch.zeros(2, tokens, dtype=torch.bool)
        padding[1, -1] = True
        self.register_buffer("key_padding", padding, persistent=False)
        self.register_buffer("pool_weights", (~padding).float() * torch.tensor([[1.0], [tokens / (tokens - 1)]]), persistent=False)

    def encode_observations(self, frames: torch.Tensor) -> torch.Tensor:
        """frames (N, 3, H, W) -> observation tokens (N, D)."""
        return self.compress_obs_enc(self.obs_encoder(frames))

    def encode_goals(self, recent: torch.Tensor, goal_img: torch.Tensor) -> torch.Tensor:
        """recent (B, 3*goal_frames, H, W), the newest frames oldest first; goal_img (B, 3, H, W) -> goal tokens (B, D)."""
        return self.compress_goal_enc(self.goal_encoder(torch.cat([recent, goal_img], dim=1)))

    def fuse(self, obs_tokens: torch.Tensor, goal_tokens: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_tokens (B, c+1, D), goal_tokens (B, D), goal_mask (B,) of 0/1 or None -> (B, D)."""
        tokens = self.positional_encoding(torch.cat([obs_tokens, goal_tokens[:, None]], dim=1))
        if goal_mask is None:
            return self.sa_encoder(tokens).mean(dim=1)
        rows = goal_mask.reshape(-1).long()
        encoded = self.sa_encoder(tokens, src_key_padding_mask=self.key_padding[rows])
        return (encoded * self.pool_weights[rows][..., None]).mean(dim=1)

    def forward(self, obs_img: torch.Tensor, goal_img: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.encode(obs_img, goal_img, goal_mask)
