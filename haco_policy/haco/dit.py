"""The action expert: a DiT over the H action tokens of a flow-matching chunk.

Each token is one chunk step's Y (action, and Δq_ci with CIS) embedded with a learned
step position. Blocks alternate cross-attention to the vision/language/state tokens (even
blocks) and self-attention over the action tokens (odd blocks), as in GR00T N1's action
head; every block is AdaLN-Zero conditioned on the token's flow time: 1 on the RTC prefix
(clean), the sample's t elsewhere. With only those two times per sample, the time
embedding and every AdaLN modulation are computed for two rows (B, 2, ·) — [postfix,
prefix] — and picked per token with the prefix mask (``per_token``), not once per token.
``after_block(i, x)`` is where CGM plugs in (paper eq. compliance_grounding).
Optional ``suffix`` tokens (the action-suffix fusion ablation) ride along in the sequence
at the postfix time and are dropped at the output.

The output adds a learned, flow-time-dependent per-channel multiple of Y itself (a skip
in the spirit of EDM's c_skip, zero at init): the optimal velocity is mostly
(E[Y_1 | Y_t] - Y_t) / (1 - t), and without the skip the d_model-wide tokens would have to
carry all y_dim = 106 noise channels through the network (a bottleneck at small widths).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from haco_policy.haco.config import HacoConfig
from haco_policy.haco.layers import MLP, Attention, modulate, timestep_embedding

AfterBlock = Callable[[int, torch.Tensor], torch.Tensor]


def per_token(rows: torch.Tensor, prefix_mask: torch.Tensor | None) -> torch.Tensor:
    """(B, 2, C) values for [postfix, prefix] -> (B, N, C) per token ((B, 1, C) if no prefix)."""
    if prefix_mask is None:
        return rows[:, :1]
    return torch.where(prefix_mask[..., None], rows[:, 1:], rows[:, :1])


class DiTBlock(nn.Module):
    """AdaLN-Zero block: attention (cross or self) then MLP, each gated by the condition."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, cross: bool) -> None:
        super().__init__()
        self.cross = cross
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.mlp = MLP(dim, dim, mlp_ratio * dim)
        self.ada = nn.Linear(dim, 6 * dim)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(
        self,
        x: torch.Tensor,
        c2: torch.Tensor,
        prefix_mask: torch.Tensor | None,
        kv: tuple[torch.Tensor, torch.Tensor] | None,
        bias: torch.Tensor | None,
    ) -> torch.Tensor:
        """x (B, N, D); silu'd time condition c2 (B, 2, D) and the (B, N) prefix mask;
        kv/bias: context keys (cross) or the self-attention key mask."""
        mods = per_token(self.ada(c2), prefix_mask)
        sh1, sc1, g1, sh2, sc2, g2 = mods.chunk(6, dim=-1)
        h = modulate(self.norm1(x), sh1, sc1)
        x = x + g1 * self.attn(h, kv if self.cross else None, bias)
        return x + g2 * self.mlp(modulate(self.norm2(x), sh2, sc2))


class ActionExpert(nn.Module):
    """v_θ(Y_t, t, context): the flow velocity of a chunk (B, H, y_dim)."""

    def __init__(self, config: HacoConfig) -> None:
        super().__init__()
        d = config.d_model
        self.dim = d
        self.inp = nn.Linear(config.y_dim, d)
        self.pos = nn.Parameter(torch.randn(config.horizon, d) * 0.02)
        self.time = MLP(d, d)
        self.blocks = nn.ModuleList(
            DiTBlock(d, config.n_heads, config.mlp_ratio, cross=i % 2 == 0)
            for i in range(config.n_layers)
        )
        self.norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Linear(d, 2 * d)
        nn.init.zeros_(self.final_ada.weight)
        nn.init.zeros_(self.final_ada.bias)
        self.out = nn.Linear(d, config.y_dim)
        self.skip = nn.Linear(d, config.y_dim)  # per-channel multiple of Y_t, from the time
        nn.init.zeros_(self.skip.weight)
        nn.init.zeros_(self.skip.bias)

    def time_condition(self, t: torch.Tensor) -> torch.Tensor:
        """Flow times t (B,) -> condition rows (B, 2, D) for [time t, time 1 (prefix)]."""
        times = torch.stack([t, torch.ones_like(t)], dim=1)
        return self.time(timestep_embedding(times, self.dim))

    def context_kv(self, ctx: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor] | None]:
        """Keys/values of the context tokens per cross-attention block (computed once per
        observation, reused over the Euler steps)."""
        return [b.attn.kv(ctx) if b.cross else None for b in self.blocks]

    def forward(
        self,
        y: torch.Tensor,
        t: torch.Tensor,
        ctx_kv: list[tuple[torch.Tensor, torch.Tensor] | None],
        prefix_mask: torch.Tensor | None = None,
        ctx_bias: torch.Tensor | None = None,
        after_block: AfterBlock | None = None,
        suffix: torch.Tensor | None = None,
        suffix_bias: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """y (B, H, y_dim) at flow time t (B,), prefix tokens (B, H) at time 1 ->
        velocity (B, H, y_dim)."""
        h = y.shape[1]
        x = self.inp(y) + self.pos
        c2 = F.silu(self.time_condition(t))  # every AdaLN reads silu(c), DiT style
        mask = prefix_mask
        if suffix is not None:  # suffix tokens take the postfix flow time
            x = torch.cat([x, suffix], dim=1)
            if mask is not None:
                mask = torch.cat(
                    [mask, torch.zeros_like(mask[:, :1]).expand(-1, suffix.shape[1])], 1
                )
        for i, block in enumerate(self.blocks):
            x = block(x, c2, mask, ctx_kv[i], ctx_bias if block.cross else suffix_bias)
            if after_block is not None:
                x = after_block(i, x)
        shift, scale = per_token(self.final_ada(c2), prefix_mask).chunk(2, dim=-1)
        out = self.out(modulate(self.norm(x[:, :h]), shift, scale))
        return out + per_token(self.skip(c2), prefix_mask) * y
