"""HACo/DrawBalloon-v0: hold a balloon on its stand, draw a smiley face on it with a marker.

## Description
The left fingertips hold a balloon on its ring stand while the right hand draws a smiley
face on the balloon's top with a marker, pressing hard enough to lay ink and not so hard
as to pop it. MuJoCo's flex has no inflation pressure, so the balloon is a light rigid
sphere (latex plus the air inside, most of its weight carried by buoyancy through
``gravcomp``) whose skin is a soft contact: the penetration of a contact is the skin's
indentation, and its force grows about linearly with it (≈ 0.2 N/mm with the spec's
``solref``; the soft constraint's stiffness scales with the contact's effective mass,
which for a light sphere is its own mass whatever touches it, so one calibration holds
for the marker tip and the fingers alike). It rests on a ring stand and the left
fingertips hold it there. The marker is a free body (a jumbo barrel + a felt tip) held
in the right hand's power grasp. Every control step, where the tip touches the skin with
a normal force inside the spec's ink band, the contact point is recorded in the
balloon's body frame: those are the strokes, drawn into the render and scored against a
smiley template (two eye strokes and a mouth arc on the top of the balloon).

## Success and Failure
Success: the ink covers ``coverage`` of the template's points (a point is covered when
ink lies within the line radius) while the marker is held, for ``success_hold_s``.
Progress: 0.1 while the marker is held + 0.9 × coverage / ``coverage``. Failures come from
the physics: ``pop`` (the tip's normal force, the hands' total squeeze or any indentation
over a limit), ``pen_slip`` (the marker moved in the grasp: its pose in the right palm
frame drifted past a limit since it was grasped), ``drop`` (marker or balloon falling,
the marker below the table top, or the balloon rolling off its stand). Success and
failure terminate the episode; ``max_episode_steps`` truncates it. The task's measures
(coverage, ink points, tip force and indentation, squeeze, pen slip, …) are in ``info``
under ``task/``.

## Starting State
The balloon resting on its stand, no ink. The left hand over the balloon, palm down,
fingers toward -y; the right hand holding the marker in its power grasp, placed at reset
where the digits touch its barrel, with the servos squeezing past that
(``plan.grip_squeeze``). ``[randomization]`` draws, from the episode seed: the stand's
position (x, y), the balloon's radius and mass, skin and barrel friction, and where along
the barrel the grasp holds the marker.

## Arguments
``gym.make("HACo/DrawBalloon-v0", **kwargs)`` passes ``kwargs`` to
``haco_bench.envs.base.HACoEnv``: ``cameras``, ``image_size``, ``deform_res``,
``sensor_dropout``, ``render_mode``, ``render_size``. The task's own parameters (balloon,
stand, marker, ink band, template, limits, randomisation, the scripted expert's plan and
gains) are the spec ``tasks/draw_balloon.toml``; ``DrawBalloon(spec)`` takes a
``DrawBalloonSpec`` in its place.

## Version History
* v0: first version.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.poses import BARREL_AXIS, BARREL_TOUCH, BRACE_ROT, barrel_grip_q
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import Task, TaskStatus, robot_geoms, set_free_pose, uniform
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec

_RING_SEGMENTS = 12
_RING_TUBE = 0.004  # minor radius of the stand's ring, m
_INK_RGBA = np.array([0.05, 0.05, 0.1, 1.0], np.float32)
# Right hand holding the marker upright, tip down: palm facing +y, fingers forward (+x),
# thumb up.
GRIP_ROT = np.column_stack([(0, 1, 0), (0, 0, 1), (1, 0, 0)]).astype(float)
# The marker's frame in the right palm frame (x = palm x, y = -palm z, z from tip to cap =
# palm y): its barrel lies along BARREL_AXIS of `haco_bench.sim.poses` (the power grasp
# of a 22 mm barrel; the spec's pen radius is that barrel's).
PEN_IN_PALM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclasses.dataclass(frozen=True, kw_only=True)
class Balloon:
    radius_m: float
    mass_kg: float
    buoyancy: float
    solref: tuple[float, float]
    friction: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Stand:
    radius_m: float
    height_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Pen:
    radius_m: float
    half_length_m: float
    mass_kg: float
    tip_radius_m: float
    tip_length_m: float
    tip_friction: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Ink:
    force_band_n: tuple[float, float]
    line_radius_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Template:
    eye_dx_m: float
    eye_dy_m: float
    eye_len_m: float
    mouth_radius_m: float
    mouth_dy_m: float
    mouth_span_deg: float
    coverage: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    pop_tip_force_n: float
    pop_squeeze_force_n: float
    pop_indent_m: float
    pen_slip_m: float
    pen_slip_deg: float
    drop_speed_mps: float
    balloon_off_m: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Randomization:
    balloon_x: tuple[float, float]
    balloon_y: tuple[float, float]
    radius_scale: tuple[float, float]
    mass_scale: tuple[float, float]
    friction: tuple[float, float]
    pen_slide_m: tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    press_depth_m: float
    speed_m_s: float
    brace_polar_deg: float
    brace_depth_m: float
    grip_squeeze: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class DrawBalloonSpec(TaskSpec):
    balloon: Balloon
    stand: Stand
    pen: Pen
    ink: Ink
    template: Template
    limits: Limits
    randomization: Randomization
    plan: Plan
    compliance: ComplianceSpec


# ------------------------------------------------------------------------ geometry
def template_strokes(t: Template, step_m: float = 0.001) -> list[np.ndarray]:
    """The smiley's strokes as (k, 2) polylines in tangent-plane coordinates (u, v) m,
    v toward the face's top, sampled every ``step_m``: left eye, right eye, mouth."""
    strokes = []
    n_eye = max(2, int(np.ceil(t.eye_len_m / step_m)) + 1)
    for sx in (-1.0, 1.0):
        v = np.linspace(t.eye_dy_m - t.eye_len_m / 2, t.eye_dy_m + t.eye_len_m / 2, n_eye)
        strokes.append(np.column_stack([np.full(n_eye, sx * t.eye_dx_m), v]))
    half = np.radians(t.mouth_span_deg) / 2
    n_mouth = max(2, int(np.ceil(2 * half * t.mouth_radius_m / step_m)) + 1)
    a = -np.pi / 2 + np.linspace(-half, half, n_mouth)
    strokes.append(
        np.column_stack([t.mouth_radius_m * np.cos(a), t.mouth_dy_m + t.mouth_radius_m * np.sin(a)])
    )
    return strokes


def plane_to_sphere(uv: np.ndarray, radius: float) -> np.ndarray:
    """Points (k, 3) on a sphere of ``radius`` about the origin, from tangent-plane
    coordinates (k, 2) at the top pole (+z): u along +x, v along +y; arc lengths from the
    pole are preserved along each direction (azimuthal equidistant map)."""
    uv = np.atleast_2d(uv)
    rho = np.linalg.norm(uv, axis=1)
    theta = rho / radius  # polar angle
    az = np.arctan2(uv[:, 1], uv[:, 0])
    s = np.sin(theta)
    return radius * np.column_stack([s * np.cos(az), s * np.sin(az), np.cos(theta)])


def coverage(template_pts: np.ndarray, ink_pts: np.ndarray, line_radius: float) -> float:
    """Share of template points (k, 3) within ``line_radius`` of some ink point (n, 3)."""
    if len(template_pts) == 0 or len(ink_pts) == 0:
        return 0.0
    d2 = ((template_pts[:, None, :] - ink_pts[None, :, :]) ** 2).sum(-1)
    return float(np.mean(d2.min(axis=1) <= line_radius**2))


class DrawBalloon(Task):
    name = "draw_balloon"
    spec_cls = DrawBalloonSpec
    failure_reasons = ("pop", "pen_slip", "drop")
    spec: DrawBalloonSpec

    # ------------------------------------------------------------------------- building
    def _rest_height(self, radius: float) -> float:
        """Balloon centre above the table when it rests on the stand's ring."""
        s = self.spec.stand
        return s.height_m + np.sqrt(max((radius + _RING_TUBE) ** 2 - s.radius_m**2, 0.0))

    def build(self, spec: mujoco.MjSpec) -> None:
        b, st, p = self.spec.balloon, self.spec.stand, self.spec.pen
        obj = dict(contype=C.CONTYPE["object"], conaffinity=C.CONAFFINITY["object"])
        cap = mujoco.mjtGeom.mjGEOM_CAPSULE
        stand = spec.worldbody.add_body(name="stand", pos=(0.16, 0.04, TABLE_Z))
        seg = st.radius_m * np.tan(np.pi / _RING_SEGMENTS)
        for k in range(_RING_SEGMENTS):
            a = 2 * np.pi * k / _RING_SEGMENTS
            stand.add_geom(
                name=f"stand_ring{k}", type=cap, size=(_RING_TUBE, seg, 0),
                pos=(st.radius_m * np.cos(a), st.radius_m * np.sin(a), st.height_m),
                quat=_tangent_capsule_quat(a), rgba=(0.3, 0.3, 0.35, 1), **obj,
            )  # fmt: skip
        stand.add_geom(
            name="stand_post", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=(0.006, st.height_m / 2, 0), pos=(0, 0, st.height_m / 2),
            rgba=(0.3, 0.3, 0.35, 1), contype=0, conaffinity=0,
        )  # fmt: skip
        z0 = TABLE_Z + self._rest_height(b.radius_m)
        balloon = spec.worldbody.add_body(name="balloon", pos=(0.16, 0.04, z0))
        balloon.add_freejoint(name="balloon_free")
        balloon.gravcomp = b.buoyancy
        balloon.mass = b.mass_kg
        balloon.inertia = (2 / 3 * b.mass_kg * b.radius_m**2,) * 3  # thin shell
        balloon.ipos, balloon.iquat = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        balloon.explicitinertial = True
        balloon.add_geom(
            name="balloon_skin", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=(b.radius_m, 0, 0),
            solref=b.solref, friction=(b.friction, 0.005, 0.0001), condim=3,
            rgba=(0.95, 0.35, 0.4, 1), mass=0.0, **obj,
        )  # fmt: skip

        pen = spec.worldbody.add_body(name="pen", pos=(0.16, -0.125, TABLE_Z + 0.3))
        pen.add_freejoint(name="pen_free")
        pen.add_geom(
            name="pen_barrel", type=cap, size=(p.radius_m, p.half_length_m - p.radius_m, 0),
            mass=p.mass_kg * 0.95, rgba=(0.15, 0.2, 0.7, 1), **obj,
        )  # fmt: skip
        pen.add_geom(
            name="pen_tip", type=cap, size=(p.tip_radius_m, p.tip_length_m / 2, 0),
            pos=(0, 0, -p.half_length_m - p.tip_length_m / 2 + p.tip_radius_m),
            mass=p.mass_kg * 0.05, friction=(p.tip_friction, 0.005, 0.0001),
            priority=1,  # its friction, not the max of the pair, rules the tip's contacts
            rgba=(0.05, 0.05, 0.1, 1), **obj,
        )  # fmt: skip
        pen.add_site(name="pen_tip_end", pos=(0, 0, -p.half_length_m - p.tip_length_m))

    def bind(self, model: mujoco.MjModel) -> None:
        self.balloon = model.body("balloon").id
        self.pen = model.body("pen").id
        self.skin = model.geom("balloon_skin").id
        self.tip = model.geom("pen_tip").id
        self.stand = model.body("stand").id
        self.pen_geoms = np.flatnonzero(model.geom_bodyid == self.pen)
        self.robot_geom = robot_geoms(model)
        self.right_palm = model.body("right_palm").id
        self.right_hand_geom = model.geom_contype == C.CONTYPE["right"]
        self.balloon_q = model.joint("balloon_free").qposadr[0]
        self.balloon_v = model.joint("balloon_free").dofadr[0]
        self.pen_q = model.joint("pen_free").qposadr[0]
        self.pen_v = model.joint("pen_free").dofadr[0]
        self.tip_site = model.site("pen_tip_end").id
        self.hand_q_right = np.array([model.joint(f"right_{j}").qposadr[0] for j in C.HAND_JOINTS])
        self._reset_state()

    def _reset_state(self) -> None:
        self.ink: list[np.ndarray] = []  # balloon-frame points on the skin
        self._grasp_rel: tuple[np.ndarray, np.ndarray] | None = None  # pen in palm frame
        self._template_pts: np.ndarray | None = None
        self._covered = 0.0
        self._contact_cache = None

    # ---------------------------------------------------------------------------- reset
    def reset(self, model, pristine, data, rng) -> None:
        r = self.spec.randomization
        scale = uniform(rng, r.radius_scale)
        radius = pristine.geom_size[self.skin, 0] * scale
        model.geom_size[self.skin, 0] = radius
        model.geom_rbound[self.skin] = radius
        model.geom_aabb[self.skin, 3:] = radius
        ms = uniform(rng, r.mass_scale)
        model.body_mass[self.balloon] = pristine.body_mass[self.balloon] * ms
        model.body_inertia[self.balloon] = 2 / 3 * model.body_mass[self.balloon] * radius**2
        mu = uniform(rng, r.friction)
        model.geom_friction[self.skin, 0] = pristine.geom_friction[self.skin, 0] * mu
        barrel = self.pen_geoms[0]
        model.geom_friction[barrel, 0] = pristine.geom_friction[barrel, 0] * mu
        stand = np.array([uniform(rng, r.balloon_x), uniform(rng, r.balloon_y), TABLE_Z])
        model.body_pos[self.stand] = stand
        data.qpos[self.balloon_q : self.balloon_q + 7] = np.r_[
            stand + [0, 0, self._rest_height(radius) + 1e-4], 1.0, 0, 0, 0
        ]
        # the marker starts in the right hand's grip, where the pads meet its barrel
        mujoco.mj_kinematics(model, data)
        palm_pos = data.xpos[self.right_palm]
        palm_rot = data.xmat[self.right_palm].reshape(3, 3)
        centre = BARREL_AXIS + [0.0, uniform(rng, r.pen_slide_m), 0.0]
        data.qpos[self.hand_q_right] = barrel_grip_q(BARREL_TOUCH)
        set_free_pose(data, self.pen_q, palm_pos + palm_rot @ centre, palm_rot @ PEN_IN_PALM)
        self._reset_state()
        t = self.spec.template
        self._template_pts = np.concatenate(
            [plane_to_sphere(s, radius) for s in template_strokes(t)]
        )

    # ------------------------------------------------------------------------- stepping
    def _contacts(self, model, data):
        """`_scan_contacts` once per physics state (after_step and evaluate share it)."""
        key = (data.time, data.ncon)
        if self._contact_cache is None or self._contact_cache[0] != key:
            self._contact_cache = (key, self._scan_contacts(model, data))
        return self._contact_cache[1]

    def _scan_contacts(self, model, data):
        """(tip normal force on the skin, tip indentation, hands' total normal force on
        the skin, deepest indentation of the skin, tip contact point world or None, the
        right hand touches the marker)."""
        tip_f = tip_pen = squeeze = deepest = 0.0
        tip_point = None
        n = data.ncon
        if n == 0:
            return tip_f, tip_pen, squeeze, deepest, tip_point, False
        g = data.contact.geom[:n]
        f6 = np.zeros(6)
        on_skin = np.flatnonzero((g[:, 0] == self.skin) | (g[:, 1] == self.skin))
        best = -1.0
        for cid in on_skin:
            other = g[cid, 1] if g[cid, 0] == self.skin else g[cid, 0]
            depth = max(-float(data.contact.dist[cid]), 0.0)
            deepest = max(deepest, depth)
            mujoco.mj_contactForce(model, data, int(cid), f6)
            if other == self.tip:
                tip_f += f6[0]
                if f6[0] > best:
                    best, tip_point = f6[0], data.contact.pos[cid].copy()
                    tip_pen = depth
            elif self.robot_geom[other]:
                squeeze += f6[0]
        body = model.geom_bodyid[g]
        pen_c = (body[:, 0] == self.pen) | (body[:, 1] == self.pen)
        hand = self.right_hand_geom[g[:, 0]] | self.right_hand_geom[g[:, 1]]
        return tip_f, tip_pen, squeeze, deepest, tip_point, bool(np.any(pen_c & hand))

    def _pen_in_palm(self, data) -> tuple[np.ndarray, np.ndarray]:
        rp = data.xmat[self.right_palm].reshape(3, 3)
        rel_pos = rp.T @ (data.xpos[self.pen] - data.xpos[self.right_palm])
        rel_rot = rp.T @ data.xmat[self.pen].reshape(3, 3)
        return rel_pos, rel_rot

    def after_step(self, model, data) -> None:
        tip_f, _, _, _, point, grasped = self._contacts(model, data)
        lo, hi = self.spec.ink.force_band_n
        if point is not None and lo <= tip_f <= hi:
            rb = data.xmat[self.balloon].reshape(3, 3)
            local = rb.T @ (point - data.xpos[self.balloon])
            radius = model.geom_size[self.skin, 0]
            local = radius * local / max(np.linalg.norm(local), 1e-9)
            if not self.ink or np.linalg.norm(local - self.ink[-1]) >= 0.0005:
                self.ink.append(local)
                self._covered = coverage(
                    self._template_pts, np.asarray(self.ink), self.spec.ink.line_radius_m
                )
        # the slip reference: the marker's pose in the palm at the first step it is held
        if self._grasp_rel is None and grasped:
            self._grasp_rel = self._pen_in_palm(data)

    def pen_slip(self, data) -> tuple[float, float]:
        """(translation m, tilt deg of its axis) of the marker in the right palm frame
        since the grasp reference was taken (0, 0 before); a roll about its own axis does
        not count (the barrel is round)."""
        if self._grasp_rel is None:
            return 0.0, 0.0
        pos, rot = self._pen_in_palm(data)
        cos = float(np.clip(self._grasp_rel[1][:, 2] @ rot[:, 2], -1.0, 1.0))
        return float(np.linalg.norm(pos - self._grasp_rel[0])), float(np.degrees(np.arccos(cos)))

    # ------------------------------------------------------------------------- judging
    def evaluate(self, model, data) -> TaskStatus:
        lim = self.spec.limits
        tip_f, tip_pen, squeeze, deepest, _, grasped = self._contacts(model, data)
        slip_m, slip_deg = self.pen_slip(data)
        off = float(np.linalg.norm(data.xpos[self.balloon, :2] - model.body_pos[self.stand, :2]))
        vz_b = data.qvel[self.balloon_v + 2]
        vz_p = data.qvel[self.pen_v + 2]
        failure = None
        if (
            tip_f > lim.pop_tip_force_n
            or squeeze > lim.pop_squeeze_force_n
            or deepest > lim.pop_indent_m
        ):
            failure = "pop"
        elif slip_m > lim.pen_slip_m or slip_deg > lim.pen_slip_deg:
            failure = "pen_slip"
        elif (
            min(vz_b, vz_p) < -lim.drop_speed_mps
            or off > lim.balloon_off_m
            or data.xpos[self.pen, 2] < TABLE_Z
        ):
            failure = "drop"
        target = self.spec.template.coverage
        held = self._grasp_rel is not None
        success = self._covered >= target and held
        progress = 0.1 * float(held) + 0.9 * min(self._covered / target, 1.0)
        terms = {
            "coverage": self._covered, "ink_points": float(len(self.ink)),
            "tip_force_n": tip_f, "tip_indent_m": tip_pen, "squeeze_force_n": squeeze,
            "indent_m": deepest, "pen_slip_m": slip_m, "pen_slip_deg": slip_deg,
            "balloon_off_m": off, "pen_grasped": float(grasped),
        }  # fmt: skip
        return TaskStatus(success, failure, float(progress), terms)

    # --------------------------------------------------------------------------- render
    def decorate(self, model, data, scene: mujoco.MjvScene) -> None:
        """Draw the ink strokes on the balloon (small dark discs at the ink points)."""
        if not self.ink:
            return
        rb = data.xmat[self.balloon].reshape(3, 3)
        c = data.xpos[self.balloon]
        mat = np.eye(3).ravel()
        size = np.array([0.0015, 0.0, 0.0])
        for p in self.ink[:: max(1, len(self.ink) // 300)]:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, size,
                c + rb @ (p * 1.005), mat, _INK_RGBA,
            )  # fmt: skip
            scene.ngeom += 1

    # ---------------------------------------------------------------------- start pose
    def initial_ee(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [
            (np.array([0.12, 0.26, TABLE_Z + 0.25]), BRACE_ROT),
            (np.array([0.14, -0.12, TABLE_Z + 0.30]), GRIP_ROT),
        ]

    def initial_hand_q(self) -> np.ndarray:
        """Servo targets at the start: left hand open; right hand squeezing the marker
        (`reset` puts its joints at BARREL_TOUCH, where the digits touch the barrel)."""
        return np.r_[np.zeros(C.N_HAND), barrel_grip_q(BARREL_TOUCH + self.spec.plan.grip_squeeze)]

    def privileged_state(self, model, data) -> dict[str, np.ndarray]:
        return {
            "balloon_pos": data.xpos[self.balloon].copy(),
            "balloon_xmat": data.xmat[self.balloon].reshape(3, 3).copy(),
            "balloon_radius": np.array(model.geom_size[self.skin, 0]),
            "pen_pos": data.xpos[self.pen].copy(),
            "pen_xmat": data.xmat[self.pen].reshape(3, 3).copy(),
            "pen_tip": data.site_xpos[self.tip_site].copy(),
            "coverage": np.array(self._covered),
        }


def _tangent_capsule_quat(a: float) -> tuple[float, float, float, float]:
    """A capsule (axis local z) lying horizontal along a ring's tangent at azimuth a:
    local z turned onto y (a -90° roll), then a yaw by a."""
    q = np.zeros(4)
    yaw = np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])
    roll = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    mujoco.mju_mulQuat(q, yaw, roll)
    return tuple(float(v) for v in q)
