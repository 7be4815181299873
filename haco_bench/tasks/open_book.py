"""HACo/OpenBook-v0 groundwork (issue 6; not registered yet): the book, its measures.

Physics. The book lies on a plinth (a stand whose edge the fore-edge overhangs, so a
thumb can reach the whole edge) with its spine along x. The back cover, with the binding,
is a free body; the page blocks (each a rigid plate standing for a few sheets) and the
front cover are plates hinged to it (DESIGN §11: page plates on spine hinges), all on one
spine axis at the top of the stack, each plate offset below it by its depth in the stack.
A common axis is what lets a section turn as one: plates hinged each at its own height
stay parallel only while their hinge offsets keep them apart, which they stop doing by
about 20° (they then jam or fan), and turned over, the common axis puts the top plate
lowest, as in a real book. A plate turns about -x: 0 flat, 180° lying over the spine (a
turned section settles a little past that onto the plinth's far side); it rests on its
hinge's lower limit when flat, so each hinge carries its plate's weight and the plates do
not touch until pressed. A small
hinge stiffness is the pages' bend at the spine. Plates collide with each other, the
plinth and the hands (not with the back cover they hang from).

Measures for the task: each plate's turn angle, each hinge's load (the force between
plate and back cover, from ``mj_rnePostConstraint``: the ``tear`` signal), and whether
the turned plates form an interior section (every plate above some interior block turned
past the spine, every one below it still flat: the success condition).

Left for the task (see the issue 6 note): the thumb's separating motion. A thumb pad on
the flush fore-edge of rigid plates touches several plates at once (a 9.4 mm pad pressed
1 mm in spans 8 mm of stack), so dragging it up slides over them; and with this hand's
thumb the proximal phalanx (11.7 mm) reaches the edge before the pad unless the IP joint
is flexed and the hand tilted well over.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.spec import TaskSpec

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
class OpenBookSpec(TaskSpec):
    book: Book
    limits: Limits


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
    """The book and its plinth: building, angles, hinge loads (the task class: issue 6)."""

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
