"""`HacoPolicy`: a trained HACo network behind the `haco_bench.policies.Policy` interface.

``act(obs)`` runs a chunk queue with real-time chunking: it samples a chunk of H = 40
steps, executes ``config.execute_steps`` of them, then replans from the latest observation
with the next ``config.rtc_prefix`` steps of the old chunk as the committed prefix (on a
real robot those run while the new chunk is computed; here they are simply executed
next), so consecutive chunks join without a jump. The first chunk after ``reset()`` has no
prefix. With the defaults (execute 10, prefix 10) every executed action after the first
chunk is one committed 10 steps earlier: a fixed 10–19-step (0.5–1 s) lag between an
observation and the actions it shapes, the price of the paper's asynchronous scheme;
``execute_steps`` 20 halves the replanning cost, a smaller ``rtc_prefix`` (down to 0, no
prefix) shortens the lag. ``predict_chunk(obs)`` is stateless apart from the noise
generator.

Observations are the env's dict, numpy, unbatched. A policy trained with cameras needs
those ``images/<cam>`` keys (a ValueError names the missing ones); one trained without
cameras (``config.cameras == ()``) ignores images, so it runs on envs made with
``cameras=()``. The instruction is not in the observation: it is ``policy.instruction``,
by default the first task the checkpoint was trained on; set it for multi-task models.

With ``config.relative_arm`` the network's EE position channels are offsets from the EE
positions in the observation's state; ``act`` and ``predict_chunk`` add them back, and a
committed prefix is re-expressed against the new observation before it conditions the
next chunk.

With ``config.memory_steps`` the policy keeps the normalised EE positions of every step
since ``reset()`` (as far back as the memory reaches) and gives the network their offsets
``memory_stride`` · k steps back, as training does (``inputs.memory_features``); so ``act``
must see every step. With ``config.contact_memory`` it runs ``contact.ContactMemory``
over every step's observation, as training runs it over an episode's frames.
``predict_chunk`` has no history: its memory is zeros, the start of an episode.

Determinism: ``reset()`` seeds the policy's own noise generator from torch's global RNG,
so ``torch.manual_seed(s)`` before ``reset()`` fixes every chunk that follows.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

import numpy as np
import torch

from haco_bench.spaces import ACTION_DIM, ARM_POS, EE_POS_STATE
from haco_policy.haco.config import HacoConfig
from haco_policy.haco.contact import ContactMemory
from haco_policy.haco.inputs import (
    memory_features,
    normalize_state,
    observation_inputs,
)
from haco_policy.haco.model import HacoModel
from haco_policy.haco.normalize import Normalizer
from haco_policy.haco.rtc import committed_prefix


class PolicyBase:
    """What every learned policy here holds (HACo and the baselines): the model in eval
    mode on its device, the checkpoint's normaliser, the instruction (by default the first
    task trained on), and a noise generator that ``reset`` seeds from torch's global RNG,
    so ``torch.manual_seed(s)`` before ``reset()`` fixes every draw that follows."""

    def __init__(
        self,
        model: torch.nn.Module,
        stats: Mapping[str, np.ndarray],
        *,
        device: str | torch.device = "cpu",
        instruction: str | None = None,
    ) -> None:
        self.config = model.config
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.norm = Normalizer(stats)
        if instruction is None:
            instruction = self.config.instructions[0] if self.config.instructions else ""
        self.instruction = instruction
        self.reset()

    def reset(self) -> None:
        """Reseed the noise generator from torch's global RNG."""
        seed = int(torch.randint(0, 2**62, (1,)).item())
        self._generator = torch.Generator(self.device).manual_seed(seed)


class HacoPolicy(PolicyBase):
    """reset(); act(obs) -> (62,) float32; predict_chunk(obs, prefix=None) -> (H, 62)."""

    config: HacoConfig

    def __init__(
        self,
        model: HacoModel,
        stats: Mapping[str, np.ndarray],
        *,
        device: str | torch.device = "cpu",
        instruction: str | None = None,
    ) -> None:
        self.last_intent: np.ndarray | None = None  # Δq_ci (H, 44) rad of the last chunk
        self.last_plan: np.ndarray | None = None  # the last chunk act() planned, (H, 62)
        super().__init__(model, stats, device=device, instruction=instruction)

    def reset(self) -> None:
        """Empty the chunk queue and reseed the noise generator from torch's global RNG."""
        super().reset()
        self._queue: deque[np.ndarray] = deque()
        self._prefix: tuple[torch.Tensor, np.ndarray] | None = None  # (Y normalised, raw actions)
        self.last_intent = None
        self.last_plan = None
        # memory_steps: the normalised EE positions of every step since reset (as far back
        # as the memory reaches)
        cfg = self.config
        self._history: deque[np.ndarray] = deque(maxlen=cfg.memory_steps * cfg.memory_stride + 1)
        self._contact = ContactMemory() if cfg.contact_memory else None
        self._contact_now: np.ndarray | None = None

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The next action of the current chunk; replans (with the RTC prefix) when it runs out."""
        cfg = self.config
        if cfg.memory_steps:
            self._history.append(normalize_state(obs["state"], self.norm)[EE_POS_STATE])
        if self._contact is not None:
            self._contact_now = self._contact.step(obs["state"], obs["tactile/wrench"])
        if not self._queue:
            memory = None
            if cfg.memory_steps or cfg.contact_memory:  # inputs.memory_dim's order
                parts = []
                if cfg.memory_steps:
                    ee = np.stack(self._history)
                    now = np.array([len(ee) - 1])
                    parts.append(memory_features(ee, now, np.zeros(1, np.int64), cfg)[0])
                if cfg.contact_memory:
                    parts.append(self._contact_now)
                memory = np.concatenate(parts)
            y, actions = self._chunk(obs, self._prefix, memory)
            self.last_plan = actions
            self._queue.extend(actions[: cfg.execute_steps].copy())
            n = cfg.rtc_prefix
            if n:
                self._prefix = (
                    committed_prefix(y, cfg.execute_steps, n),
                    committed_prefix(actions, cfg.execute_steps, n),
                )
        return self._queue.popleft()

    def predict_chunk(
        self, obs: Mapping[str, np.ndarray], prefix: np.ndarray | None = None
    ) -> np.ndarray:
        """A chunk of H actions (H, 62) float32 for ``obs``.

        ``prefix`` (d, 62) raw actions (or (d, 106) actions + Δq_ci) with d <= rtc_max_prefix
        is reproduced exactly as the chunk's first d steps. Given as actions only, the
        prefix's Δq_ci channels are set to their dataset mean (``act`` passes the
        previous chunk's own Δq_ci).
        """
        if prefix is None:
            return self._chunk(obs, None)[1]
        p = np.asarray(prefix, np.float32)
        cfg = self.config
        if p.ndim != 2 or p.shape[1] not in (ACTION_DIM, cfg.y_dim) or len(p) > cfg.rtc_max_prefix:
            raise ValueError(
                f"prefix must be (d, {ACTION_DIM}) or (d, {cfg.y_dim}) with d <= {cfg.rtc_max_prefix}, got {p.shape}"
            )
        y = np.zeros((len(p), cfg.y_dim), np.float32)  # Δq_ci at its mean unless given
        y[:, :ACTION_DIM] = self.norm.normalize("action", p[:, :ACTION_DIM])
        if cfg.y_dim > ACTION_DIM and p.shape[1] == cfg.y_dim:
            y[:, ACTION_DIM:] = self.norm.normalize("intent", p[:, ACTION_DIM:])
        return self._chunk(obs, (torch.from_numpy(y).to(self.device), p[:, :ACTION_DIM]))[1]

    def _chunk(
        self,
        obs: Mapping[str, np.ndarray],
        prefix: tuple[torch.Tensor, np.ndarray] | None,
        memory: np.ndarray | None = None,
    ) -> tuple[torch.Tensor, np.ndarray]:
        """Sample one chunk: (normalised Y (H, y_dim), raw actions (H, 62) float32)."""
        batch = observation_inputs(
            obs, self.config, self.norm, self.instruction, self.device, memory
        )
        ref = None  # relative_arm: the EE positions the chunk's arm targets are offsets from
        if self.config.relative_arm:
            ref = np.asarray(obs["state"], np.float32)[EE_POS_STATE]
            if prefix is not None:  # the committed actions, as offsets from this chunk's ref
                rel = np.array(prefix[1], np.float32)
                rel[:, ARM_POS] -= ref
                y_p = prefix[0].clone()
                y_p[:, :ACTION_DIM] = torch.from_numpy(self.norm.normalize("action", rel)).to(y_p)
                prefix = (y_p, prefix[1])
        p = prefix[0][None] if prefix is not None else None
        with torch.inference_mode():
            y = self.model.sample(batch, self._generator, p)[0]
        out = self.norm.denormalize("action", y[:, :ACTION_DIM]).cpu().numpy().astype(np.float32)
        if ref is not None:
            out[:, ARM_POS] += ref
        if prefix is not None:  # bit-exact: the committed steps are what was committed
            out[: len(prefix[1])] = prefix[1]
        if self.config.y_dim > ACTION_DIM:
            self.last_intent = self.norm.denormalize("intent", y[:, ACTION_DIM:]).cpu().numpy()
        return y, out
