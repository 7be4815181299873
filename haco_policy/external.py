"""Adapters that let policies from other frameworks run under `haco-bench evaluate`.

`LeRobotAdapter` wraps a LeRobot policy (anything with ``reset()`` and
``select_action(batch) -> (1, 62)`` tensor, e.g. ``ACTPolicy`` or ``DiffusionPolicy``
loaded with ``from_pretrained``) as a haco-bench policy: it turns the env observation into
the LeRobot batch of the dataset's feature keys (``observation.state``,
``observation.images.<cam>`` as float CHW in [0, 1], ``observation.tactile.wrench``,
``observation.tactile.deform``, ``observation.torque``, ``observation.masks.*``), each
with a batch dimension, and returns the first action as float32 (62,). LeRobot ≥ 0.4 keeps
normalisation in processor pipelines: pass them as ``preprocess`` / ``postprocess``
(e.g. from ``lerobot.policies.factory.make_pre_post_processors``). A factory module to
evaluate (``haco-bench evaluate --policy my_policy:make``) is shown in the README.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def lerobot_batch(obs: dict[str, np.ndarray], device: str = "cpu") -> dict[str, Any]:
    """The LeRobot batch (batch size 1, torch tensors on ``device``) of an env observation."""
    import torch

    batch: dict[str, Any] = {}
    for key, value in obs.items():
        x = torch.as_tensor(np.asarray(value))
        if key.startswith("images/"):
            x = x.permute(2, 0, 1).float() / 255.0  # HWC uint8 -> CHW float in [0, 1]
        batch["observation." + key.replace("/", ".")] = x.unsqueeze(0).to(device)
    return batch


class LeRobotAdapter:
    """A LeRobot policy behind haco-bench's ``reset()`` / ``act(obs)``."""

    def __init__(
        self,
        policy: Any,
        device: str = "cpu",
        preprocess: Callable[[dict], dict] | None = None,
        postprocess: Callable[[Any], Any] | None = None,
        task: str | None = None,
    ) -> None:
        self.policy, self.device = policy, device
        self.preprocess, self.postprocess, self.task = preprocess, postprocess, task
        if hasattr(policy, "eval"):
            policy.eval()
        if hasattr(policy, "to"):
            policy.to(device)

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        import torch

        batch = lerobot_batch(obs, self.device)
        if self.task is not None:
            batch["task"] = [self.task]
        if self.preprocess is not None:
            batch = self.preprocess(batch)
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        if self.postprocess is not None:
            action = self.postprocess(action)
        return np.asarray(action.detach().cpu().numpy(), dtype=np.float32).reshape(-1)
