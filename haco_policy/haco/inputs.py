"""From env observations or dataset frames to the model's input tensors (one path for both).

Model inputs (leading batch dim B): ``images`` (B, V, S, S, 3) uint8 (views in
``config.views`` order, area-resized to ``config.image_size``; absent when the config has
no camera), ``state`` (B, 130), ``wrench`` (B, 10, L, 6), ``deform`` (B, 10, R, R),
``torque`` (B, L, 44): z-scored (the state clipped to ±10 σ), haptics multiplied by their
masks; ``mask_tactile``
(B, 10), ``mask_torque`` (B, 44); ``instruction`` (B, W) hashed word ids.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F

from haco_bench.spaces import EE_POS_STATE, HAND_ACTION, HAND_Q_STATE
from haco_policy.haco.config import HacoConfig
from haco_policy.haco.normalize import Normalizer

# model input name -> env observation key (dataset key: "observation." + key with "/" -> ".")
OBS_KEYS = {
    "state": "state",
    "wrench": "tactile/wrench",
    "deform": "tactile/deform",
    "torque": "torque",
    "mask_tactile": "masks/tactile",
    "mask_torque": "masks/torque",
}
# ``relative_arm`` configs learn the EE position targets (ARM_POS, inside the action)
# relative to the observed EE positions (state[EE_POS_STATE]) at the chunk's start.
MAX_WORDS = 32
MEMORY_DIM = len(EE_POS_STATE)  # features per memory sample: both EE positions (normalised)
CONTACT_DIM = 26  # contact-memory features (haco_policy.haco.contact), 13 per hand
STATE_CLIP = 10.0  # |z| bound of the normalised state


def compliant_intent(action: np.ndarray, state_next: np.ndarray) -> np.ndarray:
    """Δq_ci (…, 44) = commanded hand q minus the hand q observed after the step (rad).

    The paper's q_cmp_t - q_obs_t, with q_obs the state the command produced (recorded as
    ``observation.state_next``, DESIGN §6): under sustained contact this offset is what
    the servo holds against the object, i.e. the force-regulating part of the command.
    """
    return action[..., HAND_ACTION] - state_next[..., HAND_Q_STATE]


def instruction_ids(text: str, buckets: int, max_words: int = MAX_WORDS) -> np.ndarray:
    """Lower-cased words hashed (crc32, stable across runs) into ``buckets``; pad = buckets."""
    words = re.findall(r"[a-z0-9]+", text.lower())[:max_words]
    ids = np.full(max_words, buckets, np.int64)
    ids[: len(words)] = [zlib.crc32(w.encode()) % buckets for w in words]
    return ids


def resize_views(images: np.ndarray, size: int) -> np.ndarray:
    """(…, H, W, 3) uint8 -> (…, size, size, 3) uint8 by area averaging (rounded)."""
    h, w = images.shape[-3:-1]
    if (h, w) == (size, size):
        return images
    if h % size == 0 and w % size == 0 and (h // size) * (w // size) <= 256:
        fh, fw = h // size, w // size  # exact integer block mean (sums of strided views)
        acc = np.zeros((*images.shape[:-3], size, size, 3), np.uint32)
        for i in range(fh):
            for j in range(fw):
                acc += images[..., i::fh, j::fw, :]
        n = fh * fw
        return ((acc + n // 2) // n).astype(np.uint8)
    lead = images.shape[:-3]
    t = torch.from_numpy(np.ascontiguousarray(images.reshape(-1, h, w, 3)))
    t = F.interpolate(t.permute(0, 3, 1, 2).float(), size=(size, size), mode="area")
    x = t.permute(0, 2, 3, 1).numpy().reshape(*lead, size, size, 3)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def normalize_inputs(
    arrays: Mapping[str, np.ndarray], norm: Normalizer, inplace: bool = False
) -> dict[str, np.ndarray]:
    """z-score state and haptics (any leading dims), clip the state to ±STATE_CLIP and zero
    the masked haptic channels; ``inplace`` overwrites the given float32 arrays."""
    m_tac = arrays["mask_tactile"].astype(np.float32)
    m_tau = arrays["mask_torque"].astype(np.float32)
    masks = {
        "wrench": m_tac[..., None, None],
        "deform": m_tac[..., None, None],
        "torque": m_tau[..., None, :],
    }
    out = {"mask_tactile": m_tac, "mask_torque": m_tau}
    out["state"] = normalize_state(arrays["state"], norm, inplace=inplace)
    for name in ("wrench", "deform", "torque"):
        x = arrays[name] if inplace else np.array(arrays[name], dtype=np.float32)
        norm.normalize(name, x, inplace=True)
        x *= masks[name]
        out[name] = x
    return out


def normalize_state(state: np.ndarray, norm: Normalizer, inplace: bool = False) -> np.ndarray:
    """The state as the network sees it: z-scored and clipped to ±STATE_CLIP (joint-velocity
    spikes at impacts reach 100+ σ; keep them bounded); ``inplace`` for a float32 array."""
    x = state if inplace else np.array(state, dtype=np.float32)
    norm.normalize("state", x, inplace=True)
    return np.clip(x, -STATE_CLIP, STATE_CLIP, out=x)


def memory_dim(config: HacoConfig) -> int:
    """Width of the ``memory`` input: the EE memory, then the contact memory."""
    return MEMORY_DIM * config.memory_steps + CONTACT_DIM * config.contact_memory


def memory_features(
    ee: np.ndarray, index: np.ndarray, start: np.ndarray, config: HacoConfig
) -> np.ndarray:
    """(B, MEMORY_DIM · memory_steps) float32: for each frame ``index`` (B,) of the
    normalised EE positions ``ee`` (N, MEMORY_DIM), the positions ``memory_stride`` ·
    k steps back (k = 1 … memory_steps, clamped to the frame's episode ``start`` (B,))
    minus its own. One path for training windows and for a policy's step history."""
    k = np.arange(1, config.memory_steps + 1) * config.memory_stride
    past = np.maximum(index[:, None] - k, start[:, None])  # (B, n)
    return (ee[past] - ee[index][:, None]).reshape(len(index), -1).astype(np.float32)


def observation_inputs(
    obs: Mapping[str, np.ndarray],
    config: HacoConfig,
    norm: Normalizer,
    instruction: str,
    device,
    memory: np.ndarray | None = None,
) -> dict[str, torch.Tensor]:
    """One unbatched env observation -> model inputs with batch 1.

    ``memory`` (``memory_dim(config)``,): the config's memory features of this step
    (``memory_features`` over the policy's history, then its ``contact.ContactMemory``);
    zeros (no past) when not given.

    A config trained with cameras needs ``images/<cam>`` for each of its views (ValueError
    naming the missing ones); one trained without cameras ignores any images it is given.
    """
    missing = [k for k in OBS_KEYS.values() if k not in obs]
    views = [f"images/{c}" for c in config.views]
    missing += [k for k in views if k not in obs]
    if missing:
        hint = (
            " (make the env with the cameras the policy was trained with)"
            if any(k.startswith("images/") for k in missing)
            else ""
        )
        raise ValueError(f"observation lacks {missing}{hint}; it has {sorted(obs)}")
    arrays = {name: np.asarray(obs[key])[None] for name, key in OBS_KEYS.items()}
    out = {k: torch.from_numpy(v).to(device) for k, v in normalize_inputs(arrays, norm).items()}
    if views:
        imgs = np.stack(
            [resize_views(np.asarray(obs[k], np.uint8), config.image_size) for k in views]
        )
        out["images"] = torch.from_numpy(imgs[None]).to(device)
    ids = instruction_ids(instruction, config.vocab_buckets)
    out["instruction"] = torch.from_numpy(ids[None]).to(device)
    n = memory_dim(config)
    if n:
        mem = np.zeros(n, np.float32) if memory is None else np.asarray(memory, np.float32)
        out["memory"] = torch.from_numpy(mem.reshape(1, n)).to(device)
    return out
