"""HACo/InsertCard-v0: slide a playing card into the fingertip grasp that holds another.

## Description
Card A lies on the table under three left fingertips in a row along it; the right hand
holds card B by its trailing end in a scissor grip (index and middle pads) and slides it,
tip first, along A and under the left fingertips, which open to let it in and close on
both cards.

Cards are rigid strips on yielding hinges (DESIGN §11). A card is a chain of ``strips``
thin boxes along its long side, each hinged to the previous one about the card's short
axis. A hinge's stiffness is the strip's bending stiffness, EI / L_strip with
EI = E t³ W / 12; past the yield bend (``hinge_yield``: where the outer fibre reaches
``yield_strain``) the hinge yields for good (``springyield``: the plastic offset it keeps
is the crease). Each card's strips collide with the hands, the table and the other card
but not with each other (a chain's neighbours are filtered as parent and child; the rest
through the card's own contype bit). Two numerical choices, both because MuJoCo's soft
contacts penetrate: the collision boxes are ``contact_thickness_m`` thick (a fingertip pad
sinks about 1 mm into what it presses and would reach the table through a 0.3 mm box),
and a card's inertia is ``inertial_mass_kg`` with gravity compensated down to its weight
``mass_kg`` (a soft contact is as stiff as the bodies in it are heavy: at 1.8 g a pad
sinks through the card).

## Success and Failure
Success: B over A by ``inserted`` of its length, along A (``align_deg``,
``align_offset_m``), held by the left fingertips alone (a left pad touching B, B resting
on A from above, the right hand off it), for ``success_hold_s``. Progress: B's share over
A / ``inserted``, while B rests on A from above (else 0). Failures, from the physics:
``crease`` (a card bent: the out-of-flatness of its permanent shape, rebuilt from the
plastic hinge offsets, over ``crease_flatness_m``; a card pushed on against a stop
buckles between the hands), ``drop`` (card A dragged ``drop_distance_m`` or a card off
the table, or card B in neither hand for ``drop_hold_s``). Success and failure terminate
the episode; ``max_episode_steps`` truncates it. The task's measures (B's overlap, yaw
and offset against A, the permanent bend, how far A moved, which hands touch B, how long
B has been loose) are in ``info`` under ``task/``. docs/physical-limits.md gives
each limit's physical basis.

## Starting State
Both cards flat, A on the table, B in the right hand's scissor grip, flat in the gap
between the index and middle pads, its trailing end ``grip_overlap_m`` behind the pad
centres. The left ring pad is 4 cm over its place on A; card B's tip, in the grip, is
``b_gap_m`` short of A's near end and ``b_lift_m`` over A's top. ``[randomization]``
draws, from the episode seed: card A's place (across and along), where along B the grip
holds it, card friction and the hinges' stiffness.

## Arguments
``gym.make("HACo/InsertCard-v0", **kwargs)`` passes ``kwargs`` to
``haco_bench.envs.base.HACoEnv``: ``cameras``, ``image_size``, ``deform_res``,
``sensor_dropout``, ``render_mode``, ``render_size``. The task's own parameters (card
stock and geometry, layout, limits, randomisation, the scripted expert's plan and gains)
are the spec ``tasks/insert_card.toml``; ``InsertCard(spec)`` takes an ``InsertCardSpec``
in its place.

## Version History
* v0: first version.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.poses import CARD_LEFT_ROT, CARD_RIGHT_ROT, left_card_q, right_card_q
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import (
    Task,
    TaskStatus,
    compiled_model,
    geom_sets_touch,
    set_free_pose,
    uniform,
)
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec

CARD_BITS = 8 | 16  # contype bits of the cards (one each), above the scene's 1, 2, 4


@dataclasses.dataclass(frozen=True, kw_only=True)
class Card:
    length_m: float
    width_m: float
    thickness_m: float
    contact_thickness_m: float
    mass_kg: float
    inertial_mass_kg: float
    youngs_modulus_pa: float
    yield_strain: float
    strips: int
    friction: float
    hinge_damping_nms_per_rad: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Layout:
    x_m: float
    a_start_y_m: float
    b_gap_m: float
    b_lift_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    crease_flatness_m: float
    inserted: float
    align_deg: float
    align_offset_m: float
    drop_distance_m: float
    drop_hold_s: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Randomization:
    cards_x_m: tuple[float, float]
    cards_y_m: tuple[float, float]
    b_slide_m: tuple[float, float]
    friction: tuple[float, float]
    stiffness_scale: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    grip_overlap_m: float
    grip_squeeze_rad: float
    stop_past_end_m: float
    hold_depth_m: float
    open_rad: float
    open_middle_rad: float
    close_rad: float
    push_depth_m: float
    push_speed_m_s: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class InsertCardSpec(TaskSpec):
    card: Card
    layout: Layout
    limits: Limits
    randomization: Randomization
    plan: Plan
    compliance: ComplianceSpec


def bending_stiffness(card: Card) -> float:
    """EI of the card about its short axis, N·m² (a rectangle W × t: E t³ W / 12)."""
    return card.youngs_modulus_pa * card.thickness_m**3 * card.width_m / 12.0


def hinge_stiffness(card: Card) -> float:
    """Bending stiffness of one strip hinge, N·m/rad: EI over the strip length."""
    return bending_stiffness(card) / (card.length_m / card.strips)


def hinge_yield(card: Card) -> float:
    """Hinge bend at which the card's outer fibre reaches the yield strain, rad: a strip of
    length L bent through θ has curvature θ / L and strain t θ / (2 L)."""
    return 2.0 * card.yield_strain * (card.length_m / card.strips) / card.thickness_m


class CardPhysics:
    """One card: building (at a pose, with a contype bit of its own), crease and bend."""

    def __init__(self, card: Card, name: str, bit: int) -> None:
        self.card, self.name, self.bit = card, name, bit
        self._flatness: tuple[bytes, float] | None = None  # (plastic offsets, flatness m)

    def build(self, parent: mujoco.MjsBody, pos, quat=(1.0, 0.0, 0.0, 0.0), free: bool = True):
        """Add the card's strips under ``parent`` (its first strip at ``pos``/``quat``, the
        card along that strip's +x, its face normal +z); ``free``: the first strip gets a
        free joint (else it is fixed to ``parent``). Returns the first strip's body."""
        c = self.card
        n, ls = c.strips, c.length_m / c.strips
        ct = self.bit  # only this card has the bit: its strips skip each other
        ca = C.CONTYPE["object"] | C.CONTYPE["left"] | C.CONTYPE["right"] | (CARD_BITS & ~self.bit)
        k, y = hinge_stiffness(c), hinge_yield(c)
        body = first = parent.add_body(name=f"{self.name}_strip0", pos=pos, quat=quat)
        if free:
            body.add_freejoint(name=f"{self.name}_free")
        for i in range(n):
            if i > 0:
                body = body.add_body(name=f"{self.name}_strip{i}", pos=(ls, 0.0, 0.0))
                body.add_joint(
                    name=f"{self.name}_hinge{i}", type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis=(0.0, 1.0, 0.0), stiffness=k, springyield=y,
                    damping=c.hinge_damping_nms_per_rad,
                    armature=1e-6,  # implicitfast needs a little inertia on these light hinges
                )  # fmt: skip
            body.gravcomp = 1.0 - c.mass_kg / c.inertial_mass_kg  # it weighs mass_kg
            body.add_geom(
                name=f"{self.name}_geom{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=(ls / 2, c.width_m / 2, c.contact_thickness_m / 2), pos=(ls / 2, 0.0, 0.0),
                mass=c.inertial_mass_kg / n, friction=(c.friction, 0.005, 0.0001),
                rgba=(0.96, 0.95, 0.92, 1) if i % 2 else (0.93, 0.92, 0.9, 1),
                contype=ct, conaffinity=ca,
            )  # fmt: skip
        return first

    def bind(self, model: mujoco.MjModel) -> None:
        n = self.card.strips
        self.hinges = np.array([model.joint(f"{self.name}_hinge{i}").id for i in range(1, n)])
        self.hinge_q = model.jnt_qposadr[self.hinges]
        self.plastic_adr = model.jnt_plasticadr[self.hinges]
        self.strips = np.array([model.body(f"{self.name}_strip{i}").id for i in range(n)])
        self.geoms = np.array([model.geom(f"{self.name}_geom{i}").id for i in range(n)])

    def bend_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(strips - 1,) each hinge's bend now, degrees."""
        return np.degrees(data.qpos[self.hinge_q])

    def crease_deg(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """The card's crease: the largest permanent (plastic) bend of any hinge, degrees."""
        return math.degrees(float(np.abs(data.plastic[self.plastic_adr]).max()))

    def flatness_m(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Out-of-flatness of the card's permanent shape, m: the card rebuilt from its
        plastic hinge offsets alone (the shape it keeps when let go) and measured as ISO
        1101 flatness (`profile_flatness`)."""
        plastic = data.plastic[self.plastic_adr]
        key = plastic.tobytes()  # the plastic offsets change only while the card yields
        if self._flatness is None or self._flatness[0] != key:
            self._flatness = (key, profile_flatness(plastic, self.card.length_m / self.card.strips))
        return self._flatness[1]

    def ends(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """World points of the card's two ends on its centre line: the first strip's
        hinge end and the last strip's free end."""
        last = self.strips[-1]
        ls = self.card.length_m / self.card.strips
        tip = data.xpos[last] + data.xmat[last].reshape(3, 3)[:, 0] * ls
        return data.xpos[self.strips[0]].copy(), tip


def profile_flatness(bends_rad: np.ndarray, strip_m: float) -> float:
    """ISO 1101 flatness of a strip chain, m: the chain of ``strip_m`` strips with hinge
    bends ``bends_rad`` ((strips - 1,)) as a polyline of its strip ends in the bending
    plane, and the least gap between two parallel lines that hold it (the least width of
    its convex hull: for each line through two of its points, the spread of all points
    across that line)."""
    heading = np.concatenate([[0.0], np.cumsum(bends_rad)])  # (strips,) each strip's direction
    steps = strip_m * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    pts = np.vstack([[0.0, 0.0], np.cumsum(steps, 0)])
    i, j = _pairs(len(pts))
    d = pts[j] - pts[i]  # (pairs, 2)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    across = normal @ pts.T  # (pairs, points)
    return float((across.max(1) - across.min(1)).min())


@functools.cache
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


# A card's strips run along its first strip's +x: turned 90° about z, along world +y.
_ALONG_Y = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))


class InsertCard(Task):
    name = "insert_card"
    spec_cls = InsertCardSpec
    failure_reasons = ("crease", "drop")
    spec: InsertCardSpec

    def __init__(self, spec: InsertCardSpec | None = None) -> None:
        super().__init__(spec)
        self.a = CardPhysics(self.spec.card, "card_a", bit=8)
        self.b = CardPhysics(self.spec.card, "card_b", bit=16)

    # ------------------------------------------------------------------------- building
    def build(self, spec: mujoco.MjSpec) -> None:
        c, lay = self.spec.card, self.spec.layout
        t = c.contact_thickness_m
        self.a.build(spec.worldbody, pos=(lay.x_m, lay.a_start_y_m, TABLE_Z + t / 2), quat=_ALONG_Y)
        # B is put in the right hand's grip by `reset`; built flat beside A
        self.b.build(
            spec.worldbody, pos=(lay.x_m, lay.a_start_y_m - c.length_m - 0.02, TABLE_Z + t / 2),
            quat=_ALONG_Y,
        )  # fmt: skip

    def bind(self, model: mujoco.MjModel) -> None:
        self.a.bind(model)
        self.b.bind(model)
        self.a_q = model.joint("card_a_free").qposadr[0]
        self.b_q = model.joint("card_b_free").qposadr[0]
        self.left_geom = model.geom_contype == C.CONTYPE["left"]
        self.right_geom = model.geom_contype == C.CONTYPE["right"]
        self.a_geom = np.isin(np.arange(model.ngeom), self.a.geoms)
        self.b_geom = np.isin(np.arange(model.ngeom), self.b.geoms)
        self.left_pads = np.isin(
            np.arange(model.ngeom), [model.geom(n).id for n in C.pad_names("left")]
        )
        self.grip_pads = [model.geom(f"right_{f}_pad").id for f in ("index", "middle")]
        self._a_start = np.zeros(3)
        self._loose = 0  # control steps card B has been in neither hand

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r, p = self.spec.randomization, self.spec.plan
        geoms = np.r_[self.a.geoms, self.b.geoms]
        model.geom_friction[geoms, 0] = pristine.geom_friction[geoms, 0] * uniform(rng, r.friction)
        hinges = np.r_[self.a.hinges, self.b.hinges]
        model.jnt_stiffness[hinges] = pristine.jnt_stiffness[hinges] * uniform(
            rng, r.stiffness_scale
        )
        data.qpos[self.a_q : self.a_q + 2] += [uniform(rng, r.cards_x_m), uniform(rng, r.cards_y_m)]
        # B between the right index and middle pads (the hand is at its start pose): flat in
        # the gap, along the fingers, its trailing end grip_overlap_m behind the pad centres
        mujoco.mj_kinematics(model, data)
        pi, pm = (data.geom_xpos[g] for g in self.grip_pads)
        along = data.site_xmat[model.site("right_ee").id].reshape(3, 3)[:, 2]
        normal = pm - pi
        normal -= along * np.dot(normal, along)
        normal /= np.linalg.norm(normal)
        rot = np.column_stack([along, np.cross(normal, along), normal])
        end = 0.5 * (pi + pm) - along * (p.grip_overlap_m + uniform(rng, r.b_slide_m))
        set_free_pose(data, self.b_q, end, rot)
        mujoco.mj_kinematics(model, data)
        self._a_start = self._mid(*self.a.ends(data))
        self._loose = 0

    # -------------------------------------------------------------------------- judging
    @staticmethod
    def _mid(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        return 0.5 * (p0 + p1)

    def geometry(self, data, a_ends=None) -> dict[str, float]:
        """B relative to A: overlap (share of B's length over A, along A's long axis),
        yaw between their long axes (degrees), centre-line offset (m); ``a_ends``: A's
        `CardPhysics.ends`, if the caller has them."""
        a0, a1 = self.a.ends(data) if a_ends is None else a_ends
        b0, b1 = self.b.ends(data)
        # on plain floats: np.linalg.norm's, np.dot's and np.arctan2's numbers for 2-vectors
        (a0x, a0y, _), (a1x, a1y, _) = a0.tolist(), a1.tolist()
        (b0x, b0y, _), (b1x, b1y, _) = b0.tolist(), b1.tolist()
        ux, uy = a1x - a0x, a1y - a0y
        length = math.sqrt(ux * ux + uy * uy)
        ux, uy = ux / length, uy / length  # A's long axis
        s0, s1 = ((px - a0x) * ux + (py - a0y) * uy for px, py in ((b0x, b0y), (b1x, b1y)))
        lo, hi = min(s0, s1), max(s0, s1)
        overlap = max(0.0, min(hi, length) - max(lo, 0.0)) / self.spec.card.length_m
        bx, by = b1x - b0x, b1y - b0y
        cross = ux * by - uy * bx
        yaw = math.degrees(math.atan2(abs(cross), ux * bx + uy * by))
        mx, my = 0.5 * (b0x + b1x) - a0x, 0.5 * (b0y + b1y) - a0y
        offset = abs(ux * my - uy * mx)
        return {"inserted": overlap, "yaw_deg": yaw, "offset_m": offset}

    def evaluate(self, model, data) -> TaskStatus:
        lim = self.spec.limits
        flat = max(self.a.flatness_m(model, data), self.b.flatness_m(model, data))
        crease = max(self.a.crease_deg(model, data), self.b.crease_deg(model, data))
        a_ends = self.a.ends(data)
        geo = self.geometry(data, a_ends)
        moved = float(np.linalg.norm((self._mid(*a_ends) - self._a_start)[:2]))
        low = min(data.xpos[self.a.strips, 2].min(), data.xpos[self.b.strips, 2].min())
        left_b = geom_sets_touch(data, self.left_geom, self.b_geom)
        pads_b = geom_sets_touch(data, self.left_pads, self.b_geom)
        right_b = geom_sets_touch(data, self.right_geom, self.b_geom)
        # B rests on A: the two touch and B's strips lie above A's
        above = data.xpos[self.b.strips, 2].mean() > data.xpos[self.a.strips, 2].mean()
        on_a = geom_sets_touch(data, self.a_geom, self.b_geom) and bool(above)
        self._loose = 0 if left_b or right_b else self._loose + 1
        loose_s = self._loose / self.spec.control_hz
        failure = None
        if flat > lim.crease_flatness_m:
            failure = "crease"
        elif moved > lim.drop_distance_m or low < TABLE_Z - 0.01 or loose_s >= lim.drop_hold_s:
            failure = "drop"
        aligned = geo["yaw_deg"] < lim.align_deg and geo["offset_m"] < lim.align_offset_m
        held = pads_b and on_a and not right_b
        success = geo["inserted"] >= lim.inserted and aligned and held
        # progress from evidence: B's share over A counts only while B lies on A
        progress = float(np.clip(geo["inserted"] / lim.inserted, 0.0, 1.0)) if on_a else 0.0
        terms = {
            **geo, "flatness_m": flat, "crease_deg": crease, "a_moved_m": moved,
            "left_holds_b": float(pads_b), "right_touches_b": float(right_b),
            "b_on_a": float(on_a), "b_loose_s": loose_s,
        }  # fmt: skip
        return TaskStatus(success, failure, progress, terms)

    # ----------------------------------------------------------------------- start pose
    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Left: the ring pad 4 cm over its place on A; right: card B's tip, in the grip,
        just short of A and over it (`start_poses`)."""
        return start_poses(self)

    def initial_hand_q(self) -> np.ndarray:
        return np.r_[left_card_q(), right_card_q(self.spec.plan.grip_squeeze_rad)]

    def privileged_state(self, model, data) -> dict[str, np.ndarray]:
        return {"card_a": np.r_[self.a.ends(data)], "card_b": np.r_[self.b.ends(data)]}


def unit_xy(v: np.ndarray) -> np.ndarray:
    v = np.array(v, dtype=np.float64)
    v[2] = 0.0
    return v / np.linalg.norm(v)


def card_top_z(task) -> float:
    """Height of a card's top face lying on the table."""
    return TABLE_Z + task.spec.card.contact_thickness_m


def stop_point(task, ends_a) -> np.ndarray:
    """Where the left ring pad holds card A: on its centre line, ``stop_past_end_m`` past
    its +y end, at its top face."""
    a0, a1 = ends_a
    p = a1 + unit_xy(a1 - a0) * task.spec.plan.stop_past_end_m
    return np.r_[p[:2], card_top_z(task)]


@functools.lru_cache(maxsize=8)
def _pads_in_ee(task_cls, spec) -> dict[str, np.ndarray]:
    """Pad geometry in the EE frames with the start grips (hand kinematics only):
    ``ring`` (3, 3), the left ring pad's centre, half-axis and (radius, 0, 0); ``grip``
    (3,), the midpoint of the right index and middle pad centres (where
    `InsertCard.reset` puts card B)."""
    m = compiled_model(task_cls, spec)
    d = mujoco.MjData(m)
    q = np.r_[left_card_q(), right_card_q(spec.plan.grip_squeeze_rad)]
    d.qpos[[m.joint(f"{s}_{j}").qposadr[0] for s in C.SIDES for j in C.HAND_JOINTS]] = q
    mujoco.mj_kinematics(m, d)

    def local(side: str, point: np.ndarray) -> np.ndarray:
        ee = m.site(f"{side}_ee").id
        return d.site_xmat[ee].reshape(3, 3).T @ (point - d.site_xpos[ee])

    g = m.geom("left_ring_pad").id
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
    ee_rot = d.site_xmat[m.site("left_ee").id].reshape(3, 3)
    ring = np.array([local("left", d.geom_xpos[g]), ee_rot.T @ axis, [m.geom_size[g, 0], 0, 0]])
    mid = 0.5 * sum(d.geom_xpos[m.geom(f"right_{f}_pad").id] for f in ("index", "middle"))
    return {"ring": ring, "grip": local("right", mid)}


def start_poses(task) -> list[tuple[np.ndarray, np.ndarray]]:
    """Left: the ring pad 4 cm over its point on A as built; right: card B's tip (in the
    grip) ``b_gap_m`` short of A's -y end, ``b_lift_m`` over A's top."""
    c, lay = task.spec.card, task.spec.layout
    a0 = np.array([lay.x_m, lay.a_start_y_m, TABLE_Z])
    along = np.array([0.0, c.length_m, 0.0])
    pads = _pads_in_ee(type(task), task.spec)
    centre, half = (CARD_LEFT_ROT @ v for v in pads["ring"][:2])
    low = min(centre + half, centre - half, key=lambda v: v[2]) - [0.0, 0.0, pads["ring"][2, 0]]
    left = stop_point(task, (a0, a0 + along)) + [0.0, 0.0, 0.04] - low
    tip = np.array([lay.x_m, lay.a_start_y_m - lay.b_gap_m, card_top_z(task) + lay.b_lift_m])
    grip = tip - CARD_RIGHT_ROT[:, 2] * (c.length_m - task.spec.plan.grip_overlap_m)
    return [(left, CARD_LEFT_ROT), (grip - CARD_RIGHT_ROT @ pads["grip"], CARD_RIGHT_ROT)]
