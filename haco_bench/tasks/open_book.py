"""HACo/OpenBook-v0: separate an interior section of a book's pages with the thumb, turn it
across the spine, hold the book open.

## Description
The book lies on a plinth (a stand whose edge the fore-edge overhangs, so a thumb can
reach the whole edge) with its spine along x. The back cover, with the binding, is a free
body; the page blocks (each a rigid plate standing for a few sheets) and the front cover
are plates hinged to it (DESIGN §11: page plates on spine hinges), all on one spine axis
at the top of the stack, each plate offset below it by its depth in the stack. A common
axis is what lets a section turn as one: plates hinged each at its own height stay
parallel only while their hinge offsets keep them apart, which they stop doing by about
20° (they then jam or fan), and turned over, the common axis puts the top plate lowest,
as in a real book. A plate turns about -x: 0 flat, 180° lying over the spine (a turned
section settles a little past that onto the plinth's far side); it rests on its hinge's
lower limit when flat, so each hinge carries its plate's weight and the plates do not
touch until pressed. A small hinge stiffness is the pages' bend at the spine. Plates
collide with each other, the plinth and the hands (not with the back cover they hang
from).

The thumb separates the section by friction: its pad, pressed into the fore-edge inside
the stack and drawn up, lifts the plates it touches and every plate above them; carried
round the spine, it turns that section over. The left hand's fingertips then hold the
book open.

## Success and Failure
The task measures each plate's turn angle, each hinge's load (the force between plate and
back cover, from ``mj_rnePostConstraint``: the ``tear`` signal), and whether the turned
plates form an interior section (every plate above some interior block turned past the
spine, every one below it still flat). Success: an interior section turned past the
spine (every plate above some block past ``turned_deg``, the rest flat, at least two of
each) and held open there by the left hand (touching the turned section), for
``success_hold_s`` (1 s). Progress: the front cover's turn / ``turned_deg`` while at
least two plates stay flat (under ``flat_deg``). Failures come from the physics: ``tear``
(one plate's hinge load over the limit: a thumb pushing into the edge or wrenching the
section loads the spine), ``crumple`` (the hands' normal force on the page blocks over
the limit), ``drop`` (the book shoved along or lifted off its plinth). Success and
failure terminate the episode; ``max_episode_steps`` truncates it. The task's measures
(section plates, held open, front cover angle, flat plates, the largest hinge load, the
hands' force on the pages, how far the book moved) are in ``info`` under ``task/``.

## Starting State
The book closed on its plinth, every plate flat. The left hand's fingers point down over
the book's far side; the right hand is in its thumb pose, the thumb 5 cm out from the
fore-edge. ``[randomization]`` draws, from the episode seed: the book's place (along the
spine and across it), the page blocks' mass, page and cover friction, and the spine
stiffness.

## Arguments
``gym.make("HACo/OpenBook-v0", **kwargs)`` passes ``kwargs`` to
``haco_bench.envs.base.HACoEnv``: ``cameras``, ``image_size``, ``deform_res``,
``sensor_dropout``, ``render_mode``, ``render_size``. The task's own parameters (book and
plinth geometry, page blocks, limits, randomisation, the scripted expert's plan and
gains) are the spec ``tasks/open_book.toml``; ``OpenBook(spec)`` takes an
``OpenBookSpec`` in its place.

## Version History
* v0: first version.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.poses import BRACE_ROT, THUMB_ROT, flat_hand_q, thumb_hand_q
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import (
    Task,
    TaskStatus,
    geom_sets_touch,
    robot_geoms,
    robot_normal_forces,
    uniform,
)
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec

_GAP = 0.0001  # between neighbouring plates at rest, m (no contacts until pressed)
_OVERHANG = 0.02  # fore-edge past the plinth's edge, m


@dataclasses.dataclass(frozen=True, kw_only=True)
class Book:
    x_m: float
    spine_y_m: float
    width_m: float
    length_m: float
    cover_thickness_m: float
    cover_mass_kg: float
    plinth_height_m: float
    base_mass_kg: float
    blocks: int
    block_thickness_m: float
    block_mass_kg: float
    page_friction: float
    spine_stiffness_nm_per_rad: float
    spine_damping_nms_per_rad: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    tear_force_n: float
    crumple_force_n: float
    turned_deg: float
    flat_deg: float
    drop_distance_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Randomization:
    book_x_m: tuple[float, float]
    book_y_m: tuple[float, float]
    block_mass_scale: tuple[float, float]
    friction: tuple[float, float]
    spine_stiffness_scale: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    split_height_m: float
    press_depth_m: float
    turn_deg: float
    turn_speed_deg_s: float
    hold_depth_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class OpenBookSpec(TaskSpec):
    book: Book
    limits: Limits
    randomization: Randomization
    plan: Plan
    compliance: ComplianceSpec


def interior_section(angles_deg: np.ndarray, turned_deg: float, flat_deg: float) -> int:
    """Number of plates (counted from the top: the front cover last in ``angles_deg``) in
    a turned interior section: all plates above some block turned past ``turned_deg``, all
    below it under ``flat_deg``, at least two turned and two left; 0 if there is none."""
    a = np.asarray(angles_deg)
    k = int((a > turned_deg).sum())
    if not 2 <= k <= len(a) - 2:
        return 0
    ok = np.all(a[-k:] > turned_deg) and np.all(a[:-k] < flat_deg)
    return k if ok else 0


class BookPhysics:
    """The book and its plinth: building, angles, hinge loads (the task: `OpenBook`)."""

    def __init__(self, spec: OpenBookSpec) -> None:
        self.spec = spec

    def base_z(self) -> float:
        """Height of the plinth's top, where the back cover lies."""
        return TABLE_Z + self.spec.book.plinth_height_m

    def plate_heights(self) -> np.ndarray:
        """(blocks + 1,) heights above the back cover's underside of the page blocks' and
        the front cover's (last) centre planes when flat, m."""
        b = self.spec.book
        z = b.cover_thickness_m + _GAP
        out = []
        for k in range(b.blocks + 1):
            t = b.block_thickness_m if k < b.blocks else b.cover_thickness_m
            out.append(z + t / 2)
            z += t + _GAP
        return np.array(out)

    def axis_height(self) -> float:
        """The spine axis above the back cover's underside: the top of the stack."""
        b = self.spec.book
        return float(self.plate_heights()[-1] + b.cover_thickness_m / 2)

    def build(self, spec: mujoco.MjSpec) -> None:
        b = self.spec.book
        obj = dict(contype=C.CONTYPE["object"], conaffinity=C.CONAFFINITY["object"])
        box = mujoco.mjtGeom.mjGEOM_BOX
        hx, hw = b.length_m / 2, b.width_m / 2
        top = self.base_z()
        y0, y1 = b.spine_y_m - b.width_m + _OVERHANG, b.spine_y_m + b.width_m + 0.01
        plinth = spec.worldbody.add_body(
            name="plinth", pos=(b.x_m, (y0 + y1) / 2, (TABLE_Z + top) / 2)
        )
        plinth.add_geom(
            name="plinth_geom", type=box, size=(hx + 0.01, (y1 - y0) / 2, (top - TABLE_Z) / 2),
            rgba=(0.45, 0.4, 0.35, 1), **obj,
        )  # fmt: skip
        base = spec.worldbody.add_body(name="book", pos=(b.x_m, b.spine_y_m, top))
        base.add_freejoint(name="book_free")
        cover = (0.25, 0.12, 0.1, 1)
        base.add_geom(
            name="book_back", type=box, size=(hx, hw, b.cover_thickness_m / 2),
            pos=(0, -hw, b.cover_thickness_m / 2), mass=b.base_mass_kg, rgba=cover,
            friction=(0.6, 0.005, 0.0001), **obj,
        )  # fmt: skip
        heights = self.plate_heights()
        axis_z = self.axis_height()
        for k, z in enumerate(heights):
            is_cover = k == b.blocks
            t = b.cover_thickness_m if is_cover else b.block_thickness_m
            name = "book_front" if is_cover else f"book_block{k}"
            plate = base.add_body(name=name, pos=(0, 0, axis_z))
            plate.add_joint(
                name=f"{name}_spine", type=mujoco.mjtJoint.mjJNT_HINGE, axis=(-1, 0, 0),
                range=(0.0, np.pi * 200 / 180), limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                stiffness=b.spine_stiffness_nm_per_rad, damping=b.spine_damping_nms_per_rad,
                armature=1e-5,
            )  # fmt: skip
            shade = 0.97 - 0.02 * (k % 2)
            plate.add_geom(
                name=f"{name}_geom", type=box, size=(hx * (1.0 if is_cover else 0.97), hw, t / 2),
                pos=(0, -hw, z - axis_z), mass=b.cover_mass_kg if is_cover else b.block_mass_kg,
                rgba=cover if is_cover else (shade, shade, shade * 0.95, 1),
                friction=(b.page_friction, 0.005, 0.0001), **obj,
            )  # fmt: skip

    def bind(self, model: mujoco.MjModel) -> None:
        b = self.spec.book
        self.book = model.body("book").id
        self.book_q = model.joint("book_free").qposadr[0]
        names = [f"book_block{k}" for k in range(b.blocks)] + ["book_front"]
        self.plates = np.array([model.body(n).id for n in names])
        self.plate_geoms = np.array([model.geom(f"{n}_geom").id for n in names])
        self.plate_q = np.array([model.joint(f"{n}_spine").qposadr[0] for n in names])
        self.plate_v = np.array([model.joint(f"{n}_spine").dofadr[0] for n in names])

    def angles_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(blocks + 1,) each plate's turn about the spine, degrees (0 flat, 180 over)."""
        return np.degrees(data.qpos[self.plate_q])

    def hinge_loads(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """(blocks + 1,) magnitude of the force each plate's spine hinge transmits, N (the
        interaction force between plate and back cover: at rest the plate's weight)."""
        mujoco.mj_rnePostConstraint(model, data)
        return np.linalg.norm(data.cfrc_int[self.plates, 3:], axis=1)

    def turned_top(
        self, model: mujoco.MjModel, data: mujoco.MjData, y: float | None = None
    ) -> float:
        """Height (world z) of the turned plates' upper surface at ``y`` (default a third
        of the width past the spine), the book's middle along x; the plinth's top if
        nothing is turned."""
        b = self.spec.book
        book = data.xpos[self.book]
        y = book[1] + b.width_m / 3 if y is None else y
        top = self.base_z()
        for k in np.flatnonzero(self.angles_deg(data) > 90.0):
            g = self.plate_geoms[k]
            rot = data.geom_xmat[g].reshape(3, 3)
            n = rot[:, 2] if rot[2, 2] > 0 else -rot[:, 2]  # the face looking up
            p0 = data.geom_xpos[g] + n * model.geom_size[g, 2]
            if abs(n[2]) > 1e-6:
                top = max(top, p0[2] - (n[1] * (y - p0[1]) + n[0] * (book[0] - p0[0])) / n[2])
        return float(top)


class OpenBook(Task):
    name = "open_book"
    spec_cls = OpenBookSpec
    failure_reasons = ("tear", "crumple", "drop")
    spec: OpenBookSpec

    def __init__(self, spec: OpenBookSpec | None = None) -> None:
        super().__init__(spec)
        self.physics = BookPhysics(self.spec)

    # ------------------------------------------------------------------------- building
    def build(self, spec: mujoco.MjSpec) -> None:
        self.physics.build(spec)

    def bind(self, model: mujoco.MjModel) -> None:
        ph = self.physics
        ph.bind(model)
        self.book = ph.book
        self.page_group = np.full(model.ngeom, -1)  # hand_page_force: one group, the blocks
        self.page_group[ph.plate_geoms[:-1]] = 0  # (the front cover is board)
        self.left_geom = model.geom_contype == C.CONTYPE["left"]
        self.robot_geom = robot_geoms(model)
        self.plate_index = np.full(model.ngeom, -1)
        self.plate_index[ph.plate_geoms] = np.arange(len(ph.plate_geoms))
        self._start = np.zeros(3)

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r, ph = self.spec.randomization, self.physics
        blocks = ph.plates[:-1]
        model.body_mass[blocks] = pristine.body_mass[blocks] * uniform(rng, r.block_mass_scale)
        mu = uniform(rng, r.friction)
        g = ph.plate_geoms
        model.geom_friction[g, 0] = pristine.geom_friction[g, 0] * mu
        j = model.dof_jntid[ph.plate_v]
        model.jnt_stiffness[j] = pristine.jnt_stiffness[j] * uniform(rng, r.spine_stiffness_scale)
        data.qpos[ph.book_q : ph.book_q + 2] += [uniform(rng, r.book_x_m), uniform(rng, r.book_y_m)]
        mujoco.mj_kinematics(model, data)
        self._start = data.xpos[self.book].copy()

    # -------------------------------------------------------------------------- judging
    def hand_page_force(self, model, data) -> float:
        """Total normal force of the hands on the page blocks, N."""
        return float(robot_normal_forces(model, data, self.page_group, 1, self.robot_geom)[0])

    def left_holds(self, data, plates: np.ndarray) -> bool:
        """The left hand touches one of ``plates`` (indices into the plate list)."""
        if len(plates) == 0:
            return False
        return geom_sets_touch(data, np.isin(self.plate_index, plates), self.left_geom)

    def evaluate(self, model, data) -> TaskStatus:
        lim, ph = self.spec.limits, self.physics
        ang = ph.angles_deg(data)
        loads = ph.hinge_loads(model, data)
        press = self.hand_page_force(model, data)
        moved = float(np.linalg.norm(data.xpos[self.book] - self._start))
        failure = None
        if loads.max() > lim.tear_force_n:
            failure = "tear"
        elif press > lim.crumple_force_n:
            failure = "crumple"
        elif moved > lim.drop_distance_m:
            failure = "drop"
        k = interior_section(ang, lim.turned_deg, lim.flat_deg)
        held = k > 0 and self.left_holds(data, np.arange(len(ang) - k, len(ang)))
        # progress: how far the top plate has gone round, while at least two stay flat
        left = int((ang < lim.flat_deg).sum())
        progress = float(np.clip(ang[-1] / lim.turned_deg, 0.0, 1.0)) if left >= 2 else 0.0
        terms = {
            "section_plates": float(k), "held_open": float(held), "front_deg": float(ang[-1]),
            "flat_plates": float(left), "max_hinge_load_n": float(loads.max()),
            "hand_page_force_n": press, "book_moved_m": moved,
        }  # fmt: skip
        return TaskStatus(held, failure, progress, terms)

    # ----------------------------------------------------------------------- start pose
    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Left: fingers down over the book's far side; right: the thumb 5 cm out from
        the fore-edge."""
        b = self.spec.book
        return [
            (np.array([b.x_m - 0.08, b.spine_y_m + 0.2, TABLE_Z + 0.3]), BRACE_ROT),
            (np.array([b.x_m - 0.07, b.spine_y_m - b.width_m - 0.12, TABLE_Z + 0.22]), THUMB_ROT),
        ]

    def initial_hand_q(self) -> np.ndarray:
        return np.r_[flat_hand_q(), thumb_hand_q()]

    def privileged_state(self, model, data) -> dict[str, np.ndarray]:
        ph = self.physics
        return {"book_pos": data.xpos[self.book].copy(), "plate_deg": ph.angles_deg(data)}
