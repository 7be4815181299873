"""Tests of the dm_env adapter: dm_env's interface contract, time limit, seeding, viewer guard."""

from __future__ import annotations

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import specs, test_utils

from haco_bench.dm_env_adapter import (
    STATE_SLICES,
    DmEnvAdapter,
    HoldStartPosePolicy,
    hold_pose_action,
    launch_viewer,
)
from haco_bench.envs.base import HACoEnv

TASK = "unscrew_cap"
SHORT = 6  # episode length for the contract tests: the mixin's 20-step sequences cross LAST


def make_adapter(**kwargs) -> DmEnvAdapter:
    """A fast adapter: no cameras, short episodes."""
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("max_episode_steps", SHORT)
    return DmEnvAdapter(TASK, cameras=(), **kwargs)


class TestAdapterContract(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """dm_env's own interface checks (restart/step/LAST→FIRST, spec conformance)."""

    def make_object_under_test(self):
        return make_adapter()

    def make_action_sequence(self):
        spec = self.environment.action_spec()
        rng = np.random.default_rng(0)
        for _ in range(20):
            yield rng.uniform(spec.minimum, spec.maximum).astype(spec.dtype)


class TestAdapterBehaviour(absltest.TestCase):
    """Specs, time limit, termination, seeding, physics wrapper and hold-pose policy."""

    def setUp(self):
        super().setUp()
        self.adapter = make_adapter()

    def tearDown(self):
        self.adapter.close()
        super().tearDown()

    def test_specs_follow_gym_spaces(self):
        env = self.adapter.env
        obs_spec = self.adapter.observation_spec()
        self.assertEqual(set(obs_spec), set(env.observation_space.spaces))
        for key, spec in obs_spec.items():
            box = env.observation_space[key]
            self.assertEqual(spec.name, key)
            self.assertEqual((spec.shape, spec.dtype), (box.shape, box.dtype))
            finite = np.isfinite(box.low).all() and np.isfinite(box.high).all()
            self.assertEqual(isinstance(spec, specs.BoundedArray), bool(finite), key)
        self.assertIsInstance(obs_spec["masks/tactile"], specs.BoundedArray)
        self.assertNotIsInstance(obs_spec["state"], specs.BoundedArray)
        act = self.adapter.action_spec()
        self.assertIsInstance(act, specs.BoundedArray)
        self.assertEqual((act.shape, act.dtype), ((62,), np.float32))
        np.testing.assert_array_equal(act.minimum, env.action_space.low)
        np.testing.assert_array_equal(act.maximum, env.action_space.high)

    def test_image_specs_are_bounded_uint8(self):
        spec = DmEnvAdapter(HACoEnv(TASK, cameras=("ego",), image_size=16)).observation_spec()
        ego = spec["images/ego"]
        self.assertIsInstance(ego, specs.BoundedArray)
        self.assertEqual((ego.shape, ego.dtype), ((16, 16, 3), np.uint8))
        self.assertEqual((ego.minimum, ego.maximum), (0, 255))

    def test_default_limit_is_task_episode_length(self):
        adapter = DmEnvAdapter(self.adapter.env)
        self.assertEqual(adapter.max_episode_steps, self.adapter.env.task.spec.max_episode_steps)
        with self.assertRaises(TypeError):
            DmEnvAdapter(self.adapter.env, cameras=())
        with self.assertRaises(ValueError):
            DmEnvAdapter(self.adapter.env, max_episode_steps=0)

    def test_truncation_at_max_episode_steps(self):
        ts = self.adapter.reset()
        action = hold_pose_action(ts.observation["state"], self.adapter.action_spec())
        for k in range(1, SHORT + 1):
            ts = self.adapter.step(action)
            self.assertEqual(self.adapter.step_count, k)
            if k < SHORT:
                self.assertIs(ts.step_type, dm_env.StepType.MID)
                self.assertEqual(ts.discount, 1.0)
        self.assertIs(ts.step_type, dm_env.StepType.LAST)
        self.assertEqual(ts.discount, 1.0)  # truncation, not termination
        ts = self.adapter.step(action)  # dm_env: the step after LAST resets
        self.assertIs(ts.step_type, dm_env.StepType.FIRST)
        self.assertEqual(self.adapter.step_count, 0)

    def test_termination_has_zero_discount_then_resets(self):
        env = self.adapter.env
        real_step = env.step

        def terminating_step(action):
            obs, reward, _, truncated, info = real_step(action)
            return obs, reward, True, truncated, info

        env.step = terminating_step  # instance attribute shadows the method
        ts = self.adapter.reset()
        ts = self.adapter.step(hold_pose_action(ts.observation["state"]))
        self.assertTrue(ts.last())
        self.assertEqual(ts.discount, 0.0)
        self.assertIs(self.adapter.step(np.zeros(62, np.float32)).step_type, dm_env.StepType.FIRST)

    def test_same_seed_same_first_observation(self):
        kw = {"seed": 123, "sensor_dropout": 0.5}  # dropout masks make observations seed-dependent
        a, b, c = make_adapter(**kw), make_adapter(**kw), make_adapter(seed=124, sensor_dropout=0.5)
        first_a, first_b, first_c = a.reset(), b.reset(), c.reset()
        first_seed = a.last_info["seed"]
        for key in first_a.observation:
            np.testing.assert_array_equal(first_a.observation[key], first_b.observation[key], key)
        masks = "masks/torque"
        self.assertFalse(np.array_equal(first_a.observation[masks], first_c.observation[masks]))
        # later episodes draw new seeds, reproducibly
        second_a, second_b = a.reset(), b.reset()
        self.assertNotEqual(a.last_info["seed"], first_seed)
        self.assertEqual(a.last_info["seed"], b.last_info["seed"])
        for key in second_a.observation:
            np.testing.assert_array_equal(second_a.observation[key], second_b.observation[key], key)
        replay = make_adapter(seed=a.seed_entropy, sensor_dropout=0.5)
        np.testing.assert_array_equal(replay.reset().observation[masks], first_a.observation[masks])
        replay.close()
        for x in (a, b, c):
            x.close()

    def test_physics_shares_live_state(self):
        ts = self.adapter.reset()
        physics = self.adapter.physics
        self.assertIs(physics.data.ptr, self.adapter.env.data)
        self.assertIs(physics.model.ptr, self.adapter.env.model)
        t0 = physics.data.time
        self.adapter.step(hold_pose_action(ts.observation["state"]))
        self.assertAlmostEqual(physics.data.time - t0, self.adapter.env.dt)
        self.assertIs(self.adapter.physics, physics)

    def test_hold_policy_keeps_start_pose(self):
        ts = self.adapter.reset()
        policy = HoldStartPosePolicy(self.adapter.action_spec())
        start = ts.observation["state"]
        action = policy(ts)
        self.adapter.action_spec().validate(action)
        np.testing.assert_allclose(action[0:3], start[STATE_SLICES["left_ee_pos"]])
        np.testing.assert_allclose(action[40:62], start[STATE_SLICES["right_hand_q"]], atol=1e-5)
        for _ in range(SHORT - 1):
            ts = self.adapter.step(policy(ts))
            self.assertEqual(self.adapter.last_info["action_clipped"], 0)
        np.testing.assert_array_equal(policy(ts), action)  # held, not re-read
        for side in ("left", "right"):
            pos = STATE_SLICES[f"{side}_ee_pos"]
            drift = ts.observation["state"][pos] - start[pos]
            self.assertLess(np.linalg.norm(drift), 0.03, side)


def test_launch_viewer_needs_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(RuntimeError, match=r"needs a display \(DISPLAY is unset\)"):
        launch_viewer(TASK)


def test_launch_viewer_needs_glfw_backend(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    with pytest.raises(RuntimeError, match="glfw"):
        launch_viewer(TASK)
