"""Training windows: every episode decoded once into memory, chunks sampled from it.

A window is the observation at frame t and the targets of frames t .. t+H-1 of the same
episode; past the episode's end the last frame's target is repeated and ``valid`` is
False there (the loss skips those steps). Targets are Y = [A; Δq_ci] z-scored, with A the
config's ``target_key`` and Δq_ci = A_hand - q_next_hand (``inputs.compliant_intent``); in a
DART-style dataset the hand command is the executed one (``action.executed``), since the
disturbance is not the operator's intent.
Images stay uint8, area-resized once to ``config.image_size`` (100 episodes of 3 × 64²
views are ≈2.5 GB); state and haptics are normalised once, so a batch is a gather.

With ``config.relative_arm`` the EE position targets of a window are offsets from the EE
positions in the state at its first frame, z-scored with the stats of those offsets
(``offset_moments``); the stored targets hold the absolute positions under those stats and
``batch`` subtracts the window start's reference, so a batch is still one gather.

Two extras serve the baselines (configs that declare them; 0 for HACo): with
``future_tactile`` F the batch holds ``future_wrench`` (B, F, 10, 6), the newest wrench
reading of frames t+1 .. t+F (normalised, masked; ``future_valid`` (B, F) False past the
episode's end), ViTacFormer's future tactile; with ``later_offsets`` K it holds
``offset`` (B,) drawn from U{0..K-1} (clamped to the episode) and the haptic and state
inputs of frame t + offset under ``later.<name>``, what T-Rex's fast expert sees while
the chunk planned at t runs.

Windows are drawn uniformly over frames, or with ``decision_weight`` K > 1 the
*decision windows* are drawn K times as often: those whose chunk contains a change of
the operator's nominal hand targets (``action.nominal``), i.e. a grasp, a release or a
regrasp. Such switches are rare (in UnscrewCap the right hand keeps one pose through
every press-and-turn cycle and changes it only to lift the cap off, once per episode),
yet every episode's outcome turns on them.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from haco_bench.data import Dataset, DatasetUnion, feature_key
from haco_bench.data.features import EXECUTED_KEY
from haco_bench.spaces import ARM_POS, EE_POS_STATE, HAND_ACTION
from haco_policy.haco import window_cache
from haco_policy.haco.config import INTENT_DIM, HacoConfig
from haco_policy.haco.contact import contact_features
from haco_policy.haco.inputs import (
    CONTACT_DIM,
    OBS_KEYS,
    compliant_intent,
    instruction_ids,
    memory_features,
    normalize_inputs,
    resize_views,
)
from haco_policy.haco.normalize import STD_FLOOR, Normalizer, compute_stats, moments

HAND_EPS = 1e-6  # rad: nominal hand targets closer than this are the same pose


class TrainingWindows:
    """``sample(batch_size, rng, device)`` -> a model batch; ``stats`` for the checkpoint."""

    def __init__(
        self,
        dataset: Dataset | DatasetUnion,
        config: HacoConfig,
        progress: bool = False,
        decision_weight: float = 1.0,
    ) -> None:
        if dataset.num_episodes == 0:
            raise ValueError(f"dataset {dataset.root} has no episodes to train on")
        if not decision_weight >= 1.0:
            raise ValueError(f"decision_weight must be >= 1, got {decision_weight!r}")
        self.config = config
        cache = window_cache.cache_dir(dataset, config, decision_weight)
        cached = window_cache.load(cache)
        if cached is not None:  # decoded before, from the same data by the same code
            self.__dict__.update(cached)
            return
        self._decode(dataset, config, progress, decision_weight)
        window_cache.save(cache, self._state())

    STATE = ("frames", "end", "stats", "ref", "inputs", "target", "images", "instruction",
             "decision", "decision_weight", "decision_share", "_cdf")  # fmt: skip

    def _state(self) -> dict:
        """What decoding made (`window_cache` keeps it)."""
        return {k: getattr(self, k) for k in self.STATE}

    def _decode(self, dataset, config, progress: bool, decision_weight: float) -> None:
        total = len(dataset)
        feats = dataset.features
        shape = lambda key: (total, *feats[key]["shape"])  # noqa: E731
        arrays = {
            name: np.zeros(shape(feature_key(key)), np.float32) for name, key in OBS_KEYS.items()
        }
        arrays["target"] = np.zeros(shape(config.target_key), np.float32)
        arrays["intent"] = np.zeros((total, INTENT_DIM), np.float32)
        arrays["task"] = np.zeros(total, np.int64)
        hand_change = np.zeros(total, bool)  # the nominal hand targets change after frame t
        contact = np.zeros((total, CONTACT_DIM * config.contact_memory), np.float32)
        views = [feature_key(f"images/{c}") for c in config.views]
        if views:
            s = config.image_size
            arrays["images"] = np.zeros((total, len(views), s, s, 3), np.uint8)
        self.end = np.zeros(total, np.int64)  # exclusive end frame of each frame's episode
        start_of = np.zeros(total, np.int64)  # first frame of each frame's episode
        task_ids = {t: i for i, t in enumerate(dataset.tasks)}
        start = 0
        for k in tqdm(range(dataset.num_episodes), desc="decode", disable=not progress):
            ep = dataset.episode(k)
            rows = slice(start, start + len(ep["action"]))
            for name, key in OBS_KEYS.items():
                arrays[name][rows] = ep[feature_key(key)]
            if config.contact_memory:  # from the raw observations, as a rollout reads them
                contact[rows] = contact_features(arrays["state"][rows], arrays["wrench"][rows])
            arrays["target"][rows] = ep[config.target_key]
            executed = ep.get(EXECUTED_KEY, ep["action"])  # DART data: the command run
            arrays["intent"][rows] = compliant_intent(executed, ep["observation.state_next"])
            arrays["task"][rows] = [task_ids[t] for t in ep["task"]]
            if decision_weight > 1.0:
                hand = ep["action.nominal"][:, HAND_ACTION]
                hand_change[rows.start : rows.stop - 1] = (
                    np.abs(np.diff(hand, axis=0)).max(axis=1) > HAND_EPS
                )
            for j, v in enumerate(views):
                arrays["images"][rows, j] = resize_views(ep[v], config.image_size)
            start_of[rows] = rows.start
            start = rows.stop
            self.end[rows] = start
        self.frames = start
        self.stats = compute_stats({**arrays, "action": arrays["target"]})
        self.ref = None  # relative_arm: observed EE positions / their target std, (N, 6)
        if config.relative_arm:
            ref = arrays["state"][:, EE_POS_STATE].copy()  # before the state is normalised
            mean, std = offset_moments(arrays["target"][:, ARM_POS], ref, self.end, config.horizon)
            self.stats["action.mean"][ARM_POS] = mean
            self.stats["action.std"][ARM_POS] = np.maximum(std, STD_FLOOR["action"])
            self.ref = (ref / self.stats["action.std"][ARM_POS]).astype(np.float32)
        norm = Normalizer(self.stats)
        self.inputs = normalize_inputs(arrays, norm, inplace=True)
        if config.memory_steps or config.contact_memory:  # inputs.memory_dim's order
            parts = []
            if config.memory_steps:
                ee = self.inputs["state"][:, EE_POS_STATE]
                parts.append(memory_features(ee, np.arange(total), start_of, config))
            if config.contact_memory:
                parts.append(contact)
            self.inputs["memory"] = np.concatenate(parts, axis=1)
        # with relative_arm the arm channels hold (A - mean) / std of the offset stats here;
        # batch() subtracts the window start's ref to make them z-scored offsets
        y = [norm.normalize("action", arrays["target"])]
        if config.use_cis:
            y.append(norm.normalize("intent", arrays["intent"]))
        self.target = np.concatenate(y, axis=1).astype(np.float32)  # (N, y_dim)
        self.images = arrays.get("images")  # (N, V, S, S, 3) uint8 or None
        words = np.stack([instruction_ids(t, config.vocab_buckets) for t in dataset.tasks])
        self.instruction = words[arrays["task"]]  # (N, W)
        self.decision = decision_windows(hand_change, self.end, config.horizon)
        self.decision_weight = float(decision_weight)
        # the fraction of sampled windows that are decision windows
        self.decision_share = float(self.decision.mean())
        self._cdf = None  # cumulative sampling distribution, None: uniform
        if decision_weight > 1.0 and self.decision.any():
            w = np.where(self.decision, self.decision_weight, 1.0)
            self._cdf = np.cumsum(w) / w.sum()
            self.decision_share = float(w[self.decision].sum() / w.sum())

    def __len__(self) -> int:
        return self.frames

    def batch(
        self,
        frames: np.ndarray,
        device: str | torch.device = "cpu",
        offsets: np.ndarray | None = None,
    ) -> dict[str, torch.Tensor]:
        """The windows starting at ``frames`` (B,) as model inputs + ``target``/``valid``
        (and the extras the config asks for; ``offsets`` (B,) for ``later_offsets``)."""
        steps = frames[:, None] + np.arange(self.config.horizon)
        end = self.end[frames][:, None]
        valid = steps < end
        steps = np.minimum(steps, end - 1)
        out = {k: v[frames] for k, v in self.inputs.items()}
        out["instruction"] = self.instruction[frames]
        if self.images is not None:
            out["images"] = self.images[frames]
        out["target"], out["valid"] = self.target[steps], valid
        if self.ref is not None:
            out["target"][..., ARM_POS] -= self.ref[frames][:, None]
        future = getattr(self.config, "future_tactile", 0)
        if future:
            ahead = frames[:, None] + np.arange(1, future + 1)
            out["future_valid"] = ahead < end
            out["future_wrench"] = self.inputs["wrench"][np.minimum(ahead, end - 1), :, -1]
        if offsets is not None:
            offsets = np.minimum(offsets, self.end[frames] - 1 - frames)
            out["offset"] = offsets
            for k in OBS_KEYS:
                out[f"later.{k}"] = self.inputs[k][frames + offsets]
        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in out.items()}

    def sample(
        self, batch_size: int, rng: np.random.Generator, device: str | torch.device = "cpu"
    ) -> dict[str, torch.Tensor]:
        """A batch of windows at frames drawn from every episode: uniformly, or with the
        decision windows ``decision_weight`` times as likely."""
        if self._cdf is None:
            frames = rng.integers(0, self.frames, batch_size)
        else:
            frames = np.searchsorted(self._cdf, rng.random(batch_size), side="right")
            frames = np.minimum(frames, self.frames - 1)
        later = getattr(self.config, "later_offsets", 0)
        offsets = rng.integers(0, later, batch_size) if later else None
        return self.batch(frames, device, offsets)


def offset_moments(
    target: np.ndarray, ref: np.ndarray, end: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (C,) of ``target[t + k] - ref[t]`` over every frame t and chunk step
    k < ``horizon`` inside t's episode: the stats of a chunk's targets taken relative to
    a reference observed at its start (``relative_arm``). ``target``, ``ref``: (N, C)."""
    t = np.arange(len(target))[:, None]
    steps = t + np.arange(horizon)
    inside = steps < end[:, None]
    offsets = target[np.minimum(steps, end[:, None] - 1)] - ref[:, None]  # (N, H, C)
    return moments(offsets, inside[..., None])


def decision_windows(hand_change: np.ndarray, end: np.ndarray, horizon: int) -> np.ndarray:
    """(N,) bool: the window at frame t holds a hand-target change, i.e. ``hand_change[s]``
    (the targets of frames s and s + 1 differ) for some s in t .. t + H - 2 inside t's
    episode (``end`` is each frame's exclusive episode end)."""
    n = len(hand_change)
    t = np.arange(n)
    last = np.minimum(t + horizon - 1, end - 1)  # a change needs frames s and s + 1 in the window
    counts = np.r_[0, np.cumsum(hand_change)]
    return counts[last] - counts[t] > 0
