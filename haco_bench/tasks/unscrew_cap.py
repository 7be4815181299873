"""HACo/UnscrewCap-v0: stabilise a thin-walled bottle, unscrew its cap, lift the cap off.

## Description
The left hand braces a factory-filled thin-walled PET bottle standing on the table; the
right hand unscrews its cap by fingertip friction in press-and-turn regrasp cycles and
lifts it off. The bottle is a free body of primitives (wall, shoulder, neck). The thread
is a hidden follower body on the bottle with a hinge and a slide about/along the bottle
axis, coupled by a joint equality ``slide = pitch / 2π · hinge`` (3 mm per turn); the cap
is a free body welded to the follower while threaded. When the hinge passes
``release_turns`` the thread runs out: both equalities are switched off and the cap is a
free body resting on the neck, held only by contact, and the bottle is open. Turning
comes from fingertip friction on the cap's skirt. MuJoCo's wall is rigid: its deflection
is computed from the hand's normal forces and the shell's stiffness (``[bottle]``), and
the liquid it displaces from a dent model (docs/physical-limits.md).

## Success and Failure
Success: the cap released from its thread, its bottom ``lift_m`` above the neck top,
touched by the robot, the bottle within its tipping angle, for ``success_hold_s``.
Progress: 0.8 × turns / ``release_turns``, plus 0.2 × the lift once the cap is free. All
failures are read from the physics each control step: ``spill`` (the bottle open and the
liquid displaced by the dents the hand's normal forces make in its side wall and
shoulder over the headspace, or tilted past the angle at which the liquid reaches the
mouth; a closed bottle only builds pressure), ``tip`` (the bottle tilted past its static
tipping angle, atan(R / z_com): it falls over), ``drop`` (bottle or cap falling, the
bottle off the table, or the cap fallen below the neck). Success and failure terminate
the episode; ``max_episode_steps`` truncates it. The task's measures are in ``info``
under ``task/`` (cap turns and lift, axial pull, side-wall, shoulder and cap forces,
displaced volume and headspace, bottle tilt, released).

## Starting State
The robot at the task's start pose: the left palm facing the bottle from +y, fingers
forward (+x), thumb up; the right hand over the cap, fingers pointing down, palm facing
+x, thumb toward -y. The cap starts on its thread, fully tightened. ``[randomization]``
draws, from the episode seed: the bottle's position (x, y) and yaw, its wall radius and
headspace (its mass is the shell's plus the liquid's), the bottle and cap surface friction, and the cap's tightness (extra hinge
friction).

## Arguments
``gym.make("HACo/UnscrewCap-v0", **kwargs)`` passes ``kwargs`` to
``haco_bench.envs.base.HACoEnv``: ``cameras``, ``image_size``, ``deform_res``,
``sensor_dropout``, ``render_mode``, ``render_size``. The task's own parameters (bottle,
cap and thread geometry, limits, randomisation, the scripted expert's plan and gains) are
the spec ``tasks/unscrew_cap.toml``; ``UnscrewCap(spec)`` takes an ``UnscrewCapSpec`` in
its place.

## Version History
* v0: first version; physical limits (spill, tip, drop; no crush or strip), a product
  fill.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numba
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.contacts import require_elliptic
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import Task, TaskStatus, robot_geoms, uniform
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec

_EQUALITY = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
_GAP = 0.0005  # cap top disc above the neck top when fully tightened, m
# Thread and cap weld: near-hard (impedance 0.999+) and fast (2 timesteps). MuJoCo's soft
# constraints scale with the effective mass, and the follower and cap weigh grams, so
# default solref/solimp let a 5 N pull stretch the thread by centimetres.
_EQ_SOLREF = (0.004, 1.0)
_EQ_SOLIMP = (0.999, 0.9999, 0.001, 0.5, 2.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Bottle:
    radius_m: float
    half_height_m: float
    neck_radius_m: float
    neck_half_height_m: float
    neck_bore_m: float  # inner radius of the neck finish
    shell_mass_kg: float  # the empty PET bottle
    liquid_density_kg_m3: float
    wall_stiffness_n_per_m: float  # radial (pinch) stiffness of the side wall
    shoulder_stiffness_n_per_m: float  # point-load stiffness of the shoulder shell


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cap:
    radius_m: float
    mass_kg: float
    skirt_boxes: int


@dataclasses.dataclass(frozen=True, kw_only=True)
class Thread:
    pitch_m: float
    release_turns: float
    hinge_friction_nm: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    drop_speed_mps: float
    lift_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Randomization:
    bottle_x: tuple[float, float]
    bottle_y: tuple[float, float]
    bottle_yaw: tuple[float, float]
    radius_scale: tuple[float, float]
    headspace_fraction: tuple[float, float]
    friction: tuple[float, float]
    tightness_nm: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    """The force-blind operator's plan: how far its poses go through the cap."""

    press_depth_m: float  # fingertip target below the cap top while turning
    sweep_rad: float  # wrist turn per regrasp cycle
    speed_rad_s: float
    squeeze_depth_m: float  # scissor pads past touching the cap skirt while lifting
    brace_depth_m: float  # left fingertip target below the bottle's wall-top ring
    # A variant, off unless the TOML sets it (docs/haco-policy-history.md, "An expert that
    # tries the lift"). 0: turn until one whole sweep began with the thread run out, then
    # lift. > 0: from the first sweep that ends with the cap this many turns out, try the
    # scissor lift at the end of every sweep; a cap still on its thread stays put as the
    # pads slide up its skirt, and the hand goes back to turning
    try_lift_turns: float = 0.0
    try_rise_m: float = 0.015  # how far a try lifts before it looks whether the cap came


@dataclasses.dataclass(frozen=True, kw_only=True)
class UnscrewCapSpec(TaskSpec):
    bottle: Bottle
    cap: Cap
    thread: Thread
    limits: Limits
    randomization: Randomization
    plan: Plan
    compliance: ComplianceSpec


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def tilt_deg(xmat: np.ndarray) -> float:
    """Angle between a body's z axis and the world vertical, degrees."""
    return math.degrees(math.acos(min(max(float(xmat.flat[8]), -1.0), 1.0)))  # row 2, col 2


def yaw_rad(xmat: np.ndarray) -> float:
    """A body's heading about the world vertical (its x axis projected on the table), rad."""
    m = xmat.reshape(3, 3)
    return float(np.arctan2(m[1, 0], m[0, 0]))


_SHOULDER_HALF_M = 0.008  # the shoulder: a cylinder 0.6 R_nominal wide, 16 mm tall


def capacity_m3(radius_m: float, shoulder_radius_m: float, b: Bottle) -> float:
    """Brimful capacity m³ of the bottle's primitives: the body and shoulder cylinders
    (outer volumes: the thin wall is < 3 % of them) and the neck finish's bore."""
    body = np.pi * radius_m**2 * 2 * b.half_height_m
    shoulder = np.pi * shoulder_radius_m**2 * 2 * _SHOULDER_HALF_M
    neck = np.pi * b.neck_bore_m**2 * 2 * b.neck_half_height_m
    return float(body + shoulder + neck)


def displaced_volume_m3(
    wall_n: float, shoulder_n: float, radius_m: float, wall_k: float, shoulder_k: float
) -> float:
    """Liquid volume m³ the hand's normal forces N displace by denting the shell: one
    cone-shaped dent of radius ``radius_m`` and depth F / k per unit of force, (π/3) R² δ,
    summed over the side wall (``wall_k``) and the shoulder (``shoulder_k``), N/m."""
    return float(np.pi / 3 * radius_m**2 * (wall_n / wall_k + shoulder_n / shoulder_k))


def spill_tilt_deg(headspace_m3: float, radius_m: float) -> float:
    """Tilt, degrees, at which an open bottle's liquid reaches the mouth: the headspace
    equals the wedge (2/3) R³ tan θ above the free surface through the mouth of a
    flat-topped cylinder of radius R (a real shoulder only raises it)."""
    return float(np.degrees(np.arctan(1.5 * headspace_m3 / radius_m**3)))


def tip_over_deg(radius_m: float, com_height_m: float) -> float:
    """Static tipping angle, degrees: past it the weight's line leaves the base rim."""
    return float(np.degrees(np.arctan(radius_m / com_height_m)))


class UnscrewCap(Task):
    name = "unscrew_cap"
    spec_cls = UnscrewCapSpec
    failure_reasons = ("spill", "tip", "drop")
    spec: UnscrewCapSpec

    # ------------------------------------------------------------------------- building
    def _neck_top(self) -> float:
        b = self.spec.bottle
        return b.half_height_m + 2 * _SHOULDER_HALF_M + 2 * b.neck_half_height_m

    def build(self, spec: mujoco.MjSpec) -> None:
        b, c, t = self.spec.bottle, self.spec.cap, self.spec.thread
        obj = dict(contype=C.CONTYPE["object"], conaffinity=C.CONAFFINITY["object"])
        z0 = TABLE_Z + b.half_height_m
        # the mean fill; reset sets each episode's (the shoulder and neck weigh 8 g)
        head = float(np.mean(self.spec.randomization.headspace_fraction))
        volume = (1 - head) * capacity_m3(b.radius_m, 0.6 * b.radius_m, b)
        wall_mass = b.shell_mass_kg + b.liquid_density_kg_m3 * volume - 0.008
        bottle = spec.worldbody.add_body(name="bottle", pos=(0.15, 0.0, z0))
        bottle.add_freejoint(name="bottle_free")
        cyl = mujoco.mjtGeom.mjGEOM_CYLINDER
        bottle.add_geom(
            name="bottle_wall", type=cyl, size=(b.radius_m, b.half_height_m, 0),
            mass=wall_mass, rgba=(0.55, 0.8, 0.95, 0.9), **obj,
        )  # fmt: skip
        bottle.add_geom(
            name="bottle_shoulder", type=cyl, size=(0.6 * b.radius_m, _SHOULDER_HALF_M, 0),
            pos=(0, 0, b.half_height_m + _SHOULDER_HALF_M), mass=0.005, rgba=(0.55, 0.8, 0.95, 0.9), **obj,
        )  # fmt: skip
        bottle.add_geom(
            name="bottle_neck", type=cyl, size=(b.neck_radius_m, b.neck_half_height_m, 0),
            pos=(0, 0, self._neck_top() - b.neck_half_height_m), mass=0.003,
            rgba=(0.9, 0.9, 0.9, 1), **obj,
        )  # fmt: skip
        bottle.add_site(name="neck_top", pos=(0, 0, self._neck_top()))
        follower = bottle.add_body(name="thread_follower", pos=(0, 0, self._neck_top() + _GAP))
        follower.mass, follower.inertia, follower.explicitinertial = 1e-3, (1e-7,) * 3, True
        follower.add_joint(
            name="cap_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=(0, 0, 1),
            range=(0.0, 0.02), armature=0.5,
        )  # fmt: skip
        follower.add_joint(
            name="cap_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=(0, 0, 1),
            range=(-0.3, 2 * np.pi * (t.release_turns + 0.5)), armature=1e-5,
            frictionloss=t.hinge_friction_nm,
        )  # fmt: skip
        cap = spec.worldbody.add_body(name="cap", pos=(0.15, 0.0, z0 + self._neck_top() + _GAP))
        cap.add_freejoint(name="cap_free")
        skirt_h = 0.008
        n = c.skirt_boxes
        m_each = c.mass_kg / (n + 1)
        cap.add_geom(
            name="cap_top", type=cyl, size=(c.radius_m, 0.002, 0), pos=(0, 0, 0.002),
            mass=m_each, rgba=(0.9, 0.25, 0.2, 1), **obj,
        )  # fmt: skip
        r_mid = c.radius_m - 0.0015
        half_t = r_mid * np.tan(np.pi / n) + 0.0005
        for k in range(n):
            a = 2 * np.pi * k / n
            cap.add_geom(
                name=f"cap_skirt{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=(0.0015, half_t, skirt_h), pos=(r_mid * np.cos(a), r_mid * np.sin(a), -skirt_h + 0.004),
                quat=_yaw_quat(a), mass=m_each, rgba=(0.9, 0.25, 0.2, 1), **obj,
            )  # fmt: skip
        spec.add_equality(
            name="thread", type=mujoco.mjtEq.mjEQ_JOINT, name1="cap_slide", name2="cap_hinge",
            data=np.r_[0.0, t.pitch_m / (2 * np.pi), 0, 0, 0, np.zeros(7)],
            solref=_EQ_SOLREF, solimp=_EQ_SOLIMP,
        )  # fmt: skip
        spec.add_equality(
            name="cap_on_thread", type=mujoco.mjtEq.mjEQ_WELD, name1="cap",
            name2="thread_follower", objtype=mujoco.mjtObj.mjOBJ_BODY,
            # anchor 0, relpose all zero = "take it from qpos0", torquescale 1
            data=np.r_[np.zeros(10), 1.0, 0.0],
            solref=_EQ_SOLREF, solimp=_EQ_SOLIMP,
        )  # fmt: skip

    def bind(self, model: mujoco.MjModel) -> None:
        require_elliptic(model, "UnscrewCap's contact loads")
        self.bottle = model.body("bottle").id
        self.cap = model.body("cap").id
        self.wall = model.geom("bottle_wall").id
        self.shoulder = model.geom("bottle_shoulder").id
        self.bottle_geoms = np.flatnonzero(model.geom_bodyid == self.bottle)
        self.cap_geoms = np.flatnonzero(model.geom_bodyid == self.cap)
        self.object_geoms = np.r_[self.bottle_geoms, self.cap_geoms]
        self.robot_geom = robot_geoms(model)
        self.load_group = np.full(model.ngeom, -1)  # shell_loads: 0 the bottle shell, 1 the cap
        self.load_group[[self.wall, self.shoulder]] = 0
        self.load_group[self.cap_geoms] = 1
        self.eq_thread = model.equality("thread").id
        self.eq_weld = model.equality("cap_on_thread").id
        self.hinge_q = model.joint("cap_hinge").qposadr[0]
        self.hinge_dof = model.joint("cap_hinge").dofadr[0]
        self.bottle_q = model.joint("bottle_free").qposadr[0]
        self.bottle_v = model.joint("bottle_free").dofadr[0]
        self.cap_q = model.joint("cap_free").qposadr[0]
        self.cap_v = model.joint("cap_free").dofadr[0]
        self.neck_site = model.site("neck_top").id
        self.cap_offset = model.body_pos[model.body("thread_follower").id].copy()
        self._released_turns = None
        self._set_fill(model, self.spec.bottle.radius_m, float(np.mean(
            self.spec.randomization.headspace_fraction)))  # fmt: skip

    def _set_fill(self, model: mujoco.MjModel, radius_m: float, headspace: float) -> None:
        """This episode's fill: headspace and liquid volumes m³, and the tilt limits."""
        b = self.spec.bottle
        cap = capacity_m3(radius_m, model.geom_size[self.shoulder, 0], b)
        self.radius_m = radius_m
        self.headspace_m3 = headspace * cap
        self.liquid_m3 = cap - self.headspace_m3
        self.spill_deg = spill_tilt_deg(self.headspace_m3, radius_m)
        com = b.half_height_m + model.body_ipos[self.bottle][2]  # above the base
        self.tip_deg = tip_over_deg(radius_m, com)

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r = self.spec.randomization
        scale = uniform(rng, r.radius_scale)
        w = self.wall
        model.geom_size[w, 0] = pristine.geom_size[w, 0] * scale
        model.geom_rbound[w] = np.hypot(model.geom_size[w, 0], model.geom_size[w, 1])
        model.geom_aabb[w, 3:5] = model.geom_size[w, 0]
        b = self.spec.bottle
        self._set_fill(model, float(model.geom_size[w, 0]), uniform(rng, r.headspace_fraction))
        mass = b.shell_mass_kg + b.liquid_density_kg_m3 * self.liquid_m3
        ms = mass / pristine.body_mass[self.bottle]
        model.body_mass[self.bottle] = mass
        model.body_inertia[self.bottle] = pristine.body_inertia[self.bottle] * ms
        mu = uniform(rng, r.friction)
        model.geom_friction[self.object_geoms, 0] = mu
        model.dof_frictionloss[self.hinge_dof] = self.spec.thread.hinge_friction_nm + uniform(
            rng, r.tightness_nm
        )
        pos = np.array(
            [
                uniform(rng, r.bottle_x),
                uniform(rng, r.bottle_y),
                TABLE_Z + self.spec.bottle.half_height_m + 1e-4,
            ]
        )
        quat = _yaw_quat(uniform(rng, r.bottle_yaw))
        data.qpos[self.bottle_q : self.bottle_q + 7] = np.r_[pos, quat]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        data.qpos[self.cap_q : self.cap_q + 7] = np.r_[
            pos + rot.reshape(3, 3) @ self.cap_offset, quat
        ]
        data.eq_active[[self.eq_thread, self.eq_weld]] = 1
        self._released_turns = None

    # ------------------------------------------------------------------------- stepping
    def after_step(self, model, data) -> None:
        if data.eq_active[self.eq_thread] and self.turns(data) >= self.spec.thread.release_turns:
            data.eq_active[[self.eq_thread, self.eq_weld]] = 0  # the thread has run out
            self._released_turns = self.turns(data)

    # ------------------------------------------------------------------------- judging
    def turns(self, data: mujoco.MjData) -> float:
        """Cap turns unscrewed (counter-clockwise seen from above); frozen at release,
        after which the hidden follower no longer moves with the cap."""
        if self._released_turns is not None and not self.threaded(data):
            return self._released_turns
        return float(data.qpos[self.hinge_q] / (2 * np.pi))

    def threaded(self, data: mujoco.MjData) -> bool:
        return bool(data.eq_active[self.eq_thread])

    def axial_pull_n(self, data: mujoco.MjData) -> float:
        """Upward pull N carried by the thread equality (0 once released)."""
        return self._contact_loads(data)[3]

    def shell_loads(self, model, data) -> tuple[float, float, float]:
        """Total normal force N of robot geoms on (the bottle's side wall, its shoulder,
        the cap). A contact on the wall geom counts as side wall when its normal is
        within 60° of radial (|n · bottle axis| < 0.5), else as shoulder (the wall's top
        face is the real bottle's shoulder); the neck finish is thick and not counted."""
        return self._contact_loads(data)[:3]

    def _contact_loads(self, data) -> tuple[float, float, float, float]:
        """(`shell_loads`, `axial_pull_n`) from one pass over the contacts and constraint
        rows. MuJoCo lays out equality rows first, in equality order: the thread
        (equality 0, one row) is row 0 whenever it is active."""
        con, out = data.contact, np.zeros(4)
        _contact_loads(
            data.ncon, con.geom, con.frame, con.efc_address, data.efc_force, data.efc_type,
            data.efc_id, data.nefc, bool(data.eq_active[self.eq_thread]), self.eq_thread,
            self.load_group, self.robot_geom, self.wall, data.xmat[self.bottle], out,
        )  # fmt: skip
        return float(out[0]), float(out[1]), float(out[2]), float(out[3])

    def evaluate(self, model, data) -> TaskStatus:
        lim, b = self.spec.limits, self.spec.bottle
        wall_n, shoulder_n, cap_n, pull = self._contact_loads(data)
        displaced = displaced_volume_m3(
            wall_n, shoulder_n, self.radius_m, b.wall_stiffness_n_per_m,
            b.shoulder_stiffness_n_per_m,
        )  # fmt: skip
        is_open = not self.threaded(data)
        tilt = tilt_deg(data.xmat[self.bottle])
        neck_z = data.site_xpos[self.neck_site, 2]
        lift = float(data.xpos[self.cap, 2] - neck_z - _GAP)
        vz_bottle = data.qvel[self.bottle_v + 2]
        vz_cap = data.qvel[self.cap_v + 2]
        failure = None
        if is_open and (displaced > self.headspace_m3 or tilt > self.spill_deg):
            failure = "spill"
        elif tilt > self.tip_deg:
            failure = "tip"
        elif (
            min(vz_bottle, vz_cap) < -lim.drop_speed_mps
            or data.xpos[self.bottle, 2] < TABLE_Z - 0.05
            or lift < -0.03
        ):
            failure = "drop"
        turns = self.turns(data)
        released = is_open
        success = released and lift >= lim.lift_m and cap_n > 0.0 and tilt <= self.tip_deg
        progress = 0.8 * min(max(turns, 0.0) / self.spec.thread.release_turns, 1.0)
        progress += 0.2 * min(max(lift / lim.lift_m, 0.0), 1.0) if released else 0.0
        terms = {
            "cap_turns": turns, "cap_lift_m": lift, "axial_pull_n": pull,
            "bottle_wall_force_n": wall_n, "bottle_shoulder_force_n": shoulder_n,
            "cap_force_n": cap_n, "bottle_tilt_deg": tilt, "released": float(released),
            "displaced_ml": displaced * 1e6, "headspace_ml": self.headspace_m3 * 1e6,
        }  # fmt: skip
        return TaskStatus(success, failure, float(progress), terms)

    # ---------------------------------------------------------------------- start pose
    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        # Left: palm facing the bottle from +y, fingers forward (+x), thumb up.
        left = np.column_stack([(0, -1, 0), (0, 0, -1), (1, 0, 0)]).astype(float)
        # Right: fingers pointing down over the cap, palm facing +x, thumb toward -y.
        right = np.column_stack([(1, 0, 0), (0, -1, 0), (0, 0, -1)]).astype(float)
        return [
            (np.array([0.05, 0.30, TABLE_Z + 0.20]), left),
            (np.array([0.15, 0.0, TABLE_Z + 0.34]), right),
        ]

    def privileged_state(self, model, data) -> dict[str, np.ndarray]:
        return {
            "bottle_pos": data.xpos[self.bottle].copy(),
            "bottle_xmat": data.xmat[self.bottle].reshape(3, 3).copy(),
            "cap_pos": data.xpos[self.cap].copy(),
            "cap_xmat": data.xmat[self.cap].reshape(3, 3).copy(),
            "neck_top": data.site_xpos[self.neck_site].copy(),
            "bottle_radius": np.array(model.geom_size[self.wall, 0]),
            "cap_turns": np.array(self.turns(data)),
            "threaded": np.array(float(self.threaded(data))),
        }


@numba.njit(cache=True, nogil=True)
def _contact_loads(
    n, geom, frame, efc_address, efc_force, efc_type, efc_id, nefc, threaded, eq_thread,
    load_group, robot_geom, wall, bottle_xmat, out,
):  # fmt: skip
    """``out`` (4,): each robot contact's normal force on a load group added to [side
    wall, shoulder, cap] in contact order (`UnscrewCap.shell_loads`), then the thread's
    pull, max(0, −f) of constraint row 0 while it is the thread's equality row."""
    for c in range(n):
        g1, g2 = geom[c, 0], geom[c, 1]
        if not (
            (load_group[g1] >= 0 and robot_geom[g2]) or (load_group[g2] >= 0 and robot_geom[g1])
        ):
            continue
        if max(load_group[g1], load_group[g2]) == 1:
            part = 2
        else:  # the bottle's axis is its frame's z: column 2 of the row-major xmat
            along = frame[c, 0] * bottle_xmat[2] + frame[c, 1] * bottle_xmat[5]
            along += frame[c, 2] * bottle_xmat[8]
            part = 0 if (g1 == wall or g2 == wall) and abs(along) < 0.5 else 1
        adr = efc_address[c]
        out[part] += efc_force[adr] if adr >= 0 else 0.0
    if threaded and nefc and efc_type[0] == _EQUALITY and efc_id[0] == eq_thread:
        out[3] = max(0.0, -efc_force[0])
