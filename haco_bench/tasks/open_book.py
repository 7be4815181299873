"""HACo/OpenBook-v0: separate an interior section of a book's pages with the thumb, turn it
across the spine, hold the book open.

## Description
The book lies on a plinth (a stand whose edge the fore-edge overhangs, so a thumb can
reach the whole edge) with its spine along x. The back cover, with the binding, is a free
body; the page blocks (each a plate standing for ``sheets_per_block`` sheets) and the
front cover are plates hinged to it (DESIGN §11: page plates on spine hinges), all on one
spine axis at the top of the stack, each plate offset below it by its depth in the stack.
A common axis is what lets a section turn as one: plates hinged each at its own height
stay parallel only while their hinge offsets keep them apart, which they stop doing by
about 20° (they then jam or fan), and turned over, the common axis puts the top plate
lowest, as in a real book. A plate turns about -x: 0 flat, 180° lying over the spine (a
turned section settles a little past that onto the plinth's far side); it rests on its
hinge's lower limit when flat, so each hinge carries its plate's weight and the plates do
not touch until pressed. A small hinge stiffness is the binding's pull back.

Each block ends ``flap_length_m`` short of the fore-edge in a flap hinged to it on an
axis parallel to the spine: the paper's bend where the thumb acts. Its stiffness is the
sheets' bending stiffness added up, n B W / L_f (`flap_stiffness`); bent tighter than
``set_radius_m`` (`flap_yield`: L_f / R_set) it takes a permanent set (``springyield``):
a fold shows in the geometry. Plates and flaps collide with each other, the plinth and
the hands (not with the back cover they hang from). docs/physical-limits.md
gives every figure's basis.

The thumb separates the section by friction: its pad, pressed into the fore-edge inside
the stack and drawn up, lifts the blocks it touches and every plate above them; carried
round the spine, it turns that section over. The left hand's fingertips then hold the
book open.

## Success and Failure
Success: a cleanly turned section (`turned_section`: every plate above a split past
``turned_deg``, every one below it under ``flat_deg``) of ``section_blocks`` blocks (the
middle of the book) held open by the left hand (touching it) for ``success_hold_s``.
Progress (`section_progress`): how far such a section has gone round, its least-turned
plate's angle / ``turned_deg`` (the front cover alone counts nothing); 0 at reset.
Failures come from the physics: ``tear`` (a spine hinge's force across its block's face
over ``tear_force_n``: what tears a page out of its binding, `hinge_normal_loads`),
``crumple`` (a flap's permanent set over ``crumple_set_deg``: a page edge folded),
``wrong_section`` (a cleanly turned section with too few or too many blocks, the front
cover alone included), ``drop`` (the book shoved along or lifted off its plinth). Success
and failure terminate the episode; ``max_episode_steps`` truncates it. The task's measures
(the section's blocks, held open, front cover angle, flat plates, the largest tear load,
fold set and flap bend, the hands' normal force on the pages, how far the book moved) are
in ``info`` under ``task/``.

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
import numba
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.poses import BRACE_ROT, THUMB_ROT, flat_hand_q, thumb_hand_q
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import (
    Task,
    TaskStatus,
    geom_sets_touch,
    norm3,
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
    sheets_per_block: int
    sheet_bending_stiffness_nm: float
    set_radius_m: float
    flap_length_m: float
    flap_damping_nms_per_rad: float
    page_friction: float
    spine_stiffness_nm_per_rad: float
    spine_damping_nms_per_rad: float

    def __post_init__(self) -> None:
        if not 0.0 < self.flap_length_m < self.width_m / 2:
            raise ValueError(
                f"book.flap_length_m must be in (0, width_m / 2 = {self.width_m / 2}), "
                f"got {self.flap_length_m}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    tear_force_n: float
    crumple_set_deg: float
    section_blocks: tuple[int, int]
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


def turned_section(angles_deg: np.ndarray, turned_deg: float, flat_deg: float) -> int:
    """Number of plates (counted from the top: the front cover last in ``angles_deg``) in a
    cleanly turned section: every plate above a split past ``turned_deg``, every one below
    it under ``flat_deg``; 0 if there is no such split."""
    a = np.asarray(angles_deg, dtype=float).tolist()  # a few plates: plain floats are cheaper
    k = sum(x > turned_deg for x in a)
    if k == 0:
        return 0
    split = len(a) - k
    clean = all(x > turned_deg for x in a[split:]) and all(x < flat_deg for x in a[:split])
    return k if clean else 0


def section_progress(
    angles_deg: np.ndarray, turned_deg: float, flat_deg: float, band: tuple[int, int]
) -> float:
    """How far an interior section has gone round, in [0, 1]: over the splits whose
    section holds ``band`` blocks (the front cover, last, not counted) and whose plates
    below are all under ``flat_deg``, the largest least turn of the section's plates /
    ``turned_deg`` (the cover alone turned gives 0)."""
    a = np.asarray(angles_deg, dtype=float).tolist()
    n = len(a)
    best = 0.0
    for blocks in range(band[0], band[1] + 1):
        j = n - 1 - blocks  # the section is a[j:]
        if 0 <= j and all(x < flat_deg for x in a[:j]):
            best = max(best, min(a[j:]) / turned_deg)
    return min(max(best, 0.0), 1.0)


def flap_stiffness(book: Book) -> float:
    """A flap's hinge stiffness, N·m/rad: the block's sheets bend together (stiffnesses
    add), n B W / L_f for n sheets of bending stiffness B per width over the page length W."""
    b = book
    return b.sheets_per_block * b.sheet_bending_stiffness_nm * b.length_m / b.flap_length_m


def flap_yield(book: Book) -> float:
    """Flap bend at which the paper takes a permanent set, rad: a bend θ over the flap's
    length L_f has curvature θ / L_f, which reaches 1 / ``set_radius_m`` at L_f / R_set."""
    return book.flap_length_m / book.set_radius_m


@numba.njit(cache=True, nogil=True)
def _normal_loads(cfrc_int, xmat, plates, out):
    """out (n,) = |f · z| per plate: the hinge force (``cfrc_int``'s force part, world) on
    the plate's local z (its ``xmat``'s column 2), summed in numpy's einsum order."""
    for i in range(len(plates)):
        p = plates[i]
        f, r = cfrc_int[p], xmat[p]
        out[i] = abs((f[3] * r[2] + f[4] * r[5]) + f[5] * r[8])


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
        lf, w = b.flap_length_m, b.width_m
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
            page = dict(friction=(b.page_friction, 0.005, 0.0001), **obj)
            if is_cover:
                plate.add_geom(
                    name=f"{name}_geom", type=box, size=(hx, hw, t / 2), pos=(0, -hw, z - axis_z),
                    mass=b.cover_mass_kg, rgba=cover, **page,
                )  # fmt: skip
                continue
            # a block: a rigid plate from the spine to the flap's hinge, then the flap (the
            # paper's bend near the fore-edge: stiffness n B W / L_f, a set past L_f / R_set)
            colour = (shade, shade, shade * 0.95, 1)
            plate.add_geom(
                name=f"{name}_geom", type=box, size=(hx * 0.97, (w - lf) / 2, t / 2),
                pos=(0, -(w - lf) / 2, z - axis_z), mass=b.block_mass_kg * (w - lf) / w,
                rgba=colour, **page,
            )  # fmt: skip
            flap = plate.add_body(name=f"{name}_flap", pos=(0, -(w - lf), z - axis_z))
            flap.add_joint(
                name=f"{name}_fold", type=mujoco.mjtJoint.mjJNT_HINGE, axis=(-1, 0, 0),
                stiffness=flap_stiffness(b), springyield=flap_yield(b),
                damping=b.flap_damping_nms_per_rad,
                armature=1e-5,  # implicitfast needs a little inertia on these light hinges
            )  # fmt: skip
            flap.add_geom(
                name=f"{name}_flap_geom", type=box, size=(hx * 0.97, lf / 2, t / 2),
                pos=(0, -lf / 2, 0), mass=b.block_mass_kg * lf / w, rgba=colour, **page,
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
        blocks = names[:-1]
        self.flaps = np.array([model.body(f"{n}_flap").id for n in blocks])
        self.flap_geoms = np.array([model.geom(f"{n}_flap_geom").id for n in blocks])
        folds = np.array([model.joint(f"{n}_fold").id for n in blocks])
        self.flap_q = model.jnt_qposadr[folds]
        self.flap_v = model.jnt_dofadr[folds]
        self.flap_plastic = model.jnt_plasticadr[folds]

    def angles_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(blocks + 1,) each plate's turn about the spine, degrees (0 flat, 180 over)."""
        return np.degrees(data.qpos[self.plate_q])

    def flap_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(blocks,) each block's flap bend against its plate now, degrees (+: edge up)."""
        return np.degrees(data.qpos[self.flap_q])

    def fold_set_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(blocks,) each flap's permanent (plastic) set, degrees: the fold it keeps."""
        return np.degrees(np.abs(data.plastic[self.flap_plastic]))

    def hinge_loads(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """(blocks + 1,) magnitude of the force each plate's spine hinge transmits, N (the
        interaction force between plate and back cover: at rest the plate's weight)."""
        mujoco.mj_rnePostConstraint(model, data)
        return np.linalg.norm(data.cfrc_int[self.plates, 3:], axis=1)

    def hinge_normal_loads(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """(blocks + 1,) the part of each spine hinge's force across its plate's face (the
        plate's local z: out of the page's plane, what tears a page from its binding), N."""
        mujoco.mj_rnePostConstraint(model, data)
        out = np.empty(len(self.plates))
        _normal_loads(data.cfrc_int, data.xmat, self.plates, out)
        return out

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
    failure_reasons = ("tear", "crumple", "wrong_section", "drop")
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
        self.page_group[ph.plate_geoms[:-1]] = 0  # and their flaps (the front cover is board)
        self.page_group[ph.flap_geoms] = 0
        self.left_geom = model.geom_contype == C.CONTYPE["left"]
        self.robot_geom = robot_geoms(model)
        self.plate_index = np.full(model.ngeom, -1)  # a flap counts as its block
        self.plate_index[ph.plate_geoms] = np.arange(len(ph.plate_geoms))
        self.plate_index[ph.flap_geoms] = np.arange(len(ph.flap_geoms))
        self._start = np.zeros(3)

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r, ph = self.spec.randomization, self.physics
        blocks = np.r_[ph.plates[:-1], ph.flaps]
        model.body_mass[blocks] = pristine.body_mass[blocks] * uniform(rng, r.block_mass_scale)
        mu = uniform(rng, r.friction)
        g = np.r_[ph.plate_geoms, ph.flap_geoms]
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
        chosen = np.zeros(len(self.physics.plate_geoms) + 1, dtype=bool)  # [-1]: no plate
        chosen[plates] = True
        return geom_sets_touch(data, chosen[self.plate_index], self.left_geom)

    def evaluate(self, model, data) -> TaskStatus:
        lim, ph = self.spec.limits, self.physics
        ang = ph.angles_deg(data)
        tear = ph.hinge_normal_loads(model, data)
        fold = ph.fold_set_deg(data)
        moved = norm3(data.xpos[self.book] - self._start)
        k = turned_section(ang, lim.turned_deg, lim.flat_deg)
        lo, hi = lim.section_blocks
        in_band = k > 0 and lo <= k - 1 <= hi  # k - 1: the section's blocks (not the cover)
        failure = None
        if tear.max() > lim.tear_force_n:
            failure = "tear"
        elif fold.max() > lim.crumple_set_deg:
            failure = "crumple"
        elif k > 0 and not in_band:
            failure = "wrong_section"
        elif moved > lim.drop_distance_m:
            failure = "drop"
        held = in_band and self.left_holds(data, np.arange(len(ang) - k, len(ang)))
        progress = section_progress(ang, lim.turned_deg, lim.flat_deg, lim.section_blocks)
        terms = {
            "section_blocks": float(max(k - 1, 0)), "held_open": float(held),
            "front_deg": float(ang[-1]), "flat_plates": float((ang < lim.flat_deg).sum()),
            "max_tear_load_n": float(tear.max()), "max_fold_set_deg": float(fold.max()),
            "max_flap_deg": float(np.abs(ph.flap_deg(data)).max()),
            "hand_page_force_n": self.hand_page_force(model, data), "book_moved_m": moved,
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
