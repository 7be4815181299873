"""HACoEnv: the Gymnasium env shared by every HACo task."""

from __future__ import annotations

import copy
import functools
import numbers

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from haco_bench.control import (
    ArmIK,
    JointServos,
    action_bounds,
    clip_action,
    rot6d_to_mat,
)
from haco_bench.control.actions import validate_action
from haco_bench.envs.assembly import check_and_clip, gather_state
from haco_bench.errors import EnvArgumentError
from haco_bench.sensing.noise import WrenchNoise, noise_level
from haco_bench.sensing.pad_kernel import force_terms
from haco_bench.sensing.suite import HapticSuite
from haco_bench.sim import constants as C
from haco_bench.spaces import (
    ACTION_DIM,
    ACTION_SLICES,
    DEFAULT_DEFORM_RES,
    DEFAULT_IMAGE_SIZE,
    PAD_SLICES,
    SIDES,
    observation_shapes,
)
from haco_bench.tasks.base import Task, compiled_model, task_class

SETTLE_S = 0.1  # physics time after reset before the first observation (objects settle)
_ROT6D_ENTRIES = np.array([0, 3, 6, 1, 4, 7])  # columns 0, 1 of a row-major 3x3 (`mat_to_rot6d`)
_EE_POS = [ACTION_SLICES[f"{s}_ee_pos"] for s in SIDES]
_EE_ROT6D = [ACTION_SLICES[f"{s}_ee_rot6d"] for s in SIDES]
_HAND_Q = slice(ACTION_SLICES["left_hand_q"].start, ACTION_SLICES["right_hand_q"].stop)
assert ACTION_SLICES["left_hand_q"].stop == ACTION_SLICES["right_hand_q"].start


@functools.lru_cache(maxsize=16)
def _initial_arm_q(cls: type[Task], spec) -> np.ndarray:
    """Arm joints (12,) reaching the task's start EE poses: IK from the ARM_SEED branch."""
    task = cls(spec)
    ik = ArmIK(dt=0.05, iterations=4)
    ik.reset(np.concatenate([C.ARM_SEED[s] for s in C.SIDES]))
    for _ in range(200):
        q = ik.solve(task.initial_ee())
    return q


class HACoEnv(gym.Env):
    """Bimanual 22-DoF-hand manipulation with haptics, one HACo task per instance.

    ## Description
    Two UR5e-class arms, each with a 22-DoF hand, act on a deformable or fragile object
    (see the task module). Control at ``control_hz`` (20 Hz); physics at 2 ms.

    ## Action Space
    ``Box(62,)`` float32, absolute world-frame targets: ``[left_ee_pos 3 (m),
    left_ee_rot6d 6, right_ee_pos 3, right_ee_rot6d 6, left_hand_q 22 (rad),
    right_hand_q 22 (rad)]``. EE targets go through differential IK (joint and
    velocity limits) to stiff arm joint servos; hand targets go to hand joint servos with
    the facts file's torque limits. Out-of-range entries are clipped and counted in
    ``info["action_clipped"]``; a degenerate rot6d keeps the previous orientation target
    (``info["rot6d_degenerate"]``); NaN/inf or a wrong shape raise ``ValueError`` before any
    state changes.

    ## Observation Space
    ``Dict``: ``images/<cam>`` (H, W, 3) uint8 for cam in ego, left_wrist, right_wrist;
    ``state`` (130,): q (56: left arm 6, left hand 22, right arm 6, right hand 22), qdot
    (56, same order), EE poses (18: left pos + rot6d, right pos + rot6d, world frame);
    ``tactile/wrench`` (10, 9, 6): per pad (L thumb..pinky, R thumb..pinky), 9 steps oldest
    first, force N and torque N·m that the pad exerts, in the pad frame (z = outward
    palmar normal, x = toward the tip); ``tactile/deform`` (10, R, R): indentation mm on
    the pad surface grid (x along the pad, y across); ``torque`` (9, 44): hand servo
    torques N·m along each joint axis, 9 steps; ``masks/tactile`` (10,), ``masks/torque``
    (44,): 1 = valid, 0 = dropped by ``sensor_dropout``. With ``sensor_noise`` the wrench
    carries white noise, a per-episode bias and drift (docs/sensor-noise.md).

    ## Rewards
    progress increment each step, +1 on success, -1 on failure (benchmarks score success).

    ## Success & Failure
    Success when the task's success condition holds for ``success_hold_s``; failures come
    from the physics (forces, poses), reported as ``info["failure"]``; both terminate.

    ## Starting State
    The robot at the task's start pose, objects randomised by the task from
    ``self.np_random`` (pose, size, friction, mass), then 0.1 s of settling.

    ## Arguments
    ``task`` (name, e.g. "unscrew_cap"), ``cameras`` (tuple of names, () disables
    rendering), ``image_size`` (128), ``deform_res`` (16), ``sensor_dropout`` (0.0,
    per-episode drop probability of each pad and each joint-torque channel),
    ``sensor_noise`` ("off"; "on" = "typical", "high": the wrench noise level),
    ``render_mode`` (None or "rgb_array": a three-view mosaic), ``render_size`` (240).

    ## Version History
    v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "unscrew_cap",
        cameras: tuple[str, ...] | list[str] = C.CAMERAS,
        image_size: int = DEFAULT_IMAGE_SIZE,
        deform_res: int = DEFAULT_DEFORM_RES,
        sensor_dropout: float = 0.0,
        sensor_noise: str = "off",
        render_mode: str | None = None,
        render_size: int = 240,
    ) -> None:
        cameras = tuple(cameras)
        unknown = [c for c in cameras if c not in C.CAMERAS]
        if unknown:
            raise EnvArgumentError(f"unknown cameras {unknown}; available: {list(C.CAMERAS)}")
        sizes = {"image_size": image_size, "deform_res": deform_res, "render_size": render_size}
        for name, value in sizes.items():
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise EnvArgumentError(f"{name} must be a positive integer, got {value!r}")
        image_size, deform_res, render_size = int(image_size), int(deform_res), int(render_size)
        real = isinstance(sensor_dropout, numbers.Real) and not isinstance(sensor_dropout, bool)
        if not (real and 0.0 <= sensor_dropout <= 1.0):
            raise EnvArgumentError(f"sensor_dropout must be in [0, 1], got {sensor_dropout!r}")
        level = noise_level(sensor_noise)  # ValueError if unknown
        if render_mode not in (None, "rgb_array"):
            raise EnvArgumentError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task_cls = task_class(task)
        self.task: Task = self.task_cls()
        spec = self.task.spec
        self.instruction = spec.instruction
        self.cameras, self.image_size, self.sensor_dropout = cameras, image_size, sensor_dropout
        self.render_mode, self.render_size = render_mode, render_size
        self._pristine = compiled_model(self.task_cls, spec)
        self.model = copy.deepcopy(self._pristine)
        self.data = mujoco.MjData(self.model)
        self.task.bind(self.model)
        self.n_substeps = round(1.0 / (spec.control_hz * self.model.opt.timestep))
        self.dt = self.n_substeps * self.model.opt.timestep
        self.metadata = {**self.metadata, "render_fps": spec.control_hz}
        self.ik = ArmIK(dt=self.dt)
        self.servos = JointServos(self.model)
        noise = None if level is None else WrenchNoise(level, len(C.PAD_GEOMS), self.dt)
        self.sensor_noise = sensor_noise
        self.haptics = HapticSuite(self.model, deform_res, noise)
        self._arm_q0 = _initial_arm_q(self.task_cls, spec)
        j = lambda names: np.array([self.model.joint(n).qposadr[0] for n in names])  # noqa: E731
        d = lambda names: np.array([self.model.joint(n).dofadr[0] for n in names])  # noqa: E731
        order = [f"{s}_{a}" for s in C.SIDES for a in (*C.ARM_JOINTS, *C.HAND_JOINTS)]
        self._q_state, self._v_state = j(order), d(order)
        self._q_arm, self._q_hand = j(C.ARM_JOINT_NAMES), j(C.HAND_JOINT_NAMES)
        self._ee_sites = np.array([self.model.site(s).id for s in C.EE_SITES])
        self._state_dim = len(self._q_state) + len(self._v_state) + 9 * len(self._ee_sites)
        self._renderer: mujoco.Renderer | None = None
        self._mosaic_renderer: mujoco.Renderer | None = None

        low, high = action_bounds()
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._action_bounds = low.astype(np.float64), high.astype(np.float64)  # exact
        inf = np.inf
        bounds = {
            "tactile/deform": (0.0, inf),
            "masks/tactile": (0.0, 1.0),
            "masks/torque": (0.0, 1.0),
        }
        obs = {}
        for key, shape in observation_shapes(cameras, image_size, deform_res).items():
            if key.startswith("images/"):
                obs[key] = spaces.Box(0, 255, shape, np.uint8)
            else:
                obs[key] = spaces.Box(*bounds.get(key, (-inf, inf)), shape, np.float32)
        self.observation_space = spaces.Dict(obs)
        self._rot_targets = [np.eye(3), np.eye(3)]
        self._hold = 0
        self._progress = 0.0
        self._was_reset = False
        self._last_seed: int | None = None
        self._resets_since_seed = 0

    # ----------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or self._last_seed is None:
            self._last_seed = (
                int(seed) if seed is not None else int(np.random.SeedSequence().entropy)
            )
            self._resets_since_seed = 0
        else:
            self._resets_since_seed += 1
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._q_arm] = self._arm_q0
        d.qpos[self._q_hand] = self.task.initial_hand_q()
        self.task.reset(m, self._pristine, d, self.np_random)
        self.servos.command(d, self._arm_q0, self.task.initial_hand_q())
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, round(SETTLE_S / m.opt.timestep))
        self.ik.reset(self._arm_q0)
        self._rot_targets = [d.site_xmat[s].reshape(3, 3).copy() for s in self._ee_sites]
        self.haptics.reset(d, self.np_random, self.sensor_dropout, self.episode_key)
        self._was_reset = True
        self._hold = 0
        status = self.task.evaluate(m, d)
        self._progress = status.progress
        return self._observation(), self._info(status, clipped=0, degenerate=0, success=False)

    @property
    def episode_key(self) -> tuple[int, int]:
        """(the seed last given to `reset`, resets since then): what a scripted operator
        seeds its own per-episode draws from, leaving the env's generator untouched."""
        if self._last_seed is None:
            raise RuntimeError("episode_key read before reset(); call env.reset(seed=...) first")
        return self._last_seed, self._resets_since_seed

    # ------------------------------------------------------------------------------ step
    def step(self, action):
        if not self._was_reset:
            raise RuntimeError(
                "HACoEnv.step() called before reset(); call env.reset(seed=...) first"
            )
        n_clipped = -1
        if (
            type(action) is np.ndarray
            and action.dtype.char in "fd"
            and action.shape == (ACTION_DIM,)
        ):
            a = np.empty(ACTION_DIM)  # the common case: checked and clipped in one pass
            n_clipped = check_and_clip(action, *self._action_bounds, a)
        if n_clipped < 0:
            a = validate_action(action)  # raises before anything changes
            a, n_clipped = clip_action(a, *self._action_bounds)
        targets, degenerate = [], 0
        for k in range(len(SIDES)):
            rot = rot6d_to_mat(a[_EE_ROT6D[k]])
            if rot is None:
                degenerate += 1
            else:
                self._rot_targets[k] = rot
            targets.append((a[_EE_POS[k]], self._rot_targets[k]))
        q_arm = self.ik.solve(targets)
        self.servos.command(self.data, q_arm, a[_HAND_Q])  # left hand, then right
        mujoco.mj_step(self.model, self.data, self.n_substeps)
        self.task.after_step(self.model, self.data)
        self.haptics.update(self.data)
        status = self.task.evaluate(self.model, self.data)
        self._hold = self._hold + 1 if status.success_condition and status.failure is None else 0
        success = self._hold * self.dt >= self.task.spec.success_hold_s - 1e-9
        reward = status.progress - self._progress + (1.0 if success else 0.0)
        reward -= 1.0 if status.failure else 0.0
        self._progress = status.progress
        terminated = success or status.failure is not None
        info = self._info(status, clipped=n_clipped, degenerate=degenerate, success=success)
        return self._observation(), float(reward), terminated, False, info

    # ------------------------------------------------------------- accessors (the expert's)
    def ee_pos(self, side: str) -> np.ndarray:
        """(3,) the measured EE (palm) position of arm ``side``, world frame, m."""
        return self.data.site_xpos[self._ee_sites[SIDES.index(side)]].copy()

    def ee_rot(self, side: str) -> np.ndarray:
        """(3, 3) the measured EE (palm) orientation of arm ``side``, world frame."""
        return self.data.site_xmat[self._ee_sites[SIDES.index(side)]].reshape(3, 3).copy()

    def hand_q(self) -> np.ndarray:
        """(44,) measured joint positions of both hands (left then right, facts-file order), rad."""
        return self.data.qpos[self._q_hand].copy()

    def pad_wrench(self, side: str | None = None) -> np.ndarray:
        """(10, 6) or, for one ``side``, (5, 6): the latest sensed fingertip wrench per pad
        (force N, torque N·m, pad frame), as the observation's newest history row: with
        ``sensor_noise`` noisy, a pad dropped by ``sensor_dropout`` reads 0."""
        w = self.haptics.sensed_wrench
        return (w if side is None else w[PAD_SLICES[side]]).copy()

    # ------------------------------------------------------------------------ observation
    def _observation(self) -> dict[str, np.ndarray]:
        d, state = self.data, np.empty(self._state_dim, np.float32)
        # per EE: position, then rot6d (the rotation matrix's columns 0 and 1)
        gather_state(
            d.qpos, d.qvel, d.site_xpos, d.site_xmat, self._q_state, self._v_state,
            self._ee_sites, _ROT6D_ENTRIES, state,
        )  # fmt: skip
        obs = {f"images/{c}": img for c, img in self._render_views().items()}
        obs |= {
            "state": state,
            "tactile/wrench": self.haptics.wrench_hist.array().transpose(1, 0, 2),
            "tactile/deform": self.haptics.deform.copy(),
            "torque": self.haptics.torque_hist.array(),
            "masks/tactile": self.haptics.tactile_mask.copy(),
            "masks/torque": self.haptics.torque_mask.copy(),
        }
        return obs

    def _render_views(self, size: int | None = None, cameras=None) -> dict[str, np.ndarray]:
        cameras = self.cameras if cameras is None else cameras
        if not cameras:
            return {}
        size = size or self.image_size
        attr = "_renderer" if size == self.image_size else "_mosaic_renderer"
        r = getattr(self, attr)
        if r is None:
            r = mujoco.Renderer(self.model, size, size)
            setattr(self, attr, r)
        views = {}
        for cam in cameras:
            r.update_scene(self.data, camera=cam)
            self.task.decorate(self.model, self.data, r.scene)
            views[cam] = r.render().copy()
        return views

    def _info(self, status, *, clipped: int, degenerate: int, success: bool) -> dict:
        force = np.empty(len(self.haptics.wrench), np.float32)
        excess = force_terms(self.haptics.wrench, self.task.spec.safe_force_n, force)
        return {
            "success": bool(success),
            "failure": status.failure,
            "progress": float(status.progress),
            "fingertip_force": force,
            "excess_force": float(excess),
            "instruction": self.instruction,
            "action_clipped": clipped,
            "rot6d_degenerate": degenerate,
            **{f"task/{k}": float(v) for k, v in status.terms.items()},
        }

    # ----------------------------------------------------------------------------- render
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        views = self._render_views(self.render_size, C.CAMERAS)
        return np.concatenate([views[c] for c in C.CAMERAS], axis=1)

    def close(self) -> None:
        for attr in ("_renderer", "_mosaic_renderer"):
            r = getattr(self, attr)
            if r is not None:
                r.close()
                setattr(self, attr, None)
