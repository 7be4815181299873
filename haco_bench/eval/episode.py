"""One evaluation episode: the function every worker (process or Ray task) runs.

``run_episode(job)`` builds a fresh env with ``gymnasium.make`` (so an episode never
depends on the episodes its worker ran before), seeds numpy's and torch's global
generators with the episode seed (policies that sample from them are then reproducible),
loads the policy, resets the env with the seed and rolls out until the episode terminates
or is truncated. Everything the policy does wrong ends the episode as ``policy_error``
with a one-line ``error``: an exception from the factory, ``reset`` or ``act``, an action
that is not a finite float array of shape (62,). The env's own failures (spill, pop,
drop, ...) and ``timeout`` (truncated before success) are the other outcomes.

The row it returns holds only plain JSON values; artifacts (mp4, PNG) are written by the
worker itself, so frames never travel between processes.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from haco_bench.control.actions import validate_action
from haco_bench.errors import one_line
from haco_bench.eval.metrics import EpisodeMeter
from haco_bench.policies import load_policy, policy_kwargs, seed_globals
from haco_bench.registration import TIMEOUT, make_env
from haco_bench.serving.client import RemotePolicy
from haco_bench.spaces import CAMERAS

POLICY_ERROR = "policy_error"
VIDEO_SIZE = 160  # px per view in the video mosaic
VIDEO_EVERY = 2  # one video frame every 2 control steps (10 fps at 20 Hz: real time)


@dataclasses.dataclass(frozen=True)
class EpisodeJob:
    policy: str  # a load_policy spec
    task: str  # task name, e.g. "unscrew_cap"
    seed: int
    index: int  # episode index within its task
    images: bool = True  # cameras in the observation
    image_size: int = 128
    max_steps: int | None = None  # None: the task's max_episode_steps
    device: str = "cpu"
    video: str | None = None  # mp4 path, or None
    plot: str | None = None  # png path, or None
    inference: tuple[tuple[str, float], ...] = ()  # a checkpoint's inference overrides
    sensor_dropout: float = 0.0  # the env's per-episode drop probability of each sensor
    sensor_noise: str = "off"  # the env's wrench noise level (haco_bench.sensing.noise)


def run_episode(job: EpisodeJob) -> dict[str, Any]:
    """Roll out ``job``; returns its result row (see ``haco_bench.eval.schema``)."""
    t0 = time.perf_counter()
    cameras = CAMERAS if job.images else ()
    render = {"render_mode": "rgb_array", "render_size": VIDEO_SIZE} if job.video else {}
    sensors = {"sensor_dropout": job.sensor_dropout, "sensor_noise": job.sensor_noise}
    env = make_env(job.task, cameras, job.image_size, job.max_steps, **render, **sensors)
    base = env.unwrapped
    spec = base.task.spec
    max_steps = job.max_steps or spec.max_episode_steps
    meter = EpisodeMeter(base.dt)
    title = f"{spec.id} seed {job.seed} ({job.policy})"
    video = None
    if job.video:
        from haco_bench.eval.artifacts import EpisodeVideo

        video = EpisodeVideo(
            job.video, title=title, max_steps=max_steps, dt=base.dt,
            safe_force_n=spec.safe_force_n, fps=round(spec.control_hz / VIDEO_EVERY),
        )  # fmt: skip
    forces: list[np.ndarray] = []
    torques: list[np.ndarray] = []
    success, failure, error, info = False, None, None, {}
    policy = None
    try:
        # policies.start_episode's order, with the load apart: its fault is the policy's failure
        seed_globals(job.seed, job.policy)
        obs, info = env.reset(seed=int(job.seed))
        try:
            kwargs = policy_kwargs(job.policy, job.seed, job.device, job.inference)
            policy = load_policy(job.policy, env=env, **kwargs)
            policy.reset()
        except Exception as err:  # noqa: BLE001  (any policy fault is the policy's failure)
            failure, error = POLICY_ERROR, one_line(err, with_type=True)
        if video is not None:
            video.add(0, env.render(), np.zeros(10))
        while failure is None:
            try:
                action = validate_action(policy.act(obs))  # env.step's own check
            except Exception as err:  # noqa: BLE001
                failure, error = POLICY_ERROR, one_line(err, with_type=True)
                break
            obs, _, terminated, truncated, info = env.step(action)
            meter.update(info)
            if job.plot:
                forces.append(info["fingertip_force"])
                torques.append(obs["torque"][-1])
            if video is not None:
                frame = meter.steps % VIDEO_EVERY == 0
                video.add(meter.steps, env.render() if frame else None, info["fingertip_force"])
            if terminated or truncated:
                success = bool(info["success"])
                failure = None if success else (info["failure"] or TIMEOUT)
                break
        row = {
            "task": spec.id,
            "index": job.index,
            "seed": int(job.seed),
            "success": success,
            "failure": failure,
            "failure_step": None if success else meter.steps,
            "error": error,
            "progress": round(float(info.get("progress", 0.0)), 4),
            **meter.metrics(),
        }
        artifacts = {}
        if video is not None:
            outcome = "SUCCESS" if success else f"FAILED: {failure} at step {meter.steps}"
            if error:
                outcome += f" ({error[:60]})"
            artifacts["video"] = str(video.finish(meter.steps, env.render(), outcome, not success))
            video = None
        if job.plot:
            from haco_bench.eval.artifacts import plot_episode

            plot_episode(
                job.plot,
                title=f"{title}: {'success' if success else failure}",
                dt=base.dt,
                forces=np.array(forces).reshape(-1, 10),
                torques=np.array(torques).reshape(-1, 44),
                safe_force_n=spec.safe_force_n,
                failure_step=None if success else meter.steps,
            )
            artifacts["plot"] = str(job.plot)
        row["artifacts"] = artifacts
    finally:
        if video is not None:
            video.abort()
        if isinstance(policy, RemotePolicy):  # its connection ends with the episode
            policy.close()
        env.close()
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row
