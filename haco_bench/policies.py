"""The policy interface every evaluated policy meets, and `load_policy` (DESIGN §8).

A policy has `reset()` and `act(obs) -> action (62,)`; chunked policies also have
`predict_chunk(obs) -> (H, 62)`. `load_policy(spec, env=None)` accepts:

* ``"expert"``: the compliance-regulated scripted expert (needs `env`: it reads
  privileged object state and the sensed forces from the env it is bound to);
* ``"expert-nominal"``: the same operator, its nominal commands executed unregulated;
* ``"random"``: uniform actions in the action box (seeded);
* ``"module:factory"``: any callable returning an object with `reset` and `act`; it
  is called with those of ``observation_space``, ``action_space`` and ``device`` that its
  signature names (all of them if it takes ``**kwargs``), so an external policy gets
  observations only, never the env;
* a checkpoint directory: ``config.json`` (its ``"policy"`` key picks the loader in
  ``CHECKPOINT_LOADERS``) and ``model.safetensors``, normalisation stats inside;
* ``"ws://HOST:PORT[?timeout=S]"``: a policy served by ``haco-bench serve`` (or any
  server of `haco_bench.serving.protocol`), checked against `env`'s spaces; ``seed`` is
  the episode seed the server seeds its policy with.

`policy_checksum(spec)` fingerprints what a spec runs (checkpoint files, the source
files of a built-in or factory policy, or the checksum a policy server reports) for
result provenance. `policy_kwargs` and `seed_globals` are what every rollout (evaluation
and collection) does before it loads a policy; `start_episode` is that whole start, in
evaluate's order. Checkpoint loaders are string entry
points (``CHECKPOINT_LOADERS``): haco_bench never imports a policy package until a
checkpoint names it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import inspect
import json
import sys
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

import haco_bench.expert
from haco_bench.errors import HacoError, one_line
from haco_bench.expert.compliance import ComplianceLayer, ComplianceParams
from haco_bench.expert.operator import OperatorError, ScriptedOperator
from haco_bench.serving.client import RemotePolicy, RemotePolicyError, is_remote, remote_info

__all__ = [
    "BUILTIN_POLICIES", "CHECKPOINT_LOADERS", "CompliantExpert", "NominalExpert", "Policy",
    "PolicyLoadError", "RandomPolicy", "checkpoint_config", "load_policy", "policy_checksum",
    "policy_kwargs", "seed_globals", "start_episode",
]  # fmt: skip


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: dict) -> np.ndarray: ...


BUILTIN_POLICIES = ("expert", "expert-nominal", "random")  # numpy only, bound to an env


class PolicyLoadError(HacoError, ValueError):
    """A policy spec that cannot be resolved (unknown name, bad factory, missing env)."""


class NominalExpert:
    """The scripted operator's nominal commands, executed as they are; ``error`` fixes
    its retargeting error (default: drawn per episode, `ScriptedOperator`)."""

    def __init__(self, env, error: OperatorError | None = None) -> None:
        self.operator = ScriptedOperator(env, error=error)

    def reset(self) -> None:
        self.operator.reset()

    def act(self, obs: dict) -> np.ndarray:
        return self.operator.act(obs)


class CompliantExpert:
    """The scripted operator's commands regulated by the compliance layer (the expert).

    `last_nominal` keeps the nominal action of the last step, for recording.
    """

    def __init__(
        self, env, params=None, plan: str = "plan", plan_kwargs=None,
        error: OperatorError | None = None,
    ) -> None:  # fmt: skip
        self.operator = ScriptedOperator(env, plan, plan_kwargs, error)
        if params is None:  # the task's own gains (`[compliance]` in its TOML)
            table = env.unwrapped.task.spec.compliance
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


CHECKPOINT_FILES = ("config.json", "model.safetensors")
# config.json "policy" -> "module:function(dir, device) -> Policy"
CHECKPOINT_LOADERS = {
    "haco": "haco_policy.haco.checkpoint:load",
    "groot": "haco_policy.baselines.groot:load",
    "groot-tactile": "haco_policy.baselines.groot:load",
    "vitacformer": "haco_policy.baselines.vitacformer:load",
    "trex": "haco_policy.baselines.trex:load",
}
FACTORY_KWARGS = ("observation_space", "action_space", "device")
# the trainer, reached by name (haco_bench never imports haco_policy; --help never loads torch)
TRAIN_ARGS = "haco_policy.train:TrainArgs"
TRAIN_RUN = "haco_policy.train:run_training"
KEPT_DIR = "haco_policy.train:kept_dir"  # (run dir, step) -> a kept step's checkpoint dir


def entry_point(target: str) -> Any:
    """The object a ``"module:name"`` string names (imported on first use)."""
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _is_path(spec: str) -> bool:
    return Path(spec).exists() or "/" in spec or spec.startswith(".")


def checkpoint_config(path: str | Path) -> dict:
    """``config.json`` of a checkpoint directory, checked to be loadable (PolicyLoadError)."""
    root = Path(path)
    if not root.is_dir():
        raise PolicyLoadError(f"no checkpoint directory {str(root)!r}")
    missing = [f for f in CHECKPOINT_FILES if not (root / f).is_file()]
    if missing:
        raise PolicyLoadError(f"checkpoint {root} lacks {', '.join(missing)}")
    try:
        config = json.loads((root / "config.json").read_text())
    except (OSError, ValueError) as err:
        raise PolicyLoadError(
            f"checkpoint {root}: config.json is not valid JSON ({one_line(err)})"
        ) from None
    if not isinstance(config, dict) or config.get("policy") not in CHECKPOINT_LOADERS:
        kind = config.get("policy") if isinstance(config, dict) else None
        raise PolicyLoadError(
            f"checkpoint {root}: config.json names policy {kind!r}; known: {sorted(CHECKPOINT_LOADERS)}"
        )
    return config


def _import(target: str, spec: str):
    try:
        return entry_point(target)
    except (ImportError, AttributeError) as err:
        raise PolicyLoadError(f"cannot import policy factory {spec!r}: {err}") from None


def _factory_kwargs(factory, offered: dict) -> dict:
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # builtins without a signature: call with nothing
        return {}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return offered
    return {k: v for k, v in offered.items() if k in params}


def policy_checksum(spec: str) -> str:
    """sha256 of what ``spec`` runs: a checkpoint's files, else the defining source files;
    for a policy server, the checksum it reports of what it serves."""
    if is_remote(spec):
        try:
            return remote_info(spec)["checksum"]
        except RemotePolicyError as err:
            raise PolicyLoadError(str(err)) from None
    h = hashlib.sha256()
    if _is_path(spec) and Path(spec).is_dir():
        for f in sorted(p for p in Path(spec).rglob("*") if p.is_file()):
            h.update(f.relative_to(spec).as_posix().encode() + b"\0" + f.read_bytes())
        return "sha256:" + h.hexdigest()
    if spec in BUILTIN_POLICIES:
        files = [Path(__file__)]
        if spec != "random":
            files += sorted(Path(haco_bench.expert.__file__).parent.rglob("*.py"))
    else:
        module = importlib.import_module(spec.partition(":")[0])
        files = [Path(inspect.getfile(module))]
    h.update(spec.encode() + b"\0")  # expert and expert-nominal share their sources
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return "sha256:" + h.hexdigest()


def load_policy(spec: str, env=None, *, inference: dict | None = None, **kwargs) -> Policy:
    """Resolve a policy spec (see the module docstring) into a `Policy`.

    ``inference``: overrides of a checkpoint's weight-free inference settings (for HACo
    ``flow_steps``, ``noise_scale``, ``execute_steps``, ``rtc_prefix``), passed to its
    loader; any other spec refuses them."""
    if is_remote(spec):
        if inference:
            raise PolicyLoadError(
                f"inference settings {dict(inference)} belong to the server: haco-bench serve --inference"
            )
        if env is None:
            raise PolicyLoadError(f"policy server {spec!r} is checked against the env: pass env=")
        seed = kwargs.get("seed", 0)
        try:
            return RemotePolicy(spec, env.observation_space, env.action_space, seed)
        except RemotePolicyError as err:
            raise PolicyLoadError(str(err)) from None
    if inference and not _is_path(spec):
        raise PolicyLoadError(
            f"inference settings {dict(inference)} apply to checkpoint directories only, not {spec!r}"
        )
    if spec in ("expert", "expert-nominal"):
        if env is None:
            raise PolicyLoadError(f"policy {spec!r} reads privileged state: pass env=")
        return CompliantExpert(env, **kwargs) if spec == "expert" else NominalExpert(env)
    if spec == "random":
        if env is None:
            raise PolicyLoadError("policy 'random' needs env= for its action space")
        return RandomPolicy(env.action_space, **kwargs)
    if _is_path(spec):
        config = checkpoint_config(spec)
        loader = _import(CHECKPOINT_LOADERS[config["policy"]], spec)
        return loader(spec, device=kwargs.get("device", "cpu"), **(inference or {}))
    if ":" in spec:
        factory = _import(spec, spec)
        offered = dict(kwargs)
        if env is not None:
            offered.setdefault("observation_space", env.observation_space)
            offered.setdefault("action_space", env.action_space)
        policy = factory(**_factory_kwargs(factory, offered))
        if not isinstance(policy, Policy):
            raise PolicyLoadError(
                f"{spec!r} returned {type(policy).__name__}, not a policy with reset() and act(obs)"
            )
        return policy
    raise PolicyLoadError(
        f"unknown policy {spec!r}: expected expert, expert-nominal, random, module:factory "
        "or a checkpoint directory"
    )


def policy_kwargs(
    policy: str, seed: int, device: str, inference: tuple[tuple[str, float], ...] = ()
) -> dict[str, Any]:
    """What ``load_policy`` gets besides the env: random's and a policy server's seed, a
    learned policy's device, a checkpoint's inference overrides."""
    extra = {"inference": dict(inference)} if inference else {}
    if policy == "random" or is_remote(policy):
        return {"seed": int(seed)} | extra
    return extra if policy in BUILTIN_POLICIES else {"device": device} | extra


def seed_globals(seed: int, policy: str) -> None:
    """Seed numpy's and torch's global generators, and run torch on one intra-op thread.

    torch is imported first for every policy that may use it (seeding only an already
    imported torch would leave the first episode of each worker process unseeded), and
    the thread count changes how torch's CPU kernels sum, so an in-process episode runs
    on one thread as a worker process does (docs/reproducibility.md)."""
    np.random.seed(seed % 2**32)
    if policy not in BUILTIN_POLICIES or "torch" in sys.modules:
        import torch

        torch.manual_seed(seed)
        torch.set_num_threads(1)


def start_episode(
    env: Any,
    seed: int,
    policy: str,
    device: str = "cpu",
    inference: tuple[tuple[str, float], ...] = (),
) -> tuple[dict, dict, Policy]:
    """Start episode ``seed`` as ``haco-bench evaluate`` does: seed the global generators,
    reset ``env``, then load ``policy`` for it and reset it; returns ``(obs, info,
    policy)``. The order is part of what makes a rollout the evaluated one: a tool or a
    collection that starts its episodes here replays evaluate's trajectories bitwise."""
    seed_globals(int(seed), policy)
    obs, info = env.reset(seed=int(seed))
    agent = load_policy(policy, env=env, **policy_kwargs(policy, int(seed), device, inference))
    agent.reset()
    return obs, info, agent
