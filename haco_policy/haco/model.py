"""The HACo network (paper, Method): encoders, the DiT action expert, CGM, the flow loss.

Output per chunk step: Y = [A (62); Δq_ci (44)], both z-scored with their own stats;
A is the compliant action (``action.nominal`` under ``nominal_no_cis``) and the Δq_ci
channels exist only with CIS. The loss (paper eq. haco_objective) is the flow-matching
velocity error averaged over the valid postfix steps and channels of each part:

    L = mean ||P_act(v_θ - v*)||² + λ_CIS · mean ||P_ci(v_θ - v*)||²,  λ_CIS = 0.5

Where the haptic tokens go depends on the config: CGM after every DiT block (HACo),
appended to the vision/state context (``visuo_haptic_fusion``), appended to the action
tokens (``action_suffix_fusion``), or nowhere (``no_haptics``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from haco_bench.spaces import ACTION_DIM
from haco_policy.haco import flow, rtc
from haco_policy.haco.cgm import ComplianceGatedModulation, HapticContext
from haco_policy.haco.config import HacoConfig
from haco_policy.haco.dit import ActionExpert
from haco_policy.haco.encoders import HapticEncoder, InstructionEncoder, StateEncoder, VisionEncoder
from haco_policy.haco.inputs import memory_dim
from haco_policy.haco.layers import key_bias


@dataclass
class Condition:
    """Everything the velocity field needs from one observation, computed once per chunk."""

    ctx_kv: list  # per DiT block: context keys/values (cross blocks) or None
    ctx_bias: torch.Tensor | None  # context key mask (visuo-haptic fusion)
    haptic: HapticContext | None  # CGM state
    suffix: torch.Tensor | None = None  # action-suffix fusion tokens (B, N, D)
    suffix_bias: torch.Tensor | None = None


class HacoModel(nn.Module):
    """``forward(batch, generator) -> (loss, logs)``; ``sample(batch, generator, prefix)``."""

    def __init__(self, config: HacoConfig) -> None:
        super().__init__()
        self.config = config
        d = config.d_model
        views = config.views
        self.vision = (
            VisionEncoder(len(views), config.image_size, config.cnn_channels, d) if views else None
        )
        self.instruction = InstructionEncoder(config.vocab_buckets, d)
        self.state = StateEncoder(d)
        self.memory = None
        if memory_dim(config):
            self.memory = nn.Linear(memory_dim(config), d)
            nn.init.zeros_(self.memory.weight)  # at initialisation: the model without memory
            nn.init.zeros_(self.memory.bias)
        self.haptic = HapticEncoder(config) if config.use_haptics else None
        self.expert = ActionExpert(config)
        self.cgm = (
            ComplianceGatedModulation(
                d, config.n_heads, config.n_layers, gated=not config.cgm_no_gate
            )
            if config.use_cgm
            else None
        )
        if self.haptic is not None and not config.use_cgm:  # token-type embedding of P
            self.haptic_type = nn.Parameter(torch.randn(self.haptic.n_tokens, d) * 0.02)

    # ------------------------------------------------------------------------ conditioning
    def condition(self, batch: dict[str, torch.Tensor]) -> Condition:
        tokens = [self.vision(batch["images"])] if self.vision is not None else []
        state = self.state(batch["state"])
        if self.memory is not None:
            state = state + self.memory(batch["memory"])[:, None]
        tokens += [self.instruction(batch["instruction"]), state]
        ctx = torch.cat(tokens, dim=1)
        if self.haptic is None:
            return Condition(self.expert.context_kv(ctx), None, None)
        p, valid = self.haptic(batch)  # (B, N, D), (B, N)
        if self.cgm is not None:
            return Condition(self.expert.context_kv(ctx), None, self.cgm.prepare(p, valid))
        p = p + self.haptic_type
        if self.config.visuo_haptic_fusion:
            ones = torch.ones(ctx.shape[:2], dtype=torch.bool, device=ctx.device)
            ctx = torch.cat([ctx, p], dim=1)
            return Condition(
                self.expert.context_kv(ctx), key_bias(torch.cat([ones, valid], 1)), None
            )
        ones = torch.ones(len(p), self.config.horizon, dtype=torch.bool, device=p.device)
        bias = key_bias(torch.cat([ones, valid], dim=1))
        return Condition(self.expert.context_kv(ctx), None, None, suffix=p, suffix_bias=bias)

    def velocity(
        self,
        y: torch.Tensor,
        t: torch.Tensor,
        cond: Condition,
        prefix_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """v_θ(Y_t, t | O): y (B, H, y_dim) at flow time t (B,); the (B, H) prefix tokens
        are clean (time 1)."""
        after = None
        if cond.haptic is not None:
            haptic = cond.haptic
            after = lambda i, x: self.cgm.apply(i, x, haptic)  # noqa: E731
        return self.expert(
            y, t, cond.ctx_kv, prefix_mask, cond.ctx_bias, after, cond.suffix, cond.suffix_bias
        )

    # ----------------------------------------------------------------------------- train
    def forward(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Flow-matching loss with a random clean RTC prefix; ``batch`` holds the inputs plus
        ``target`` (B, H, y_dim) normalised Y and ``valid`` (B, H) bool (inside the episode)."""
        cfg = self.config
        data, valid = batch["target"], batch["valid"]
        b, h = data.shape[:2]
        dev = data.device
        t = flow.sample_time(b, generator, dev)
        noise = flow.sample_noise(data.shape, generator, dev)
        mask = rtc.prefix_mask(rtc.sample_prefix_len(b, cfg.rtc_max_prefix, generator, dev), h)
        y_t = rtc.condition_on_prefix(flow.interpolate(noise, data, t), data, mask)
        if cfg.haptic_dropout and self.haptic is not None:  # drawn last: keeps the stream
            keep = torch.rand(b, generator=generator, device=dev) >= cfg.haptic_dropout
            batch = {**batch, "mask_tactile": batch["mask_tactile"] * keep[:, None],
                     "mask_torque": batch["mask_torque"] * keep[:, None]}  # fmt: skip
        v = self.velocity(y_t, t, self.condition(batch), mask)
        err = (v - flow.target_velocity(noise, data)) ** 2
        w = rtc.loss_weights(mask, valid)
        denom = w.sum().clamp(min=1.0)
        loss_act = (err[..., :ACTION_DIM].mean(-1) * w).sum() / denom
        logs = {"loss_action": float(loss_act.detach())}
        loss = loss_act
        if cfg.use_cis:
            loss_ci = (err[..., ACTION_DIM:].mean(-1) * w).sum() / denom
            loss = loss + cfg.cis_weight * loss_ci
            logs["loss_intent"] = float(loss_ci.detach())
        logs["loss"] = float(loss.detach())
        return loss, logs

    # --------------------------------------------------------------------------- sample
    @torch.no_grad()
    def sample(
        self,
        batch: dict[str, torch.Tensor],
        generator: torch.Generator | None = None,
        prefix: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """A normalised chunk Y (B, H, y_dim); ``prefix`` (B, d, y_dim) is reproduced."""
        cfg = self.config
        cond = self.condition(batch)
        b = len(batch["state"])
        dev = batch["state"].device
        noise = flow.sample_noise((b, cfg.horizon, cfg.y_dim), generator, dev) * cfg.noise_scale
        full = mask = None
        if prefix is not None and prefix.shape[1] > 0:
            d = prefix.shape[1]
            full = torch.zeros_like(noise)
            full[:, :d] = prefix
            mask = rtc.prefix_mask(torch.full((b,), d, device=dev), cfg.horizon)
        velocity = lambda y, t: self.velocity(y, t, cond, mask)  # noqa: E731
        return flow.euler_sample(velocity, noise, cfg.flow_steps, full, mask)
