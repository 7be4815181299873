"""What a task module provides to the env: objects, randomisation, success, failures."""

from __future__ import annotations

import abc
import dataclasses
import functools
import importlib
import math
from typing import ClassVar

import mujoco
import numpy as np

from haco_bench.errors import UnknownTask
from haco_bench.sim import constants as C
from haco_bench.sim.contacts import all_normal_forces, grouped_forces, sets_touch
from haco_bench.sim.scene import new_spec
from haco_bench.tasks.spec import TaskSpec, load_spec

# Task name -> "module:Class"; a module is imported only when its task is made.
TASKS = {
    "unscrew_cap": "haco_bench.tasks.unscrew_cap:UnscrewCap",
    "draw_balloon": "haco_bench.tasks.draw_balloon:DrawBalloon",
    "squeeze_toothpaste": "haco_bench.tasks.squeeze_toothpaste:SqueezeToothpaste",
    "open_book": "haco_bench.tasks.open_book:OpenBook",
    "insert_card": "haco_bench.tasks.insert_card:InsertCard",
}


@dataclasses.dataclass
class TaskStatus:
    """One control step's verdict: the success condition now, a failure reason, progress."""

    success_condition: bool
    failure: str | None
    progress: float
    terms: dict[str, float]


class Task(abc.ABC):
    """One task: subclasses add objects to the scene and judge the episode from physics."""

    name: ClassVar[str]
    spec_cls: ClassVar[type[TaskSpec]]
    failure_reasons: ClassVar[tuple[str, ...]]
    integrator: ClassVar[str] = "implicitfast"

    def __init__(self, spec: TaskSpec | None = None) -> None:
        self.spec = spec or load_spec(self.spec_cls, self.name)

    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, joints, equalities to the scene spec."""

    @abc.abstractmethod
    def bind(self, model: mujoco.MjModel) -> None:
        """Look up ids by name once."""

    @abc.abstractmethod
    def reset(
        self, model: mujoco.MjModel, pristine: mujoco.MjModel, data: mujoco.MjData,
        rng: np.random.Generator,
    ) -> None:  # fmt: skip
        """Randomise model parameters (from `pristine` values) and set the object state."""

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:  # noqa: B027
        """Runtime physics events at a control step (e.g. a thread running out); none by
        default."""

    def decorate(self, model: mujoco.MjModel, data: mujoco.MjData, scene: mujoco.MjvScene) -> None:  # noqa: B027
        """Add task marks (e.g. ink) to a scene about to be rendered; none by default."""

    @abc.abstractmethod
    def evaluate(self, model: mujoco.MjModel, data: mujoco.MjData) -> TaskStatus:
        """Success condition, failure reason and progress from the current physics state."""

    @abc.abstractmethod
    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Start poses [(pos (3,), rot (3, 3))] of the left and right EE, world frame."""

    def initial_hand_q(self) -> np.ndarray:
        """(44,) start joint positions of both hands (open)."""
        return np.zeros(44)

    def privileged_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Object state for scripted experts (never part of the observation)."""
        return {}


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: the geoms of either hand (the robot's collision types)."""
    return (model.geom_contype == C.CONTYPE["left"]) | (model.geom_contype == C.CONTYPE["right"])


def robot_normal_forces(
    model: mujoco.MjModel, data: mujoco.MjData, group_of_geom: np.ndarray, n_groups: int,
    robot_geom: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """(n_groups,) total normal force, N, of the robot's geoms on each group of object geoms
    (``group_of_geom``: (ngeom,) the group of each geom, -1 for none), summed over the
    contacts between a robot geom and a grouped one, in contact order."""
    out = np.zeros(n_groups)
    n = data.ncon
    if n:
        force = all_normal_forces(model, data)
        grouped_forces(n, data.contact.geom, force, group_of_geom, robot_geom, out)
    return out


def geom_sets_touch(data: mujoco.MjData, first: np.ndarray, second: np.ndarray) -> bool:
    """Some active contact is between a geom of ``first`` and one of ``second`` ((ngeom,)
    bool masks)."""
    return bool(sets_touch(data.ncon, data.contact.geom, first, second))


def norm3(v: np.ndarray) -> float:
    """‖v‖ of a 3-vector on plain floats (np.linalg.norm's numbers, without its overhead)."""
    x, y, z = v.tolist()
    return math.sqrt((x * x + y * y) + z * z)


def uniform(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    """One draw from U(lo, hi) of a spec's ``[lo, hi]`` randomisation range."""
    return float(rng.uniform(*lohi))


def set_free_pose(data: mujoco.MjData, qadr: int, pos: np.ndarray, rot: np.ndarray) -> None:
    """Put a free joint (qpos address ``qadr``) at world position ``pos``, rotation ``rot``."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, dtype=np.float64).ravel())
    data.qpos[qadr : qadr + 7] = np.r_[pos, quat]


def task_class(name: str) -> type[Task]:
    """The Task subclass registered as `name` (e.g. "unscrew_cap")."""
    try:
        module, cls = TASKS[name].split(":")
    except KeyError:
        raise UnknownTask(f"unknown task {name!r}; known: {sorted(TASKS)}") from None
    return getattr(importlib.import_module(module), cls)


@functools.lru_cache(maxsize=16)
def compiled_model(cls: type[Task], spec: TaskSpec) -> mujoco.MjModel:
    """The scene + robot + task objects compiled once per task spec (treat as read-only)."""
    mjspec = new_spec(integrator=cls.integrator)
    cls(spec).build(mjspec)
    return mjspec.compile()
