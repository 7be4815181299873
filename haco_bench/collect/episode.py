"""Record one expert episode as dataset frames (DESIGN §6): what a `collect` worker runs.

``record_episode(task, seed, mode, cameras, image_size, max_steps)`` builds a fresh env
with ``gymnasium.make`` (so an episode never depends on the episodes a worker ran before
it), resets it with ``seed``, binds the expert (``haco_bench.policies.load_policy(mode, env=env)``)
and rolls out until the episode terminates or is truncated. Each frame holds the
observation the command was computed from, ``action`` (the command executed: compliant in
``expert`` mode, nominal in ``expert-nominal`` mode), ``action.nominal`` (the operator's
force-blind command; equal to ``action`` in ``expert-nominal`` mode) and
``observation.state_next`` (the state the step produced).

DART-style noise (Laskey et al., CoRL 2017). With ``noise=(arm_m, hand_rad)`` the env
executes the expert's command plus a temporally correlated disturbance (:class:`ActionNoise`)
on both EE positions and both hands' joint targets, while the frame still records the
expert's own command as ``action`` and the disturbed one as ``action.executed``: the data
then shows how the expert answers states a little off its path, the kind a learner drifts
into. ``observation.state_next`` is the state the executed command produced.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from haco_bench.control.actions import action_bounds, clip_action
from haco_bench.policies import load_policy
from haco_bench.registration import TIMEOUT, make_env
from haco_bench.spaces import ACTION_DIM, ACTION_SLICES, CAMERAS, SIDES

MODES = ("expert", "expert-nominal")


NOISE_CORR = 0.9  # AR(1) coefficient per control step: a 0.5 s correlation time at 20 Hz
NOISE_STREAM = 0xDA27  # second word of the noise RNG's seed (the first is the episode seed)


class ActionNoise:
    """Stationary AR(1) disturbance ``n_t = ρ n_{t−1} + √(1−ρ²) σ ε_t`` of the executed
    command: std ``arm_m`` on each EE position axis and ``hand_rad`` on each hand joint target,
    none on the orientations; ``__call__`` returns the disturbed command clipped to the
    action box. Seeded from the episode seed, so a noisy episode is as reproducible as a
    clean one."""

    @staticmethod
    def check(arm_m: float, hand_rad: float) -> None:
        """ValueError unless both stds are finite numbers >= 0."""
        for name, v in (("arm_m", arm_m), ("hand_rad", hand_rad)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"action noise {name} must be a finite number >= 0, got {v!r}")

    def __init__(self, arm_m: float, hand_rad: float, seed: int) -> None:
        self.check(arm_m, hand_rad)
        self.sigma = np.zeros(ACTION_DIM)
        for side in SIDES:
            self.sigma[ACTION_SLICES[f"{side}_ee_pos"]] = arm_m
            self.sigma[ACTION_SLICES[f"{side}_hand_q"]] = hand_rad
        self.rng = np.random.default_rng([int(seed), NOISE_STREAM])
        self.state = self.sigma * self.rng.standard_normal(ACTION_DIM)
        self.low, self.high = action_bounds()

    def __call__(self, action: np.ndarray) -> np.ndarray:
        out = clip_action(action + self.state, self.low, self.high)[0].astype(np.float32)
        eps = self.rng.standard_normal(ACTION_DIM)
        self.state = NOISE_CORR * self.state + np.sqrt(1 - NOISE_CORR**2) * self.sigma * eps
        return out


def record_episode(
    task_name: str,
    seed: int,
    mode: str = "expert",
    cameras: Sequence[str] = CAMERAS,
    image_size: int = 128,
    max_steps: int | None = None,
    noise: Sequence[float] | None = None,
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """Roll out one expert episode; returns ``(frames, meta)``.

    ``frames`` are :func:`haco_bench.data.step_frame` dicts, one per control step.
    ``meta`` is ``{"seed", "success", "failure", "steps", "wall_s"}``; ``failure`` is the
    env's failure reason, ``"timeout"`` when the episode was truncated without success,
    and None on success. ``noise`` is ``(arm_m, hand_rad)`` of :class:`ActionNoise`, or None.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    t0 = time.perf_counter()
    disturb = None if noise is None else ActionNoise(*noise, seed=int(seed))
    env = make_env(task_name, cameras, image_size, max_steps)
    try:
        obs, info = env.reset(seed=int(seed))
        policy = load_policy(mode, env=env)
        policy.reset()
        frames, info = record_steps(
            env, obs, policy, nominal_only=mode == "expert-nominal", disturb=disturb
        )
    finally:
        env.close()
    success = bool(info.get("success", False))
    failure = None if success else (info.get("failure") or TIMEOUT)
    meta = {
        "seed": int(seed),
        "success": success,
        "failure": failure,
        "steps": len(frames),
        "wall_s": time.perf_counter() - t0,
    }
    return frames, meta


def record_steps(
    env, obs, expert, *, nominal_only: bool = False, disturb: ActionNoise | None = None
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """Step ``env`` from ``obs`` with ``expert`` until the episode ends; returns the
    recorded frames and the last step's info. ``nominal_only``: the expert has no
    ``last_nominal`` (its action is the nominal one); ``disturb``: the DART noise the
    executed command gets."""
    from haco_bench.data import step_frame

    frames: list[dict[str, np.ndarray]] = []
    info: dict[str, Any] = {}
    done = False
    while not done:
        action = np.asarray(expert.act(obs), dtype=np.float32)
        nominal = action if nominal_only else expert.last_nominal
        executed = action if disturb is None else disturb(action)
        nxt, _, terminated, truncated, info = env.step(executed)
        frames.append(
            step_frame(
                obs,
                action=action,
                action_nominal=nominal,
                state_next=nxt["state"],
                action_executed=None if disturb is None else executed,
            )
        )
        obs, done = nxt, terminated or truncated
    return frames, info
