"""Normalisation statistics, computed from the training data and stored in the checkpoint.

Every channel is z-scored, ``(x - mean) / std``, with a floor on std so a channel that
never moved in the data (a joint the task never uses) cannot blow up at evaluation.
Stats, by name (flat keys ``<name>.mean`` / ``<name>.std``):

* ``state`` (130), ``action`` (62: the learned target, compliant or nominal),
  ``intent`` (44: Δq_ci = q_cmp_hand - q_next_hand, its own stats as in the paper);
* ``wrench`` (6 channels, over pads and history), ``deform`` (one scalar, mm),
  ``torque`` (44 joints, over history), each over valid (unmasked) readings only.

Images are not z-scored (the CNN maps uint8 to [-1, 1] and normalises with GroupNorm).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

STD_FLOOR = {
    "state": 1e-3, "action": 1e-3, "intent": 1e-4,
    "wrench": 1e-2, "deform": 1e-3, "torque": 1e-3,
}  # fmt: skip
STAT_NAMES = tuple(f"{name}.{s}" for name in STD_FLOOR for s in ("mean", "std"))

Stats = dict[str, np.ndarray]


def moments(
    x: np.ndarray, weight: np.ndarray | None = None, chunk: int = 2048
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of the last axis's channels of x (N, ..., C) over every other axis,
    each reading weighted by ``weight`` (broadcastable to x; 0 = masked). Accumulated in
    float64 over chunks of frames, so no full-size float64 copy is ever made."""
    s0, s1, s2 = (np.zeros(x.shape[-1]) for _ in range(3))
    axes = tuple(range(x.ndim - 1))
    for i in range(0, len(x), chunk):
        xs = x[i : i + chunk].astype(np.float64)
        ws = np.ones([1] * x.ndim) if weight is None else weight[i : i + chunk].astype(np.float64)
        ws = np.broadcast_to(ws, xs.shape)
        s0 += ws.sum(axes)
        s1 += (ws * xs).sum(axes)
        s2 += (ws * xs * xs).sum(axes)
    n = np.maximum(s0, 1.0)
    mean = s1 / n
    return mean, np.sqrt(np.maximum(s2 / n - mean**2, 0.0))


def compute_stats(arrays: Mapping[str, np.ndarray]) -> Stats:
    """Stats from stacked frames: ``state`` (N, 130), ``action`` (N, 62), ``intent`` (N, 44),
    ``wrench`` (N, 10, L, 6), ``deform`` (N, 10, R, R), ``torque`` (N, L, 44) and the masks
    ``mask_tactile`` (N, 10), ``mask_torque`` (N, 44)."""
    pads = arrays["mask_tactile"][:, :, None, None]  # (N, 10, 1, 1)
    out = {name: moments(arrays[name]) for name in ("state", "action", "intent")}
    out["wrench"] = moments(arrays["wrench"], pads)
    deform = arrays["deform"]
    out["deform"] = moments(deform.reshape(*deform.shape[:2], -1, 1), pads)  # one scalar
    out["torque"] = moments(arrays["torque"], arrays["mask_torque"][:, None, :])
    stats: Stats = {}
    for name, (mean, std) in out.items():
        stats[f"{name}.mean"] = np.asarray(mean, np.float32).reshape(-1)
        stats[f"{name}.std"] = np.maximum(np.asarray(std, np.float32), STD_FLOOR[name]).reshape(-1)
    return stats


class Normalizer:
    """z-scoring with a checkpoint's stats, for numpy arrays and torch tensors."""

    def __init__(self, stats: Mapping[str, np.ndarray]) -> None:
        missing = [k for k in STAT_NAMES if k not in stats]
        if missing:
            raise KeyError(f"normalisation stats lack {missing}")
        self.stats = {k: np.asarray(stats[k], np.float32) for k in STAT_NAMES}
        self._torch: dict[tuple[str, str], torch.Tensor] = {}

    def _get(self, key: str, like):
        if isinstance(like, torch.Tensor):
            cache = (key, str(like.device))
            if cache not in self._torch:
                self._torch[cache] = torch.from_numpy(self.stats[key]).to(like.device)
            return self._torch[cache]
        return self.stats[key]

    def normalize(self, name: str, x, inplace: bool = False):
        """(x - mean) / std; ``inplace`` overwrites a float32 numpy x (saves a copy)."""
        if inplace:
            x -= self.stats[f"{name}.mean"]
            x /= self.stats[f"{name}.std"]
            return x
        return (x - self._get(f"{name}.mean", x)) / self._get(f"{name}.std", x)

    def denormalize(self, name: str, x):
        return x * self._get(f"{name}.std", x) + self._get(f"{name}.mean", x)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v.copy()) for k, v in self.stats.items()}
