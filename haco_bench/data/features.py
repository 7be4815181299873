"""LeRobot v3 feature dicts (``meta/info.json`` ``features``) for HACo-Bench recordings.

A feature is ``{"dtype", "shape", "names"}``. Observation keys map to LeRobot keys by
``"observation." + key.replace("/", ".")`` (``images/ego`` -> ``observation.images.ego``,
``tactile/wrench`` -> ``observation.tactile.wrench``). Besides the observation a frame
holds ``action`` (compliant, executed), ``action.nominal`` (the operator's nominal command)
and ``observation.state_next`` (the state after the step, so ``dq = q_cmp - q_obs`` can be
formed, DESIGN §6). A DART-style dataset (``collect --action-noise``) also holds
``action.executed``, the disturbed command the env ran; there ``action`` is the expert's
own command. LeRobot's always-present index columns come last.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from haco_bench.spaces import (
    ACTION_DIM,
    HAND_JOINT_NAMES,
    N_PADS,
    PAD_NAMES,
    STATE_DIM,
    action_names,
    state_names,
)

# LeRobot's always-present features; shape [1] columns are stored as parquet scalars.
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
IMAGE_NAMES = ["height", "width", "channels"]
ACTION_KEYS = ("action", "action.nominal")
STATE_NEXT_KEY = "observation.state_next"
EXECUTED_KEY = "action.executed"  # only in DART-style datasets

_AXES = {
    "tactile/wrench": ["pad", "time", "wrench"],  # (10, 9, 6) force N xyz, torque N*m xyz
    "tactile/deform": ["pad", "x", "y"],  # (10, R, R) mm, x along the pad, y across
    "torque": ["time", "joint"],  # (9, 44) N*m
}


def feature_key(obs_key: str) -> str:
    """LeRobot key of an observation key: ``images/ego`` -> ``observation.images.ego``."""
    return "observation." + obs_key.replace("/", ".")


def recorded_observation(features: Mapping[str, Any]) -> dict[str, Any]:
    """The env observation in a recorded frame (or an episode's stacked arrays), under the
    env's keys: the inverse of `feature_key` (``observation.images.ego`` -> ``images/ego``);
    ``observation.state_next`` is not an observation."""
    return {
        key.removeprefix("observation.").replace(".", "/"): value
        for key, value in features.items()
        if key.startswith("observation.") and key != STATE_NEXT_KEY
    }


def _names(obs_key: str, shape: tuple[int, ...]) -> list[str]:
    if obs_key == "state" and shape == (STATE_DIM,):
        return state_names()
    if obs_key == "masks/tactile" and shape == (N_PADS,):
        return list(PAD_NAMES)
    if obs_key == "masks/torque" and shape == (len(HAND_JOINT_NAMES),):
        return list(HAND_JOINT_NAMES)
    if obs_key in _AXES and len(shape) == len(_AXES[obs_key]):
        return list(_AXES[obs_key])
    if len(shape) == 1:
        return [f"{obs_key.replace('/', '_')}_{i}" for i in range(shape[0])]
    return [f"dim_{i}" for i in range(len(shape))]


def observation_features(observation_space: spaces.Dict) -> dict[str, dict[str, Any]]:
    """One feature per observation key; uint8 ``images/*`` boxes become ``image`` features."""
    out: dict[str, dict[str, Any]] = {}
    for key, box in observation_space.spaces.items():
        if not isinstance(box, spaces.Box):
            raise TypeError(f"observation {key!r} is a {type(box).__name__}, expected a Box")
        shape = tuple(int(n) for n in box.shape)
        if key.startswith("images/"):
            if box.dtype != np.uint8 or len(shape) != 3 or shape[2] != 3:
                raise TypeError(f"image {key!r} must be (H, W, 3) uint8, got {shape} {box.dtype}")
            out[feature_key(key)] = {"dtype": "image", "shape": list(shape), "names": IMAGE_NAMES}
        else:
            out[feature_key(key)] = {
                "dtype": np.dtype(box.dtype).name,
                "shape": list(shape),
                "names": _names(key, shape),
            }
    return out


def build_features(
    observation_space: spaces.Dict, executed: bool = False
) -> dict[str, dict[str, Any]]:
    """The full feature dict of a HACo recording made from an env's observation space;
    ``executed`` adds ``action.executed`` (a recording with disturbed commands)."""
    feats = observation_features(observation_space)
    if "observation.state" not in feats:
        raise KeyError("observation space has no 'state' key; cannot add observation.state_next")
    state = feats["observation.state"]
    feats[STATE_NEXT_KEY] = {**state, "names": list(state["names"])}
    for key in (*ACTION_KEYS, EXECUTED_KEY) if executed else ACTION_KEYS:
        feats[key] = {"dtype": "float32", "shape": [ACTION_DIM], "names": action_names()}
    return {**feats, **{k: dict(v) for k, v in DEFAULT_FEATURES.items()}}


def step_frame(
    obs: Mapping[str, np.ndarray],
    *,
    action: npt.ArrayLike,
    action_nominal: npt.ArrayLike,
    state_next: npt.ArrayLike,
    action_executed: npt.ArrayLike | None = None,
) -> dict[str, np.ndarray]:
    """One recorded frame (LeRobot keys) from an observation, both actions and the next
    state (and the executed command, when it was not ``action``)."""
    frame = {feature_key(k): np.asarray(v) for k, v in obs.items()}
    frame["action"] = np.asarray(action, dtype=np.float32)
    frame["action.nominal"] = np.asarray(action_nominal, dtype=np.float32)
    frame[STATE_NEXT_KEY] = np.asarray(state_next, dtype=np.float32)
    if action_executed is not None:
        frame[EXECUTED_KEY] = np.asarray(action_executed, dtype=np.float32)
    return frame
