"""Compliance-gated modulation (CGM; paper, "Compliance Grounding Module"): action tokens
query the haptic tokens.

After DiT block l, with action features Z (B, H, D) and haptic tokens P (B, N, D):

    C = Attn(AdaLN(Z, s), P, P; m)        s = projection of the mask-averaged P
    Z' = Z + tanh(α_l) · C                α_l zero-initialised (``gated=False``: Z + C)

The AdaLN shift and scale come from s, the haptic summary, so the query depends on the
overall contact state (the paper's AdaLN(Z, s); the flow time already shapes Z through
the DiT blocks' own AdaLN). They depend on the observation only, so ``prepare`` computes
them once per chunk together with the haptic keys/values. Because α_l starts at 0 the
module is exactly the identity at initialisation (Z + 0·C == Z for finite C): a freshly
built HACo computes what its no-haptics counterpart computes, and haptics enter only as
the gates learn to open. C is also zeroed for a sample with no valid haptic token at all
(every sensor dropped), where the masked attention would otherwise average junk.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from haco_policy.haco.layers import Attention, key_bias, modulate


class CGMLayer(nn.Module):
    """One gated haptic cross-attention after one DiT block."""

    def __init__(self, dim: int, heads: int, gated: bool = True) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.ada = nn.Linear(dim, 2 * dim)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)
        self.attn = Attention(dim, heads)
        self.alpha = nn.Parameter(torch.zeros(1)) if gated else None

    def forward(self, z: torch.Tensor, ctx: HapticContext, i: int) -> torch.Tensor:
        """z (B, H, D) -> z + gate · Attn(AdaLN(z, s), P) with layer i's cached P keys."""
        shift, scale = ctx.modulation[i]
        c = self.attn(modulate(self.norm(z), shift, scale), ctx.kv[i], ctx.bias)
        if ctx.any_valid is not None:
            c = c * ctx.any_valid
        return z + (torch.tanh(self.alpha) * c if self.alpha is not None else c)


@dataclass
class HapticContext:
    """Per-observation CGM state, computed once and reused by every Euler step."""

    kv: list[tuple[torch.Tensor, torch.Tensor]]  # per layer: haptic keys and values
    modulation: list[tuple[torch.Tensor, torch.Tensor]]  # per layer: AdaLN shift, scale (B, 1, D)
    bias: torch.Tensor  # (B, 1, 1, N) additive key mask
    any_valid: torch.Tensor | None  # (B, 1, 1) 1 where some token is valid; None: all are


class ComplianceGatedModulation(nn.Module):
    """The CGM stack: one ``CGMLayer`` per DiT block and the haptic-summary projection."""

    def __init__(self, dim: int, heads: int, n_layers: int, gated: bool = True) -> None:
        super().__init__()
        self.layers = nn.ModuleList(CGMLayer(dim, heads, gated) for _ in range(n_layers))
        self.summary = nn.Linear(dim, dim)

    def prepare(self, haptic: torch.Tensor, valid: torch.Tensor) -> HapticContext:
        """Haptic tokens (B, N, D) and validity (B, N) -> what every Euler step reuses."""
        w = valid.float()[..., None]
        pooled = (haptic * w).sum(1) / w.sum(1).clamp(min=1.0)
        s = F.silu(self.summary(pooled)[:, None])  # (B, 1, D)
        some = w.sum(1) > 0  # (B, 1)
        any_valid = None if bool(some.all()) else some.float()[:, None]
        return HapticContext(
            kv=[layer.attn.kv(haptic) for layer in self.layers],
            modulation=[tuple(layer.ada(s).chunk(2, dim=-1)) for layer in self.layers],
            bias=key_bias(valid),
            any_valid=any_valid,
        )

    def apply(self, i: int, z: torch.Tensor, ctx: HapticContext) -> torch.Tensor:
        """CGM after DiT block i on the action features z (B, H, D)."""
        return self.layers[i](z, ctx, i)

    def gates(self) -> list[float]:
        """tanh(α_l) per layer (1.0 each when ungated): how much each layer uses haptics."""
        return [
            float(torch.tanh(g.alpha.detach())) if g.alpha is not None else 1.0 for g in self.layers
        ]
