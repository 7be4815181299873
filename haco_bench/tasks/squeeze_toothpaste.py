"""HACo/SqueezeToothpaste-v0: hold a toothbrush, squeeze a line of paste onto its bristles.

## Description
The tube lies on a shelf, its nozzle out past the shelf's edge; the right hand's index
and middle fingertips press its top wall against the shelf, so the squeeze is made by the
fingertip pads alone (a squeeze in the closed hand loads the middle phalanges, which no
fingertip sensor sees and the fingertip-force regulation cannot govern). The left hand
holds the brush bristles up under the nozzle in a power grasp round its handle (the
barrel grip of `haco_bench.sim.poses`) and passes it under the paste.

The tube is a free body: rigid crimped end, shoulder and nozzle, and between them
``sections`` wall sections, each a pair of plates on inward slide joints (DESIGN §11):
elastic up to ``wall_yield_m`` (joint ``stiffness``; stiffness × yield is the plate force
that starts the paste's plug flow out of the nozzle), then plastic (``springyield``: the
wall stays creased where it was pushed), with viscous damping for the paste that has to
flow out through the nozzle. The plates' contacts use their own stiffer ``solref`` (soft
contact scales with the 2 g plates' mass: a pad would otherwise sink through them). The
volume of a section follows from its plates' gap with a perimeter-preserving stadium
cross-section: a circle of radius R flattened to half-height a keeps its perimeter 2πR as
two semicircles of radius a joined by flats of length π(R − a), so
A(a) = πa² + 2a·π(R − a) = πa(2R − a). The paste that leaves the nozzle is
the largest volume loss so far (paste does not flow back in); it is emitted as small
spheres, parked out of the scene with collisions off until the lost volume passes the
next one's volume, then released at the nozzle (position and velocity set at a control
step: the one exception to "no teleport" of DESIGN §5). A sphere resting on the brush's
bristle block counts as paste on the bristles.

## Success and Failure
Success: the paste resting on the bristles is within the spec's dose band
(``target_ml``) and none is still falling, for ``success_hold_s``. Progress: 0 unless the
brush is held (the left hand's contacts carry at least ``held_weight_fraction`` of its
weight), then 0.1 × paste out of the nozzle + 0.9 × paste on the bristles, each over the
band's lower end: 0 at reset and for a hand that squeezes nothing. Failures come from the
physics (a laminate tube does not burst under fingertip forces): ``overflow`` (the paste
out of the tube, its largest volume loss, past ``overflow_ml``: too much), ``miss`` (paste
fallen past the bristles, more than ``miss_ml``), ``drop`` (tube or brush falling, or away
from the hand that held it). Too little paste is no failure: such an episode runs to
``max_episode_steps`` and is truncated. Success and failure terminate the episode. The
task's measures (paste on the bristles, out, emitted, fallen and moving, lost volume,
plate force, the brush's lift by the hand and held flag, tube and brush displacement) are
in ``info`` under ``task/``. docs/physical-limits.md gives every limit's
and material figure's basis.

## Starting State
The tube undeformed on its shelf, all paste spheres parked. The left hand holds the brush
off to the side of the nozzle, in the barrel grip placed at reset where the digits touch
the handle, the servos closing a little past that; the right hand's fingers point down,
4 cm over the tube's pressed sections. ``[randomization]`` draws, from the episode seed:
the wall stiffness, paste damping and tube mass, the wall, handle and bristle friction,
the tube's place on the shelf, and where along its handle the left hand holds the brush.

## Arguments
``gym.make("HACo/SqueezeToothpaste-v0", **kwargs)`` passes ``kwargs`` to
``haco_bench.envs.base.HACoEnv``: ``cameras``, ``image_size``, ``deform_res``,
``sensor_dropout``, ``render_mode``, ``render_size``. The task's own parameters (tube,
paste, brush, shelf, limits, randomisation, the scripted expert's plan and gains) are the
spec ``tasks/squeeze_toothpaste.toml``; ``SqueezeToothpaste(spec)`` takes a
``SqueezeToothpasteSpec`` in its place.

## Version History
* v0: first version.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numba
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.contacts import require_elliptic
from haco_bench.sim.poses import (
    BARREL_AXIS,
    BARREL_TOUCH,
    FINGERS_DOWN,
    TUBE_PRESS_POINT,
    barrel_grip_q,
    mirror,
    tube_press_q,
)
from haco_bench.sim.robot import EE_POS, TABLE_Z
from haco_bench.tasks.base import (
    Task,
    TaskStatus,
    robot_geoms,
    robot_normal_forces,
    set_free_pose,
    uniform,
)
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec

_PLATE_HALF = 0.003  # half-thickness of a wall plate, m
_PLATE_SOLREF = (0.01, 1.0)  # plate contacts: a pad loads the face, not the inside (DESIGN §11)
_PARK = np.array([0.0, 1.5, -0.5])  # where unreleased paste waits (below the floor, apart)


@numba.njit(cache=True, nogil=True)
def _brush_lift(n, geom, frame, efc_address, dim, efc_force, brush_geom, robot_geom):
    """Σ over the robot-brush contacts, in contact order, of the world z of the contact
    force on the brush (`SqueezeToothpaste.brush_lift_n`): the force acts on geom 2, in
    the contact frame (rows: normal, tangents), so its world z is Σ_j f_j frame[j, 2]."""
    lift = 0.0
    for c in range(n):
        g1, g2 = geom[c, 0], geom[c, 1]
        second = brush_geom[g2] and robot_geom[g1]
        if not (second or (brush_geom[g1] and robot_geom[g2])):
            continue
        adr, up = efc_address[c], 0.0
        if adr >= 0:
            for j in range(min(dim[c], 3)):
                up += efc_force[adr + j] * frame[c, 3 * j + 2]
        lift += up if second else -up
    return lift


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
    target_ml: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Brush:
    handle_radius_m: float
    handle_half_length_m: float
    head_half_size_m: tuple[float, ...]
    mass_kg: float
    held_weight_fraction: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Shelf:
    half_size_m: tuple[float, ...]
    x_m: float
    y_m: float
    tube_press_sections: tuple[int, ...]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    overflow_ml: float
    miss_ml: float
    drop_speed_mps: float
    drop_distance_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Randomization:
    wall_stiffness_scale: tuple[float, float]
    paste_damping_scale: tuple[float, float]
    tube_mass_scale: tuple[float, float]
    friction: tuple[float, float]
    brush_slide_m: tuple[float, float]
    tube_x_m: tuple[float, float]
    tube_y_m: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    press_depth_m: float
    press_ramp_steps: int
    squeeze_steps: int
    stop_ml: float
    lift_steps: int
    drop_height_m: float
    brush_grip_squeeze: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class SqueezeToothpasteSpec(TaskSpec):
    tube: Tube
    paste: Paste
    brush: Brush
    shelf: Shelf
    limits: Limits
    randomization: Randomization
    plan: Plan
    compliance: ComplianceSpec


def stadium_area(radius: float, half_gap: np.ndarray) -> np.ndarray:
    """Cross-section area of a tube of ``radius`` flattened to ``half_gap`` (0..R), its
    perimeter kept: πa(2R − a)."""
    a = np.clip(half_gap, 0.0, radius)
    return np.pi * a * (2.0 * radius - a)


def particle_volume(radius: float) -> float:
    return 4.0 / 3.0 * np.pi * radius**3


class ToothpastePhysics:
    """The tube, the paste and the brush: building, the volume measurement, emission and
    where the paste landed (the task class around it: `SqueezeToothpaste`)."""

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
                # 6 mm plates (outer face at R + 0.8 mm) that a soft fingertip cannot push
                # through; they travel in until their inner faces meet
                plate = tube.add_body(
                    name=f"tube_plate{k}{side}",
                    pos=(sign * (t.radius_m - _PLATE_HALF + 0.0008), 0, z),
                )
                plate.add_joint(
                    name=f"tube_wall{k}{side}", type=mujoco.mjtJoint.mjJNT_SLIDE,
                    axis=(-sign, 0, 0), range=(0.0, t.radius_m - 2 * _PLATE_HALF + 0.0008),
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    stiffness=t.wall_stiffness_n_per_m, springyield=t.wall_yield_m,
                    damping=t.paste_damping_ns_per_m, armature=0.005,
                )  # fmt: skip
                plate.add_geom(
                    name=f"tube_wall_geom{k}{side}", type=box,
                    size=(_PLATE_HALF, t.radius_m, t.section_length_m / 2 * 0.98),
                    mass=t.wall_mass_kg, rgba=white, **obj,
                    solref=_PLATE_SOLREF, priority=1,  # its own contact stiffness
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
        self._paste_xyz = self.paste_q[:, None] + np.arange(3)  # qpos entries of each position
        self._paste_vxyz = self.paste_v[:, None] + np.arange(3)  # qvel entries of its velocity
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
        """The tube's volume loss now, from its sections' deformed cross-sections
        (`stadium_area` of each `section_half_gaps`, on plain floats)."""
        t = self.spec.tube
        r, full, lost = t.radius_m, math.pi * t.radius_m**2, 0.0
        q = data.qpos[self.wall_q].tolist()  # inward travel of each section's plates
        for qa, qb in q:
            a = min(max(r - (qa + qb) / 2, 0.0), r)
            lost += (full - math.pi * a * (2.0 * r - a)) * t.section_length_m
        return lost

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

    def paste_pos(self, data: mujoco.MjData) -> np.ndarray:
        """(released, 3) world positions of the released paste, from qpos (current even
        right after `emit`, before the next forward pass)."""
        return data.qpos[self._paste_xyz[: self.released]]

    def paste_speed(self, data: mujoco.MjData) -> np.ndarray:
        """(released,) linear speeds of the released paste, m/s (free-joint qvel)."""
        return np.linalg.norm(data.qvel[self._paste_vxyz[: self.released]], axis=1)

    def on_bristles(
        self, model: mujoco.MjModel, data: mujoco.MjData, pos: np.ndarray | None = None
    ) -> np.ndarray:
        """(released,) bool: each released particle rests on the bristle block (its centre
        inside the block's footprint, from one radius below its top face to three above);
        ``pos``: `paste_pos`, if the caller has it."""
        if self.released == 0:
            return np.zeros(0, bool)
        g = self.bristles
        rot = data.geom_xmat[g].reshape(3, 3)
        rel = ((self.paste_pos(data) if pos is None else pos) - data.geom_xpos[g]) @ rot
        h = model.geom_size[g]
        r = self.spec.paste.particle_radius_m
        inside = (np.abs(rel[:, 0]) <= h[0]) & (np.abs(rel[:, 1]) <= h[1])
        return inside & (rel[:, 2] >= h[2] - r) & (rel[:, 2] <= h[2] + 3 * r)


# The tube lying on the shelf along y, nozzle toward +y, the plates' normal (tube x)
# vertical: plate "a" on top (pressed), "b" underneath (on the shelf); tube y = -x.
TUBE_ON_SHELF = np.column_stack([(0, 0, 1), (-1, 0, 0), (0, -1, 0)]).astype(float)
# Left hand holding the brush: palm up, fingers toward -y (across the body), thumb forward
# (+x). The brush's frame in the left palm frame: handle x (toward the head) = palm -y,
# bristles z = palm x (up), y = -palm z. The grip holds the handle BRUSH_GRIP_OFFSET behind
# its middle, so the head sticks out past the thumb.
BRUSH_ROT = np.column_stack([(0, 0, 1), (-1, 0, 0), (0, -1, 0)]).astype(float)
BRUSH_IN_PALM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
BRUSH_GRIP_OFFSET = 0.02


class SqueezeToothpaste(Task):
    name = "squeeze_toothpaste"
    spec_cls = SqueezeToothpasteSpec
    failure_reasons = ("overflow", "miss", "drop")
    spec: SqueezeToothpasteSpec

    def __init__(self, spec: SqueezeToothpasteSpec | None = None) -> None:
        super().__init__(spec)
        self.physics = ToothpastePhysics(self.spec)

    # ------------------------------------------------------------------------- building
    def _shelf_top(self) -> float:
        return TABLE_Z + 2 * self.spec.shelf.half_size_m[2]

    def _tube_rest(self) -> np.ndarray:
        """Tube centre resting on the shelf, its shoulder at the shelf's +y edge."""
        sh, t = self.spec.shelf, self.spec.tube
        half = t.sections * t.section_length_m / 2
        return np.array([sh.x_m, sh.y_m - half - 0.006, self._shelf_top() + t.radius_m + 0.0008])

    def build(self, spec: mujoco.MjSpec) -> None:
        sh = self.spec.shelf
        hs = sh.half_size_m
        shelf = spec.worldbody.add_body(name="shelf", pos=(sh.x_m, sh.y_m - hs[1], TABLE_Z + hs[2]))
        shelf.add_geom(
            name="shelf_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=hs,
            rgba=(0.55, 0.45, 0.35, 1), contype=C.CONTYPE["object"],
            conaffinity=C.CONAFFINITY["object"],
        )  # fmt: skip
        self.physics.build(spec, tube_pos=tuple(self._tube_rest()))

    def bind(self, model: mujoco.MjModel) -> None:
        require_elliptic(model, "SqueezeToothpaste's brush lift")
        ph = self.physics
        ph.bind(model)
        self.tube, self.brush = ph.tube, ph.brush
        self.nozzle_site = ph.nozzle_site
        self.bristles = ph.bristles
        self.left_palm = model.body("left_palm").id
        n = self.spec.tube.sections
        self.plate_geoms = np.array(
            [[model.geom(f"tube_wall_geom{k}{s}").id for s in "ab"] for k in range(n)]
        )
        self.plate_index = np.full(model.ngeom, -1)
        self.plate_index[self.plate_geoms.ravel()] = np.arange(2 * n)
        self.robot_geom = robot_geoms(model)
        self.brush_geoms = np.flatnonzero(model.geom_bodyid == self.brush)
        self.brush_geom_mask = model.geom_bodyid == self.brush
        self._brush_weight = float(-model.opt.gravity[2] * model.body_subtreemass[self.brush])
        self.wall_joints = model.dof_jntid[ph.wall_dof.ravel()]
        self.left_hand_q = np.array([model.joint(f"left_{j}").qposadr[0] for j in C.HAND_JOINTS])
        self.brush_q = model.joint("brush_free").qposadr[0]
        self.brush_v = model.joint("brush_free").dofadr[0]
        self._reset_state()

    def _reset_state(self) -> None:  # the paste's state is the physics' (park, bind)
        self._tube_ref = self._tube_rest()  # where the tube was laid on the shelf
        self._brush_ref: np.ndarray | None = None  # brush in the left palm frame, first held
        self._plate_force = 0.0

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r, ph = self.spec.randomization, self.physics
        walls = self.wall_joints
        model.jnt_stiffness[walls] = pristine.jnt_stiffness[walls] * uniform(
            rng, r.wall_stiffness_scale
        )
        dofs = ph.wall_dof.ravel()
        model.dof_damping[dofs] = pristine.dof_damping[dofs] * uniform(rng, r.paste_damping_scale)
        ms = uniform(rng, r.tube_mass_scale)
        model.body_mass[self.tube] = pristine.body_mass[self.tube] * ms
        model.body_inertia[self.tube] = pristine.body_inertia[self.tube] * ms
        mu = uniform(rng, r.friction)
        for g in (*self.plate_geoms.ravel(), *self.brush_geoms):
            model.geom_friction[g, 0] = pristine.geom_friction[g, 0] * mu
        ph.park(model, data)
        mujoco.mj_kinematics(model, data)
        # the tube on the shelf
        rest = self._tube_rest() + [uniform(rng, r.tube_x_m), uniform(rng, r.tube_y_m), 0.0]
        set_free_pose(data, ph.tube_q, rest, TUBE_ON_SHELF)
        data.qpos[ph.wall_q.ravel()] = 0.0
        # the brush in the left hand's barrel grip, bristles up
        data.qpos[self.left_hand_q] = barrel_grip_q(BARREL_TOUCH)
        lp, lr = data.xpos[self.left_palm], data.xmat[self.left_palm].reshape(3, 3)
        along = BRUSH_IN_PALM[:, 0] * (BRUSH_GRIP_OFFSET + uniform(rng, r.brush_slide_m))
        set_free_pose(data, self.brush_q, lp + lr @ (mirror(BARREL_AXIS, "left") + along),
                      lr @ BRUSH_IN_PALM)  # fmt: skip
        self._reset_state()
        self._tube_ref = rest

    # ------------------------------------------------------------------------- stepping
    def _plate_forces(self, model, data) -> np.ndarray:
        """(2 * sections,) total normal force of the robot on each wall plate, N."""
        return robot_normal_forces(
            model, data, self.plate_index, self.plate_geoms.size, self.robot_geom
        )

    def _brush_in_palm(self, data) -> np.ndarray:
        rot = data.xmat[self.left_palm].reshape(3, 3)
        return rot.T @ (data.xpos[self.brush] - data.xpos[self.left_palm])

    def after_step(self, model, data) -> None:
        self.physics.emit(model, data)
        self._plate_force = float(self._plate_forces(model, data).max())
        if self._brush_ref is None:
            self._brush_ref = self._brush_in_palm(data)

    def away(self, data) -> tuple[float, float]:
        """(m) how far the tube has moved over the shelf from where it was laid, and the
        brush in the left palm frame since it was first held."""
        x, y = (data.xpos[self.tube, :2] - self._tube_ref[:2]).tolist()
        tube = math.sqrt(x * x + y * y)
        if self._brush_ref is None:
            return tube, 0.0
        rel = self._brush_in_palm(data) - self._brush_ref
        return tube, math.sqrt(float(rel @ rel))

    def paste_state(self, model, data) -> tuple[int, int, int]:
        """(resting on the bristles, fallen past them and at rest, still moving) counts of
        the released paste: a particle is moving while its speed is over 2 cm/s, and has
        fallen past the bristles once it is 1 cm below their top (paste caught elsewhere,
        e.g. on the fingers, is none of these)."""
        ph = self.physics
        n = ph.released
        if n == 0:
            return 0, 0, 0
        pos = ph.paste_pos(data)
        on = ph.on_bristles(model, data, pos)
        moving = ph.paste_speed(data) > 0.02
        top = data.geom_xpos[self.bristles, 2] + model.geom_size[self.bristles, 2]
        fallen = ~on & (pos[:, 2] < top - 0.01)
        return int((on & ~moving).sum()), int((fallen & ~moving).sum()), int(moving.sum())

    def brush_lift_n(self, model, data) -> float:
        """Upward (world z) force, N, of the robot's geoms on the brush, summed over their
        contacts: what the hand carries of the brush's weight."""
        n = data.ncon
        if n == 0:
            return 0.0
        con = data.contact
        return _brush_lift(
            n, con.geom, con.frame, con.efc_address, con.dim, data.efc_force,
            self.brush_geom_mask, self.robot_geom,
        )  # fmt: skip

    # ------------------------------------------------------------------------- judging
    def evaluate(self, model, data) -> TaskStatus:
        lim, paste, ph = self.spec.limits, self.spec.paste, self.physics
        vol = particle_volume(paste.particle_radius_m) * 1e6  # mL per particle
        on, fallen, moving = self.paste_state(model, data)
        out_ml = ph.lost_max * 1e6  # paste out of the tube: its largest volume loss so far
        tube_away, brush_away = self.away(data)
        vz = min(data.qvel[ph.tube_v + 2], data.qvel[self.brush_v + 2])
        low = (data.xpos[self.tube, 2] < self._shelf_top()
               or data.xpos[self.brush, 2] < TABLE_Z + 0.01)  # fmt: skip
        lo, hi = paste.target_ml
        failure = None
        if out_ml > lim.overflow_ml:
            failure = "overflow"
        elif fallen * vol > lim.miss_ml:
            failure = "miss"
        elif vz < -lim.drop_speed_mps or max(tube_away, brush_away) > lim.drop_distance_m or low:
            failure = "drop"
        on_ml = on * vol
        success = lo <= on_ml <= hi and moving == 0
        lift = self.brush_lift_n(model, data)
        held = lift >= self.spec.brush.held_weight_fraction * self._brush_weight
        seen_ml = ph.released * vol  # paste out of the nozzle, in whole particles
        progress = float(held) * (0.1 * min(seen_ml / lo, 1.0) + 0.9 * min(on_ml / lo, 1.0))
        terms = {
            "paste_on_bristles_ml": on_ml, "paste_out_ml": out_ml,
            "paste_emitted_ml": seen_ml, "paste_fallen_ml": fallen * vol,
            "paste_moving": float(moving), "lost_volume_ml": ph.lost_volume_m3(data) * 1e6,
            "plate_force_n": self._plate_force, "brush_lift_n": lift, "brush_held": float(held),
            "tube_moved_m": tube_away, "brush_slip_m": brush_away,
        }  # fmt: skip
        return TaskStatus(success, failure, float(progress), terms)

    # ---------------------------------------------------------------------- start pose
    def _press_local(self) -> np.ndarray:
        """The point on the tube's top wall between the pressed sections' centres (under
        the index and middle pads of the press), tube frame."""
        t, k = self.spec.tube, self.spec.shelf.tube_press_sections
        half = t.sections * t.section_length_m / 2
        return np.array([t.radius_m + 0.0008, 0.0, half - (np.mean(k) + 0.5) * t.section_length_m])

    def press_point(self, data) -> np.ndarray:
        """`_press_local` in the world, where the tube is now."""
        return data.xpos[self.tube] + data.xmat[self.tube].reshape(3, 3) @ self._press_local()

    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Left: the brush held off to the side of the nozzle; right: fingers down, 4 cm
        over the tube's pressed sections."""
        press = self._tube_rest() + TUBE_ON_SHELF @ self._press_local()
        right = press + [0.0, 0.0, 0.04] + FINGERS_DOWN @ (np.asarray(EE_POS) - TUBE_PRESS_POINT)
        return [
            (np.array([0.07, 0.04, TABLE_Z + 0.09]), BRUSH_ROT),
            (right, FINGERS_DOWN),
        ]

    def initial_hand_q(self) -> np.ndarray:
        """Servo targets at the start: left hand closing a little past where `reset` puts
        its digits (touching the handle); right hand in the tube press pose (`tube_press_q`)."""
        return np.r_[
            barrel_grip_q(BARREL_TOUCH + self.spec.plan.brush_grip_squeeze), tube_press_q()
        ]

    def privileged_state(self, model, data) -> dict[str, np.ndarray]:
        b = self.bristles
        return {
            "tube_pos": data.xpos[self.tube].copy(),
            "nozzle_pos": data.site_xpos[self.nozzle_site].copy(),
            "bristles_pos": data.geom_xpos[b].copy(),
            "bristles_xmat": data.geom_xmat[b].reshape(3, 3).copy(),
            "bristles_half_size": model.geom_size[b].copy(),
            "paste_released": np.array(self.physics.released),
        }
