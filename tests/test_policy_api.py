"""haco_bench.policies: the policy loader and the scripted operator behind the experts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import haco_bench  # noqa: F401  (registers HACo/*)
from haco_bench.policies import start_episode
from haco_policy import Policy, PolicyLoadError, load_policy


class _Fake:
    def reset(self) -> None:
        pass

    def act(self, obs):
        return np.zeros(62, dtype=np.float32)


def fake_factory():
    return _Fake()


def not_a_policy():
    return object()


@pytest.fixture
def env():
    e = gym.make("HACo/UnscrewCap-v0", cameras=())
    yield e
    e.close()


def test_errors_are_one_line_and_name_the_spec(env):
    with pytest.raises(PolicyLoadError, match="unknown policy 'nope'"):
        load_policy("nope", env=env)
    with pytest.raises(PolicyLoadError, match="pass env="):
        load_policy("expert")
    with pytest.raises(PolicyLoadError, match="cannot import policy factory"):
        load_policy("no_such_module:make")
    with pytest.raises(PolicyLoadError, match="returned object, not a policy"):
        load_policy("test_policy_api:not_a_policy")


def test_factory_and_random_policies(env):
    assert isinstance(load_policy("test_policy_api:fake_factory"), Policy)
    obs, _ = env.reset(seed=0)
    a, b = load_policy("random", env=env, seed=3), load_policy("random", env=env, seed=3)
    x, y = a.act(obs), b.act(obs)
    assert np.array_equal(x, y) and env.action_space.contains(x)


def test_experts_run_the_scripted_plan(env):
    """The nominal operator follows the task plan (the cap turns); the expert's commands
    differ from the nominal ones once the fingertips press (the compliance layer acts)."""
    obs, _ = env.reset(seed=1)
    expert = load_policy("expert", env=env)
    expert.reset()
    differ, info = 0, {}
    for _ in range(120):
        action = expert.act(obs)
        differ += not np.allclose(action, expert.last_nominal, atol=1e-6)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["failure"] is None and info["task/cap_turns"] > 0.05
    assert differ > 10


def test_every_trainable_policy_type_has_its_checkpoint_loader():
    """haco_bench's loader table (it never imports haco_policy) and the trainer's registry
    name the same loaders, and every entry point resolves to what it names."""
    import importlib

    import torch

    from haco_bench.policies import CHECKPOINT_LOADERS
    from haco_policy.registry import POLICY_TYPES

    assert {k: v.load for k, v in POLICY_TYPES.items()} == CHECKPOINT_LOADERS
    for name, ptype in POLICY_TYPES.items():
        config = ptype.config_cls()(**dict(ptype.defaults))
        assert config.policy == name
        module, _, func = CHECKPOINT_LOADERS[name].partition(":")
        assert callable(getattr(importlib.import_module(module), func))
        assert isinstance(ptype.model_cls()(config), torch.nn.Module)


def test_start_episode_seeds_resets_and_loads_as_evaluate_does(env):
    def first_actions(seed: int) -> tuple[np.ndarray, np.ndarray]:
        obs, info, policy = start_episode(env, seed, "random")
        acts = [policy.act(obs)]
        for _ in range(3):
            obs, *_ = env.step(acts[-1])
            acts.append(policy.act(obs))
        return obs["state"], np.stack(acts)

    state_a, acts_a = first_actions(7)
    state_b, acts_b = first_actions(7)  # the same env, started again: the same episode
    _, acts_c = first_actions(8)
    assert np.array_equal(state_a, state_b) and np.array_equal(acts_a, acts_b)
    assert not np.array_equal(acts_a, acts_c)
