"""HACo/InsertCard-v0 groundwork (issue 6; not registered yet): a playing card that bends
and creases.

Physics (DESIGN §11, cards as rigid strips on yielding hinges). A card is a chain of
``strips`` thin boxes along its long side, each hinged to the previous one about the
card's short axis. A hinge's stiffness is the strip's bending stiffness, EI / L_strip with
EI = E t³ W / 12; past ``yield_rad`` of bend the hinge yields for good (``springyield``:
the plastic offset it keeps is the crease). Each card's strips collide with the hands,
the table and other objects but not with each other (a chain's neighbours are filtered
as parent and child; the rest through the card's own contype bit), so a card can touch a
second card. The crease is read from the deformed shape: the largest plastic offset of
any hinge, in degrees.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.tasks.spec import TaskSpec


@dataclasses.dataclass(frozen=True, kw_only=True)
class Card:
    length_m: float
    width_m: float
    thickness_m: float
    mass_kg: float
    youngs_modulus_pa: float
    yield_strain: float
    strips: int
    friction: float
    hinge_damping_nms_per_rad: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class InsertCardSpec(TaskSpec):
    card: Card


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

    def build(self, parent: mujoco.MjsBody, pos, quat=(1.0, 0.0, 0.0, 0.0), free: bool = True):
        """Add the card's strips under ``parent`` (its first strip at ``pos``/``quat``, the
        card along that strip's +x, its face normal +z); ``free``: the first strip gets a
        free joint (else it is fixed to ``parent``). Returns the first strip's body."""
        c = self.card
        n, ls = c.strips, c.length_m / c.strips
        ct = C.CONTYPE["object"] | self.bit
        ca = (C.CONAFFINITY["object"] | C.CONTYPE["left"] | C.CONTYPE["right"]) & ~self.bit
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
            body.add_geom(
                name=f"{self.name}_geom{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=(ls / 2, c.width_m / 2, c.thickness_m / 2), pos=(ls / 2, 0.0, 0.0),
                mass=c.mass_kg / n, friction=(c.friction, 0.005, 0.0001),
                rgba=(0.96, 0.95, 0.92, 1) if i % 2 else (0.93, 0.92, 0.9, 1),
                contype=ct, conaffinity=ca,
            )  # fmt: skip
        return first

    def bind(self, model: mujoco.MjModel) -> None:
        n = self.card.strips
        self.hinges = np.array([model.joint(f"{self.name}_hinge{i}").id for i in range(1, n)])
        self.hinge_q = model.jnt_qposadr[self.hinges]
        self.strips = np.array([model.body(f"{self.name}_strip{i}").id for i in range(n)])
        self.geoms = np.array([model.geom(f"{self.name}_geom{i}").id for i in range(n)])

    def bend_deg(self, data: mujoco.MjData) -> np.ndarray:
        """(strips - 1,) each hinge's bend now, degrees."""
        return np.degrees(data.qpos[self.hinge_q])

    def crease_deg(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """The card's crease: the largest permanent (plastic) bend of any hinge, degrees."""
        adr = model.jnt_plasticadr[self.hinges]
        return float(np.degrees(np.abs(data.plastic[adr]).max()))
