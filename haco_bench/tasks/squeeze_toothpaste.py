"""HACo/SqueezeToothpaste-v0 (work in progress, not registered yet): the tube, its paste
and the toothbrush.

Physics. The tube is a free body: rigid crimped end, shoulder and nozzle, and between them
``sections`` wall sections, each a pair of plates on inward slide joints (DESIGN §11):
elastic up to ``wall_yield_m`` (joint ``stiffness``), then plastic (``springyield``: the
wall stays creased where it was pushed), with viscous damping for the paste that has to
flow out through the nozzle. The volume of a section follows from its plates' gap with a
perimeter-preserving stadium cross-section: a circle of radius R flattened to half-height
a keeps its perimeter 2πR as two semicircles of radius a joined by flats of length
π(R − a), so A(a) = πa² + 2a·π(R − a) = πa(2R − a). The paste that leaves the nozzle is
the largest volume loss so far (paste does not flow back in); it is emitted as small
spheres, parked out of the scene with collisions off until the lost volume passes the
next one's volume, then released at the nozzle (position and velocity set at a control
step: the one exception to "no teleport" of DESIGN §5). A sphere resting on the brush's
bristle block counts as paste on the bristles.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.spec import TaskSpec

_PARK = np.array([0.0, 1.5, -0.5])  # where unreleased paste waits (below the floor, apart)


def _park_pos(i: int) -> np.ndarray:
    """Parking spot of paste particle i: 2 cm apart along x from _PARK."""
    return _PARK + [0.02 * i, 0.0, 0.0]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Tube:
    radius_m: float
    sections: int
    section_length_m: float
    wall_mass_kg: float
    wall_stiffness_n_per_m: float
    wall_yield_m: float
    paste_damping_ns_per_m: float
    mass_kg: float
    nozzle_radius_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Paste:
    particles: int
    particle_radius_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Brush:
    handle_radius_m: float
    handle_half_length_m: float
    head_half_size_m: tuple[float, ...]
    mass_kg: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class SqueezeToothpasteSpec(TaskSpec):
    tube: Tube
    paste: Paste
    brush: Brush


def stadium_area(radius: float, half_gap: np.ndarray) -> np.ndarray:
    """Cross-section area of a tube of ``radius`` flattened to ``half_gap`` (0..R), its
    perimeter kept: πa(2R − a)."""
    a = np.clip(half_gap, 0.0, radius)
    return np.pi * a * (2.0 * radius - a)


def particle_volume(radius: float) -> float:
    return 4.0 / 3.0 * np.pi * radius**3


class ToothpastePhysics:
    """The tube, the paste and the brush: building, the volume measurement, emission and
    where the paste landed. (The task class around it, its grasps and plan: issue 7.)"""

    def __init__(self, spec: SqueezeToothpasteSpec) -> None:
        self.spec = spec

    # ------------------------------------------------------------------------ building
    def build(self, spec: mujoco.MjSpec, tube_pos=(0.15, -0.1, TABLE_Z + 0.25),
              brush_pos=(0.15, 0.05, TABLE_Z + 0.15)) -> None:  # fmt: skip
        t, p, b = self.spec.tube, self.spec.paste, self.spec.brush
        obj = dict(contype=C.CONTYPE["object"], conaffinity=C.CONAFFINITY["object"])
        box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
        half = t.sections * t.section_length_m / 2
        tube = spec.worldbody.add_body(name="tube", pos=tube_pos)
        tube.add_freejoint(name="tube_free")
        white = (0.92, 0.92, 0.95, 1)
        # crimped end (+z), shoulder and nozzle (-z): the rigid parts, carrying the mass
        tube.add_geom(name="tube_crimp", type=box, size=(0.002, t.radius_m * 1.4, 0.006),
                      pos=(0, 0, half + 0.006), mass=t.mass_kg * 0.3, rgba=white, **obj)  # fmt: skip
        tube.add_geom(name="tube_shoulder", type=cyl, size=(t.radius_m, 0.003, 0),
                      pos=(0, 0, -half - 0.003), mass=t.mass_kg * 0.6, rgba=white, **obj)  # fmt: skip
        tube.add_geom(name="tube_nozzle", type=cyl, size=(t.nozzle_radius_m, 0.005, 0),
                      pos=(0, 0, -half - 0.011), mass=t.mass_kg * 0.1, rgba=white, **obj)  # fmt: skip
        tube.add_site(name="nozzle_tip", pos=(0, 0, -half - 0.016))
        for k in range(t.sections):
            z = half - (k + 0.5) * t.section_length_m
            for side, sign in (("a", 1.0), ("b", -1.0)):
                plate = tube.add_body(name=f"tube_plate{k}{side}", pos=(sign * t.radius_m, 0, z))
                plate.add_joint(
                    name=f"tube_wall{k}{side}", type=mujoco.mjtJoint.mjJNT_SLIDE,
                    axis=(-sign, 0, 0), range=(0.0, t.radius_m - 0.001),
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    stiffness=t.wall_stiffness_n_per_m, springyield=t.wall_yield_m,
                    damping=t.paste_damping_ns_per_m, armature=0.005,
                )  # fmt: skip
                plate.add_geom(
                    name=f"tube_wall_geom{k}{side}", type=box,
                    size=(0.0008, t.radius_m, t.section_length_m / 2 * 0.98),
                    mass=t.wall_mass_kg, rgba=white, **obj,
                )  # fmt: skip
        # the brush: handle along its x, bristle block at +x on top (+z)
        brush = spec.worldbody.add_body(name="brush", pos=brush_pos)
        brush.add_freejoint(name="brush_free")
        hh = b.head_half_size_m
        brush.add_geom(name="brush_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                       size=(b.handle_radius_m, b.handle_half_length_m, 0),
                       quat=(0.70710678, 0, 0.70710678, 0), mass=b.mass_kg * 0.8,
                       rgba=(0.2, 0.6, 0.9, 1), **obj)  # fmt: skip
        head_x = b.handle_half_length_m + hh[0]
        brush.add_geom(name="brush_head", type=box, size=(hh[0], hh[1], b.handle_radius_m * 0.6),
                       pos=(head_x, 0, 0), mass=b.mass_kg * 0.1, rgba=(0.2, 0.6, 0.9, 1), **obj)  # fmt: skip
        brush.add_geom(name="brush_bristles", type=box, size=hh,
                       pos=(head_x, 0, b.handle_radius_m * 0.6 + hh[2]), mass=b.mass_kg * 0.1,
                       friction=(1.5, 0.005, 0.0001), rgba=(0.95, 0.95, 0.95, 1), **obj)  # fmt: skip
        for i in range(p.particles):
            blob = spec.worldbody.add_body(name=f"paste{i}", pos=_park_pos(i))
            blob.add_freejoint(name=f"paste{i}_free")
            blob.gravcomp = 1.0  # parked: floating, collisions off, until released
            blob.add_geom(
                name=f"paste{i}_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=(p.particle_radius_m, 0, 0), density=1300.0,  # paste: 1.3 g/mL
                friction=(1.5, 0.01, 0.02), condim=6, solref=(0.02, 1.5),  # sticky: no roll, no bounce
                rgba=(0.3, 0.75, 0.95, 1), contype=0, conaffinity=0,
            )  # fmt: skip

    def bind(self, model: mujoco.MjModel) -> None:
        t = self.spec.tube
        self.tube = model.body("tube").id
        self.tube_q = model.joint("tube_free").qposadr[0]
        self.tube_v = model.joint("tube_free").dofadr[0]
        self.brush = model.body("brush").id
        self.bristles = model.geom("brush_bristles").id
        self.nozzle_site = model.site("nozzle_tip").id
        self.wall_q = np.array([
            [model.joint(f"tube_wall{k}{s}").qposadr[0] for s in "ab"] for k in range(t.sections)
        ])  # fmt: skip
        self.wall_dof = np.array([
            [model.joint(f"tube_wall{k}{s}").dofadr[0] for s in "ab"] for k in range(t.sections)
        ])  # fmt: skip
        n = self.spec.paste.particles
        self.paste_body = np.array([model.body(f"paste{i}").id for i in range(n)])
        self.paste_geom = np.array([model.geom(f"paste{i}_geom").id for i in range(n)])
        self.paste_q = np.array([model.joint(f"paste{i}_free").qposadr[0] for i in range(n)])
        self.paste_v = np.array([model.joint(f"paste{i}_free").dofadr[0] for i in range(n)])
        self.reset_state()

    def reset_state(self) -> None:
        self.released = 0
        self.lost_max = 0.0

    def park(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Every particle back to its parking spot, floating with collisions off."""
        for i, (b, g, q, v) in enumerate(
            zip(self.paste_body, self.paste_geom, self.paste_q, self.paste_v, strict=True)
        ):
            data.qpos[q : q + 7] = np.r_[_park_pos(i), 1.0, 0, 0, 0]
            data.qvel[v : v + 6] = 0.0
            model.body_gravcomp[b] = 1.0
            # the body-level masks too: the broadphase filters on them first
            model.geom_contype[g] = model.geom_conaffinity[g] = 0
            model.body_contype[b] = model.body_conaffinity[b] = 0
        self.reset_state()

    # ----------------------------------------------------------------------- measuring
    def section_half_gaps(self, data: mujoco.MjData) -> np.ndarray:
        """(sections,) half the gap between each section's plates, m."""
        r = self.spec.tube.radius_m
        q = data.qpos[self.wall_q]  # inward travel of each plate
        return r - q.sum(axis=1) / 2

    def lost_volume_m3(self, data: mujoco.MjData) -> float:
        """The tube's volume loss now, from its sections' deformed cross-sections."""
        t = self.spec.tube
        area = stadium_area(t.radius_m, self.section_half_gaps(data))
        return float(((np.pi * t.radius_m**2 - area) * t.section_length_m).sum())

    def emitted_volume_m3(self) -> float:
        return self.released * particle_volume(self.spec.paste.particle_radius_m)

    def emit(self, model: mujoco.MjModel, data: mujoco.MjData) -> int:
        """Release the next particle at the nozzle (moving with it, plus 5 cm/s out of it)
        if the lost volume has paid for it: one per control step at most, so a fast
        squeeze comes out as a string of paste, not a burst of overlapping spheres;
        returns how many were released now (0 or 1)."""
        self.lost_max = max(self.lost_max, self.lost_volume_m3(data))
        i = self.released
        r = self.spec.paste.particle_radius_m
        if i >= len(self.paste_body) or self.lost_max < (i + 1) * particle_volume(r):
            return 0
        b, g, q, v = self.paste_body[i], self.paste_geom[i], self.paste_q[i], self.paste_v[i]
        out = -data.xmat[self.tube].reshape(3, 3)[:, 2]  # the nozzle points along the tube's -z
        pos = data.site_xpos[self.nozzle_site] + out * (r + 0.0005)
        data.qpos[q : q + 7] = np.r_[pos, 1.0, 0, 0, 0]
        data.qvel[v : v + 3] = data.qvel[self.tube_v : self.tube_v + 3] + 0.05 * out
        data.qvel[v + 3 : v + 6] = 0.0
        model.body_gravcomp[b] = 0.0
        model.geom_contype[g] = model.body_contype[b] = C.CONTYPE["object"]
        model.geom_conaffinity[g] = model.body_conaffinity[b] = C.CONAFFINITY["object"]
        self.released += 1
        return 1

    def on_bristles(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """(released,) bool: each released particle rests on the bristle block (its centre
        inside the block's footprint, from one radius below its top face to three above)."""
        if self.released == 0:
            return np.zeros(0, bool)
        g = self.bristles
        rot = data.geom_xmat[g].reshape(3, 3)
        rel = (data.xpos[self.paste_body[: self.released]] - data.geom_xpos[g]) @ rot
        h = model.geom_size[g]
        r = self.spec.paste.particle_radius_m
        inside = (np.abs(rel[:, 0]) <= h[0]) & (np.abs(rel[:, 1]) <= h[1])
        return inside & (rel[:, 2] >= h[2] - r) & (rel[:, 2] <= h[2] + 3 * r)
