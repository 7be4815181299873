"""Building blocks shared by the encoders, the DiT and CGM: attention, MLP, AdaLN."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

MASKED = -1e9  # additive score of a masked key: a fully masked row stays finite (uniform)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN modulation of a normalised x (DiT): x (1 + scale) + shift."""
    return x * (1 + scale) + shift


def key_bias(valid: torch.Tensor | None) -> torch.Tensor | None:
    """(B, N) bool key validity -> (B, 1, 1, N) additive attention bias (None: all valid)."""
    if valid is None:
        return None
    zero = torch.zeros((), dtype=torch.float32, device=valid.device)
    return torch.where(valid, zero, torch.full_like(zero, MASKED))[:, None, None, :]


class Attention(nn.Module):
    """Multi-head attention; ``kv(ctx)`` projects keys/values once so they can be reused."""

    def __init__(self, dim: int, heads: int, kv_dim: int | None = None) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv_proj = nn.Linear(kv_dim or dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, D) -> (B, heads, N, D/heads)
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def kv(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = self.kv_proj(ctx).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def forward(
        self,
        x: torch.Tensor,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
        bias: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Self-attention over x when ``kv`` is None, else attention to the given keys."""
        k, v = self.kv(x) if kv is None else kv
        q = self._split(self.q(x))
        h = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        b, _, n, _ = h.shape
        return self.out(h.transpose(1, 2).reshape(b, n, -1))


class MLP(nn.Sequential):
    """Linear, GELU, Linear: ``dim_in -> hidden (default dim_out) -> dim_out``."""

    def __init__(self, dim_in: int, dim_out: int, hidden: int | None = None) -> None:
        hidden = hidden or dim_out
        super().__init__(
            nn.Linear(dim_in, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, dim_out)
        )


class EncoderBlock(nn.Module):
    """Pre-LN transformer block (the cross-digit transformer E_ctx)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int = 2) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.mlp = MLP(dim, dim, mlp_ratio * dim)

    def forward(self, x: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), bias=bias)
        return x + self.mlp(self.norm2(x))


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal features of flow times t in [0, 1] (any shape) -> (*t.shape, dim)."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half
    )
    angle = (1000.0 * t.float())[..., None] * freqs  # DiT's 0..1000 timestep scale
    return torch.cat([torch.cos(angle), torch.sin(angle)], dim=-1)
