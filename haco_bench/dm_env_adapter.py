"""dm_env adapter for HACo tasks, plus a dm_control viewer launcher.

``DmEnvAdapter`` wraps a :class:`~haco_bench.envs.base.HACoEnv` (built from a task name, or
an existing instance) as a :class:`dm_env.Environment`:

* ``observation_spec()``: a dict of ``dm_env.specs.BoundedArray`` (every bound finite, e.g.
  images and masks) or ``dm_env.specs.Array`` (any infinite bound), one per key of the
  Gymnasium ``Dict`` observation space, named after the key.
* ``action_spec()``: a float32 ``BoundedArray`` (62,) from the Gymnasium action ``Box``.
  Actions are passed to ``HACoEnv.step`` unchanged, so out-of-range entries are clipped
  (and counted in ``last_info["action_clipped"]``) and malformed ones raise ``ValueError``.
* Episodes: ``reset()`` returns ``dm_env.restart``; ``step()`` returns ``transition``,
  ``termination`` (discount 0, on task success or failure) or ``truncation`` (discount 1)
  once ``max_episode_steps`` steps were taken (``HACoEnv`` itself has no time limit). A
  ``step()`` on a fresh environment or after a LAST step resets instead (dm_env
  convention) and ignores the action.
* Seeding: ``seed`` seeds a ``numpy.random.SeedSequence``; reset number ``k`` draws the
  seed of its ``k``-th child, so the same ``seed`` reproduces the same episodes.
  ``seed=None`` draws fresh OS entropy, kept in ``seed_entropy`` to replay a run.
* ``physics``: a ``dm_control.mujoco.Physics`` sharing the env's live ``MjModel``/``MjData``
  (no copy), which is what ``dm_control.viewer`` renders and perturbs.

``launch_viewer(task)`` opens ``dm_control.viewer.launch`` on an adapter with a policy
that holds the robot's start pose. It needs a display and the GLFW backend
(``MUJOCO_GL`` unset or ``glfw``); otherwise it raises ``RuntimeError`` before importing
the viewer.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import dm_env
import numpy as np
from dm_env import specs
from gymnasium import spaces

from haco_bench.envs.base import HACoEnv
from haco_bench.sim import constants as C
from haco_bench.spaces import ACTION_DIM, ACTION_SLICES, STATE_DIM, STATE_SLICES

if TYPE_CHECKING:
    from dm_control.mujoco import Physics

__all__ = [
    "DmEnvAdapter",
    "HoldStartPosePolicy",
    "box_to_spec",
    "hold_pose_action",
    "launch_viewer",
]


def box_to_spec(box: spaces.Box, name: str) -> specs.Array:
    """dm_env spec of a Gymnasium Box: BoundedArray if every bound is finite, else Array."""
    if not isinstance(box, spaces.Box):
        kind = type(box).__name__
        raise TypeError(f"{name!r}: only gymnasium Box spaces are supported, got {kind}")
    low, high = np.asarray(box.low), np.asarray(box.high)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return specs.Array(shape=box.shape, dtype=box.dtype, name=name)
    low_b = low.flat[0] if low.size and np.all(low == low.flat[0]) else low
    high_b = high.flat[0] if high.size and np.all(high == high.flat[0]) else high
    return specs.BoundedArray(box.shape, box.dtype, minimum=low_b, maximum=high_b, name=name)


def hold_pose_action(
    state: np.ndarray, action_spec: specs.BoundedArray | None = None
) -> np.ndarray:
    """62-D action that keeps the EE poses and hand joints of ``state`` (clipped to the spec)."""
    state = np.asarray(state, dtype=np.float32)
    if state.shape != (STATE_DIM,):
        raise ValueError(f"state has shape {state.shape}, expected ({STATE_DIM},)")
    action = np.empty(ACTION_DIM, dtype=np.float32)
    for side in C.SIDES:
        action[ACTION_SLICES[f"{side}_ee_pos"]] = state[STATE_SLICES[f"{side}_ee_pos"]]
        action[ACTION_SLICES[f"{side}_ee_rot6d"]] = state[STATE_SLICES[f"{side}_ee_rot6d"]]
        action[ACTION_SLICES[f"{side}_hand_q"]] = state[STATE_SLICES[f"{side}_hand_q"]]
    if action_spec is not None:  # settled finger joints sit ~1e-6 rad past their limits
        action = np.clip(action, action_spec.minimum, action_spec.maximum).astype(action_spec.dtype)
    return action


class HoldStartPosePolicy:
    """Viewer policy: repeat the hold-pose action of each episode's first observation."""

    def __init__(self, action_spec: specs.BoundedArray) -> None:
        """Policy for an environment with this action spec."""
        self._spec = action_spec
        self._action: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the held pose (the viewer calls this on restart)."""
        self._action = None

    def __call__(self, timestep: dm_env.TimeStep) -> np.ndarray:
        """Action holding the start pose of the current episode."""
        if timestep.first() or self._action is None:
            self._action = hold_pose_action(timestep.observation["state"], self._spec)
        return self._action


class DmEnvAdapter(dm_env.Environment):
    """A HACo task as a ``dm_env.Environment`` (time limit, seeding, dm_control physics)."""

    def __init__(
        self,
        env: str | HACoEnv = "unscrew_cap",
        *,
        seed: int | None = None,
        max_episode_steps: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        """Wrap ``env`` (task name + ``HACoEnv`` kwargs, or a HACoEnv instance)."""
        if isinstance(env, HACoEnv):
            if env_kwargs:
                raise TypeError(
                    f"HACoEnv kwargs {sorted(env_kwargs)} given with an existing HACoEnv instance"
                )
            self._env = env
        elif isinstance(env, str):
            self._env = HACoEnv(task=env, **env_kwargs)
        else:
            raise TypeError(f"env must be a task name or a HACoEnv, got {type(env).__name__}")
        limit = max_episode_steps
        if limit is None:
            limit = self._env.task.spec.max_episode_steps
        if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
            raise ValueError(f"max_episode_steps must be a positive int, got {limit!r}")
        self._max_episode_steps = int(limit)
        self._seed_seq = np.random.SeedSequence(seed)
        self._episode = 0
        self._step_count = 0
        self._reset_next_step = True
        self._physics: Physics | None = None
        self.last_info: dict[str, Any] = {}

        obs_space = self._env.observation_space
        if not isinstance(obs_space, spaces.Dict):
            raise TypeError(f"expected a gymnasium Dict observation space, got {obs_space!r}")
        self._observation_spec = {k: box_to_spec(s, k) for k, s in obs_space.spaces.items()}
        act = self._env.action_space
        if not isinstance(act, spaces.Box):
            raise TypeError(f"expected a gymnasium Box action space, got {act!r}")
        self._action_spec = specs.BoundedArray(
            act.shape, act.dtype, minimum=act.low, maximum=act.high, name="action"
        )

    # ------------------------------------------------------------------------ properties
    @property
    def env(self) -> HACoEnv:
        """The wrapped Gymnasium env."""
        return self._env

    @property
    def max_episode_steps(self) -> int:
        """Steps after which an episode is truncated."""
        return self._max_episode_steps

    @property
    def step_count(self) -> int:
        """Steps taken in the current episode."""
        return self._step_count

    @property
    def seed_entropy(self) -> int | tuple[int, ...]:
        """Entropy of the seed sequence: pass it as ``seed`` to replay this run."""
        return self._seed_seq.entropy

    @property
    def physics(self) -> Physics:
        """dm_control Physics sharing the live MjModel/MjData (what dm_control.viewer needs)."""
        data = self._env.data
        if self._physics is None or self._physics.data.ptr is not data:
            from dm_control.mujoco import Physics, wrapper

            if self._physics is not None:
                self._physics.free()
            # wrapper.MjData(mujoco.MjData) wraps without copying; Physics.from_model would
            # allocate fresh MjData that never sees the env's steps. Construction runs
            # mj_forward on the live data (derived quantities only).
            self._physics = Physics(wrapper.MjData(data))
        return self._physics

    # -------------------------------------------------------------------------- dm_env
    def reset(self) -> dm_env.TimeStep:
        """Start a new episode with the next seed of the sequence."""
        child = np.random.SeedSequence(
            self._seed_seq.entropy, spawn_key=(*self._seed_seq.spawn_key, self._episode)
        )
        self._episode += 1
        seed = int(child.generate_state(1, np.uint32)[0])
        obs, info = self._env.reset(seed=seed)
        self.last_info = {**info, "seed": seed}
        self._step_count = 0
        self._reset_next_step = False
        return dm_env.restart(self._convert(obs))

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        """Apply ``action`` for one control step (resets instead after a LAST step)."""
        if self._reset_next_step:
            return self.reset()
        obs, reward, terminated, truncated, info = self._env.step(action)
        self._step_count += 1
        self.last_info = info
        observation = self._convert(obs)
        if terminated:
            self._reset_next_step = True
            return dm_env.termination(float(reward), observation)
        if truncated or self._step_count >= self._max_episode_steps:
            self._reset_next_step = True
            return dm_env.truncation(float(reward), observation)
        return dm_env.transition(float(reward), observation)

    def observation_spec(self) -> dict[str, specs.Array]:
        """One spec per Gymnasium observation key."""
        return dict(self._observation_spec)

    def action_spec(self) -> specs.BoundedArray:
        """float32 (62,) action bounds."""
        return self._action_spec

    def reward_spec(self) -> specs.Array:
        """Scalar float64 reward."""
        return specs.Array(shape=(), dtype=np.float64, name="reward")

    def close(self) -> None:
        """Free rendering resources of the env and the physics wrapper."""
        if self._physics is not None:
            self._physics.free()
            self._physics = None
        self._env.close()

    def _convert(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Observation dict in spec order and dtypes."""
        return {k: np.asarray(obs[k], dtype=s.dtype) for k, s in self._observation_spec.items()}


def _check_viewer_prerequisites() -> None:
    """Raise RuntimeError unless a display and the GLFW backend are available."""
    if sys.platform not in ("darwin", "win32") and not os.environ.get("DISPLAY"):
        raise RuntimeError(
            "launch_viewer needs a display (DISPLAY is unset): dm_control.viewer opens a GLFW "
            "window. Run it in a desktop session, over `ssh -X`, or under `xvfb-run`."
        )
    backend = os.environ.get("MUJOCO_GL")
    render = sys.modules.get("dm_control._render")
    if render is not None and getattr(render, "BACKEND", None) != "glfw":
        raise RuntimeError(
            "launch_viewer needs dm_control's GLFW backend, but dm_control was already imported "
            f"with MUJOCO_GL={getattr(render, 'BACKEND', None)!r}; start a fresh process with "
            "MUJOCO_GL unset or MUJOCO_GL=glfw."
        )
    if backend is not None and backend.strip().lower() != "glfw":
        raise RuntimeError(
            f"launch_viewer needs MUJOCO_GL=glfw (or unset), got MUJOCO_GL={backend!r}"
        )
    os.environ.setdefault("MUJOCO_GL", "glfw")  # dm_control picks its backend at import


def launch_viewer(task_name: str, *, seed: int | None = None, **env_kwargs: Any) -> None:
    """Open dm_control.viewer on ``task_name`` with a policy holding the start pose."""
    _check_viewer_prerequisites()
    from dm_control import viewer

    env_kwargs.setdefault("cameras", ())  # the viewer renders its own view
    adapter = DmEnvAdapter(task_name, seed=seed, **env_kwargs)
    try:
        viewer.launch(
            adapter,
            policy=HoldStartPosePolicy(adapter.action_spec()),
            title=f"HACo-Bench: {task_name}",
        )
    finally:
        adapter.close()
