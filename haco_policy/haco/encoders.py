"""Observation encoders: kinematics-aligned haptics (paper, same name), vision, language, state.

Haptics, per digit i (10 tokens, L thumb..pinky then R thumb..pinky, the pad order of
``sim.constants.PAD_GEOMS``):

    u_τ   = E_τ(τ_{J_i, t-L+1:t}, m_τ)        torque history of the joints on the digit's chain
    u_tac = E_tac(W_{i, t-L+1:t}, D_i, m_tac)  wrench history + deformation map of its pad
    p_i   = E_fuse([u_τ; u_tac], m_τ, m_tac) + e_hand + e_digit
    P     = E_ctx({p_i}; m)                    cross-digit transformer, invalid digits masked

Dropped channels arrive as zeros with mask 0 (the env's ``sensor_dropout``); the encoders
multiply inputs and features by their masks, so a dropped channel contributes nothing but
its mask flag. ``no_coupled_encoding`` replaces the per-digit fusion with separate tokens:
one per pad (tactile) and one per hand (all 22 joint torques), losing the digit-chain
correspondence.

Vision is one small CNN shared by every view, its feature map cells becoming tokens with a
learned view + position embedding; language is a hashed bag of words (no pretrained text
model: nothing downloads, DESIGN §8); the state (130) is one token.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from haco_bench import spaces
from haco_policy.haco.config import N_DIGITS, HacoConfig
from haco_policy.haco.layers import MLP, EncoderBlock, key_bias

WRENCH_DIM = 6


def digit_chains() -> list[list[int]]:
    """Per haptic token (pad order), the indices of its digit's joints among the 44."""
    chains = []
    for side in spaces.SIDES:
        for digit in spaces.DIGITS:
            chains.append(
                [
                    spaces.HAND_JOINT_NAMES.index(f"{side}_{j}")
                    for j in spaces.HAND_JOINTS
                    if j.startswith(digit)
                ]
            )
    return chains


class TorqueChainEncoder(nn.Module):
    """E_τ: each chain joint's L-step torque history embedded (with a joint identity),
    then mask-averaged over the chain into one vector per digit."""

    def __init__(self, history: int, dim: int) -> None:
        super().__init__()
        chains = digit_chains()
        width = max(len(c) for c in chains)
        index = np.zeros((N_DIGITS, width), np.int64)
        slots = np.zeros((N_DIGITS, width), np.float32)
        for i, chain in enumerate(chains):
            index[i, : len(chain)], slots[i, : len(chain)] = chain, 1.0
        self.register_buffer("index", torch.from_numpy(index), persistent=False)
        self.register_buffer("slots", torch.from_numpy(slots), persistent=False)
        self.joint = MLP(history + 1, dim)
        self.identity = nn.Parameter(torch.randn(N_DIGITS, width, dim) * 0.02)
        self.out = nn.Linear(dim, dim)

    def forward(
        self, torque: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """torque (B, L, 44), mask (B, 44) -> features (B, 10, dim), chain validity (B, 10)."""
        t = torque.transpose(1, 2)[:, self.index]  # (B, 10, W, L)
        m = (mask[:, self.index] * self.slots)[..., None]  # (B, 10, W, 1)
        h = (self.joint(torch.cat([t * m, m], dim=-1)) + self.identity) * m
        valid = m.sum(dim=2)  # (B, 10, 1)
        return self.out(h.sum(dim=2) / valid.clamp(min=1.0)), (valid[..., 0] > 0).float()


class TactileEncoder(nn.Module):
    """E_tac: one pad's L-step wrench history and its current deformation map."""

    def __init__(self, history: int, deform_size: int, dim: int) -> None:
        super().__init__()
        self.wrench = MLP(history * WRENCH_DIM, dim)
        cells = ((deform_size - 1) // 2) // 2 + 1  # two stride-2, pad-1, 3x3 convs
        self.deform = nn.Sequential(
            nn.Conv2d(1, 8, 3, stride=2, padding=1),
            nn.GELU(approximate="tanh"),
            nn.Conv2d(8, 16, 3, stride=2, padding=1),
            nn.GELU(approximate="tanh"),
            nn.Flatten(),
            nn.Linear(16 * cells * cells, dim),
        )
        self.out = MLP(2 * dim, dim)

    def forward(
        self, wrench: torch.Tensor, deform: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """wrench (B, 10, L, 6), deform (B, 10, R, R), mask (B, 10) -> (B, 10, dim)."""
        b, n = wrench.shape[:2]
        w = self.wrench(wrench.flatten(2))
        d = self.deform(deform.reshape(b * n, 1, *deform.shape[2:])).view(b, n, -1)
        return self.out(torch.cat([w, d], dim=-1)) * mask[..., None]


class HapticEncoder(nn.Module):
    """Haptic tokens P (B, N, d_model) and their validity (B, N) from the haptic inputs."""

    def __init__(self, config: HacoConfig) -> None:
        super().__init__()
        d, self.cfg = config.d_haptic, config
        self.tactile = (
            TactileEncoder(config.history, config.deform_size, d) if config.use_tactile else None
        )
        if config.no_coupled_encoding:
            self.torque_chain = None
            self.torque_hand = MLP(config.history * spaces.N_HAND, d) if config.use_torque else None
            n_tokens = N_DIGITS + (len(spaces.SIDES) if config.use_torque else 0)
            self.fuse = None
        else:
            self.torque_chain = TorqueChainEncoder(config.history, d) if config.use_torque else None
            self.torque_hand = None
            n_in = d * (config.use_tactile + config.use_torque) + 2
            self.fuse = MLP(n_in, d)
            n_tokens = N_DIGITS
        self.n_tokens = n_tokens
        # identity embeddings: hand and digit per token (paper's e^hand, e^digit); the
        # uncoupled variant's per-hand torque tokens get their own digit slot (index 5).
        hand = [i // len(spaces.DIGITS) for i in range(N_DIGITS)] + list(range(n_tokens - N_DIGITS))
        digit = [i % len(spaces.DIGITS) for i in range(N_DIGITS)] + [len(spaces.DIGITS)] * (
            n_tokens - N_DIGITS
        )
        self.register_buffer("hand_id", torch.tensor(hand), persistent=False)
        self.register_buffer("digit_id", torch.tensor(digit), persistent=False)
        self.hand_emb = nn.Embedding(len(spaces.SIDES), d)
        self.digit_emb = nn.Embedding(len(spaces.DIGITS) + 1, d)
        self.context = nn.ModuleList(
            EncoderBlock(d, config.n_heads) for _ in range(config.haptic_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.proj = nn.Linear(d, config.d_model)

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        m_tac, m_tau = batch["mask_tactile"], batch["mask_torque"]  # (B, 10), (B, 44)
        u_tac = self.tactile(batch["wrench"], batch["deform"], m_tac) if self.tactile else None
        if self.fuse is not None:  # coupled: one token per digit
            parts, flags = [], []
            if u_tac is not None:
                parts.append(u_tac)
                flags.append(m_tac)
            if self.torque_chain is not None:
                u_tau, m_chain = self.torque_chain(batch["torque"], m_tau)
                parts.append(u_tau * m_chain[..., None])
                flags.append(m_chain)
            if len(flags) == 1:  # tactile_only / torque_only: the absent modality's flag is 0
                flags.append(torch.zeros_like(flags[0]))
            tokens = self.fuse(torch.cat([*parts, *(f[..., None] for f in flags)], dim=-1))
            valid = (flags[0] + flags[1]) > 0
        else:  # uncoupled: pad tokens (+ per-hand torque tokens)
            tokens_list, valid_list = [], []
            if u_tac is not None:
                tokens_list.append(u_tac)
                valid_list.append(m_tac > 0)
            else:
                tokens_list.append(
                    torch.zeros(*m_tac.shape, self.cfg.d_haptic, device=m_tac.device)
                )
                valid_list.append(torch.zeros_like(m_tac, dtype=torch.bool))
            if self.torque_hand is not None:
                t = batch["torque"].view(
                    len(m_tau), self.cfg.history, len(spaces.SIDES), spaces.N_HAND
                )
                m = m_tau.view(len(m_tau), 1, len(spaces.SIDES), spaces.N_HAND)
                per_hand = (t * m).permute(0, 2, 1, 3).flatten(2)  # (B, 2, L * 22)
                valid_hand = m[:, 0].amax(dim=-1) > 0
                tokens_list.append(self.torque_hand(per_hand) * valid_hand[..., None])
                valid_list.append(valid_hand)
            tokens, valid = torch.cat(tokens_list, dim=1), torch.cat(valid_list, dim=1)
        x = tokens + self.hand_emb(self.hand_id) + self.digit_emb(self.digit_id)
        bias = key_bias(valid)
        for block in self.context:
            x = block(x, bias)
        return self.proj(self.norm(x)), valid


class VisionEncoder(nn.Module):
    """A small CNN shared across views; each output cell is a token (+ view/position)."""

    def __init__(self, n_views: int, image_size: int, channels: tuple[int, ...], dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in, size = 3, image_size
        for i, c in enumerate((*channels, dim)):
            k = 5 if i == 0 else 3
            layers.append(nn.Conv2d(c_in, c, k, stride=2, padding=k // 2))
            size = (size + 2 * (k // 2) - k) // 2 + 1
            if i < len(channels):
                layers += [nn.GroupNorm(min(8, c), c), nn.GELU(approximate="tanh")]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.pos = nn.Parameter(torch.randn(n_views, size * size, dim) * 0.02)
        self.norm = nn.LayerNorm(dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, V, S, S, 3) uint8 -> tokens (B, V * cells, dim)."""
        b, v = images.shape[:2]
        x = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 127.5 - 1.0
        f = self.net(x).flatten(2).transpose(1, 2)  # (B V, cells, dim)
        return self.norm(f.reshape(b, v, *f.shape[1:]) + self.pos).flatten(1, 2)


class InstructionEncoder(nn.Module):
    """Mean of learned embeddings of the instruction's hashed words (ids from
    ``inputs.instruction_ids``; the pad id is ``buckets``)."""

    def __init__(self, buckets: int, dim: int) -> None:
        super().__init__()
        self.pad = buckets
        self.emb = nn.Embedding(buckets + 1, dim, padding_idx=buckets)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        """ids (B, W) int64 -> one token (B, 1, dim)."""
        keep = (ids != self.pad).float()[..., None]
        return ((self.emb(ids) * keep).sum(1) / keep.sum(1).clamp(min=1.0))[:, None]


class StateEncoder(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.net = MLP(spaces.STATE_DIM, dim)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Normalised state (B, 130) -> one token (B, 1, dim)."""
        return self.net(state)[:, None]
