"""Policy factories for the evaluation tests (`module:factory` specs: tests.fake_policies:NAME)."""

from __future__ import annotations

import numpy as np


class Hold:
    """Holds the start pose read from the first observation (a well-behaved policy)."""

    def __init__(self, fault: str | None = None, at: int = 3) -> None:
        self.fault, self.at, self.t, self.first = fault, at, 0, None

    def reset(self) -> None:
        self.t, self.first = 0, None

    def act(self, obs):
        from haco_bench.dm_env_adapter import hold_pose_action

        self.t += 1
        if self.first is None:
            self.first = hold_pose_action(obs["state"])
        a = self.first.copy()
        if self.t >= self.at:
            if self.fault == "nan":
                a[5] = np.nan
            elif self.fault == "shape":
                return a[:40]
            elif self.fault == "raise":
                raise RuntimeError("policy exploded")
        return a


def hold():
    return Hold()


def nan_at_3():
    return Hold("nan")


def wrong_shape():
    return Hold("shape")


def raises_in_act():
    return Hold("raise")


def raises_at_load():
    raise RuntimeError("weights not found")


def needs_spaces(observation_space, action_space):
    """A factory that declares the spaces it wants (the loader passes only those)."""
    assert "state" in observation_space.spaces and action_space.shape == (62,)
    return Hold()


class FakeLeRobotPolicy:
    """Stands in for a LeRobot policy: select_action(batch) -> (1, 62) tensor."""

    def __init__(self) -> None:
        self.batches = []

    def reset(self) -> None:
        self.batches.clear()

    def select_action(self, batch):
        import torch

        from haco_bench.dm_env_adapter import hold_pose_action

        assert batch["observation.state"].shape == (1, 130)
        assert batch["observation.tactile.wrench"].shape == (1, 10, 9, 6)
        self.batches.append(batch)
        state = batch["observation.state"][0].numpy()
        return torch.as_tensor(hold_pose_action(state))[None]
