"""Shared transformer pieces of the NoMaD and ViNT encoders (docs/design.md, "NoMaD encoder", "ViNT")."""

from __future__ import annotations

import math

import torch
from torch import nn


class PositionalEncoding(nn.Module):
    """Sinusoidal positional encoding added to (B, T, D) tokens; sin on even, cos on odd dims.

    The table is a persistent buffer (`pos_enc`, (1, max_len, D)) because the reference checkpoints
    store it.
    """

    def __init__(self, dim: int, max_len: int) -> None:
        super().__init__()
        position = torch.arange(max_len, dtype=torch.float32)[:, None]
        frequency = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
        table = torch.zeros(max_len, dim)
        table[:, 0::2] = torch.sin(position * frequency)
        table[:, 1::2] = torch.cos(position * frequency)
        self.register_buffer("pos_enc", table[None])

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens + self.pos_enc[:, : tokens.shape[1]]


def pre_norm_transformer(dim: int, heads: int, layers: int, ff_factor: int) -> nn.TransformerEncoder:
    """`layers` pre-norm encoder layers (GELU, batch first, no final norm).

    The reference also keeps the template layer as an attribute (`sa_layer`); it never runs, so we do
    not keep it (a parameter without a gradient breaks DDP).
    """
    layer = nn.TransformerEncoderLayer(
        d_model=dim, nhead=heads, dim_feedforward=ff_factor * dim, activation="gelu", batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(layer, num_layers=layers, enable_nested_tensor=False)
