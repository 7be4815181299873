"""Training windows: every episode decoded once into memory, chunks sampled from it.

A window is the observation at frame t and the targets of frames t .. t+H-1 of the same
episode; past the episode's end the last frame's target is repeated and ``valid`` is
False there (the loss skips those steps). Targets are Y = [A; Δq_ci] z-scored, with A the
config's ``target_key`` and Δq_ci = A_hand - q_next_hand (``inputs.compliant_intent``).
Images stay uint8, area-resized once to ``config.image_size`` (100 episodes of 3 × 64²
views are ≈2.5 GB); state and haptics are normalised once, so a batch is a gather.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from haco_bench.data import Dataset, feature_key
from haco_policy.haco.config import INTENT_DIM, HacoConfig
from haco_policy.haco.inputs import (
    OBS_KEYS,
    compliant_intent,
    instruction_ids,
    normalize_inputs,
    resize_views,
)
from haco_policy.haco.normalize import Normalizer, compute_stats


class TrainingWindows:
    """``sample(batch_size, rng, device)`` -> a model batch; ``stats`` for the checkpoint."""

    def __init__(self, dataset: Dataset, config: HacoConfig, progress: bool = False) -> None:
        if dataset.num_episodes == 0:
            raise ValueError(f"dataset {dataset.root} has no episodes to train on")
        self.config = config
        total = len(dataset)
        feats = dataset.features
        shape = lambda key: (total, *feats[key]["shape"])  # noqa: E731
        arrays = {
            name: np.zeros(shape(feature_key(key)), np.float32) for name, key in OBS_KEYS.items()
        }
        arrays["target"] = np.zeros(shape(config.target_key), np.float32)
        arrays["intent"] = np.zeros((total, INTENT_DIM), np.float32)
        arrays["task"] = np.zeros(total, np.int64)
        views = [feature_key(f"images/{c}") for c in config.views]
        if views:
            s = config.image_size
            arrays["images"] = np.zeros((total, len(views), s, s, 3), np.uint8)
        self.end = np.zeros(total, np.int64)  # exclusive end frame of each frame's episode
        task_ids = {t: i for i, t in enumerate(dataset.tasks)}
        start = 0
        for k in tqdm(range(dataset.num_episodes), desc="decode", disable=not progress):
            ep = dataset.episode(k)
            rows = slice(start, start + len(ep["action"]))
            for name, key in OBS_KEYS.items():
                arrays[name][rows] = ep[feature_key(key)]
            arrays["target"][rows] = ep[config.target_key]
            arrays["intent"][rows] = compliant_intent(ep["action"], ep["observation.state_next"])
            arrays["task"][rows] = [task_ids[t] for t in ep["task"]]
            for j, v in enumerate(views):
                arrays["images"][rows, j] = resize_views(ep[v], config.image_size)
            start = rows.stop
            self.end[rows] = start
        self.frames = start
        self.stats = compute_stats({**arrays, "action": arrays["target"]})
        norm = Normalizer(self.stats)
        self.inputs = normalize_inputs(arrays, norm, inplace=True)
        y = [norm.normalize("action", arrays["target"])]
        if config.use_cis:
            y.append(norm.normalize("intent", arrays["intent"]))
        self.target = np.concatenate(y, axis=1).astype(np.float32)  # (N, y_dim)
        self.images = arrays.get("images")  # (N, V, S, S, 3) uint8 or None
        words = np.stack([instruction_ids(t, config.vocab_buckets) for t in dataset.tasks])
        self.instruction = words[arrays["task"]]  # (N, W)

    def __len__(self) -> int:
        return self.frames

    def batch(
        self, frames: np.ndarray, device: str | torch.device = "cpu"
    ) -> dict[str, torch.Tensor]:
        """The windows starting at ``frames`` (B,) as model inputs + ``target``/``valid``."""
        steps = frames[:, None] + np.arange(self.config.horizon)
        end = self.end[frames][:, None]
        valid = steps < end
        steps = np.minimum(steps, end - 1)
        out = {k: v[frames] for k, v in self.inputs.items()}
        out["instruction"] = self.instruction[frames]
        if self.images is not None:
            out["images"] = self.images[frames]
        out["target"], out["valid"] = self.target[steps], valid
        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in out.items()}

    def sample(
        self, batch_size: int, rng: np.random.Generator, device: str | torch.device = "cpu"
    ) -> dict[str, torch.Tensor]:
        """A batch of windows at frames drawn uniformly from every episode."""
        return self.batch(rng.integers(0, self.frames, batch_size), device)
