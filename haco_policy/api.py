"""The policy interface every evaluated policy meets, and `load_policy` (DESIGN §8).

A policy has `reset()` and `act(obs) -> action (62,)`; chunked policies also have
`predict_chunk(obs) -> (H, 62)`. `load_policy(spec, env=None)` accepts:

* ``"expert"``: the compliance-regulated scripted expert (needs `env`: it reads
  privileged object state and the sensed forces from the env it is bound to);
* ``"expert-nominal"``: the same operator, its nominal commands executed unregulated;
* ``"random"``: uniform actions in the action box (seeded);
* ``"module:factory"``: any callable returning an object with `reset` and `act`.
Checkpoint directories come with the HACo policy (a later issue).
"""

from __future__ import annotations

import importlib
from typing import Protocol, runtime_checkable

import numpy as np

from haco_bench.errors import HacoError


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: dict) -> np.ndarray: ...


class PolicyLoadError(HacoError, ValueError):
    """A policy spec that cannot be resolved (unknown name, bad factory, missing env)."""


class NominalExpert:
    """The scripted operator's nominal commands, executed as they are."""

    def __init__(self, env) -> None:
        from haco_bench.expert.operator import ScriptedOperator

        self.operator = ScriptedOperator(env)

    def reset(self) -> None:
        self.operator.reset()

    def act(self, obs: dict) -> np.ndarray:
        return self.operator.act(obs)


class CompliantExpert:
    """The scripted operator's commands regulated by the compliance layer (the expert).

    `last_nominal` keeps the nominal action of the last step, for recording.
    """

    def __init__(self, env, params=None) -> None:
        from haco_bench.expert.compliance import ComplianceLayer
        from haco_bench.expert.operator import ScriptedOperator

        self.operator = ScriptedOperator(env)
        if params is None:  # the task's own gains (`[compliance]` in its TOML)
            import dataclasses

            from haco_bench.expert.compliance import ComplianceParams

            table = getattr(env.unwrapped.task.spec, "compliance", None)
            params = ComplianceParams(**dataclasses.asdict(table)) if table else None
        self.layer = ComplianceLayer(env.unwrapped, params)
        self.last_nominal: np.ndarray | None = None

    def reset(self) -> None:
        self.operator.reset()
        self.layer.reset()

    def act(self, obs: dict) -> np.ndarray:
        self.last_nominal = self.operator.act(obs)
        return np.asarray(self.layer.regulate(self.last_nominal), dtype=np.float32)


class RandomPolicy:
    """Uniform random actions in the action box, from its own seeded generator."""

    def __init__(self, action_space, seed: int = 0) -> None:
        self.space = action_space
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        lo, hi = self.space.low, self.space.high
        return self.rng.uniform(lo, hi).astype(np.float32)


def load_policy(spec: str, env=None, **kwargs) -> Policy:
    """Resolve a policy spec (see the module docstring) into a `Policy`."""
    if spec in ("expert", "expert-nominal"):
        if env is None:
            raise PolicyLoadError(f"policy {spec!r} reads privileged state: pass env=")
        return CompliantExpert(env, **kwargs) if spec == "expert" else NominalExpert(env)
    if spec == "random":
        if env is None:
            raise PolicyLoadError("policy 'random' needs env= for its action space")
        return RandomPolicy(env.action_space, **kwargs)
    if ":" in spec:
        module, _, name = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise PolicyLoadError(f"cannot import policy factory {spec!r}: {err}") from None
        policy = factory(**kwargs)
        if not isinstance(policy, Policy):
            raise PolicyLoadError(
                f"{spec!r} returned {type(policy).__name__}, not a policy with reset() and act(obs)"
            )
        return policy
    raise PolicyLoadError(
        f"unknown policy {spec!r}: expected expert, expert-nominal, random or module:factory"
    )
