"""HACo/DrawBalloon-v0: hold a balloon on its stand, draw a smiley face on it with a marker.

## Description
The left fingertips hold a balloon on its ring stand while the right hand draws a smiley
face on the balloon's top with a marker, pressing hard enough to lay ink and not so hard
as to pop it. MuJoCo's flex has no inflation pressure, so the balloon is a light rigid
sphere (latex plus the air inside, most of its weight carried by buoyancy through
``gravcomp``) whose skin is a soft contact: the penetration of a contact is the skin's
indentation, and its force grows about linearly with it (0.164 N/mm with the spec's
``solref``, the membrane's 2π T0 / ln(R/a) = 0.166 N/mm under the felt tip, T0 = Δp R / 2;
the soft constraint's stiffness scales with the contact's effective mass, which for a
light sphere is its own mass whatever touches it, so one calibration holds for the
marker tip and the fingers alike). It rests on a ring stand and the left
fingertips hold it there. The marker is a free body (a jumbo barrel + a felt tip) held
in the right hand's power grasp. Every control step, where the tip touches the skin with
a normal force inside the spec's ink band, the contact point is recorded in the
balloon's body frame: those are the strokes, drawn into the render and scored against a
smiley template (two eye strokes and a mouth arc on the top of the balloon).

## Success and Failure
The drawing is scored as a shape, wherever it sits within one line width (``2 ×
line_radius_m``) of its intended place: for each such shift of the template in the top's
tangent plane, ``coverage`` is the share of template points with ink within the line
radius and ``precision`` the share of ink points within one line width of the template
(ink off the template counts against it). Success: some shift with both at least their
targets (``[template]``) while the marker is held (the right hand's contacts could carry
its weight by friction), for ``success_hold_s``. Progress: min(1, the best shift's
min(coverage / target, precision / target)): 0 until the tip lays ink. Failures come from
the physics (docs/physical-limits.md): ``pop`` (a contact's normal force on
the skin over the rupture force of its rim, 2π a (T_rup − T0)), ``over_deform`` (a
contact's indentation past the depth at which the skin at its rim reaches the latex's
break stretch), ``pen_slip`` (the marker moved in the grasp: its pose in the right palm
frame drifted past a limit since it was first held, the grip still carrying it), ``drop``
(marker or balloon falling, the marker out of a hand that no longer carries it or below
the table top, or the balloon's centre outside its stand's ring).
Success and failure terminate the episode; ``max_episode_steps`` truncates it. The task's
measures (coverage, precision, ink points, tip force and indentation, the worst contact's
share of its pop force and of its indentation limit, pen slip, …) are in ``info`` under
``task/``.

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
import math

import mujoco
import numba
import numpy as np
import numpy.typing as npt

from haco_bench.sim import constants as C
from haco_bench.sim.contacts import all_normal_forces
from haco_bench.sim.poses import BARREL_AXIS, BARREL_TOUCH, BRACE_ROT, barrel_grip_q
from haco_bench.sim.robot import TABLE_Z
from haco_bench.tasks.base import Task, TaskStatus, norm3, robot_geoms, set_free_pose, uniform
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
    pressure_pa: float  # inflation overpressure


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
    precision: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Limits:
    rupture_tension_n_per_m: float  # the skin's membrane tension at the latex's break
    rim_slope: float  # the dimple's slope at a contact's rim where the skin reaches break stretch
    pen_slip_m: float
    pen_slip_deg: float
    drop_speed_mps: float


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
    press_force_n: float
    speed_m_s: float
    brace_polar_deg: float
    brace_force_n: float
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


def sphere_to_plane(points: np.ndarray, radius: float) -> np.ndarray:
    """Tangent-plane coordinates (k, 2) at the top pole of points (k, 3) on a sphere of
    ``radius`` about the origin: the inverse of `plane_to_sphere`."""
    p = np.atleast_2d(points)
    theta = np.arccos(np.clip(p[:, 2] / radius, -1.0, 1.0))
    az = np.arctan2(p[:, 1], p[:, 0])
    return radius * theta[:, None] * np.column_stack([np.cos(az), np.sin(az)])


def point_to_plane(point: np.ndarray, radius: float) -> tuple[float, float]:
    """`sphere_to_plane` of one point (3,), on plain floats (the same numbers)."""
    x, y, z = point.tolist()
    rt = radius * math.acos(min(max(z / radius, -1.0), 1.0))
    az = math.atan2(y, x)
    return rt * math.cos(az), rt * math.sin(az)


# --------------------------------------------------------------------- the skin's physics
def skin_tension_n_per_m(b: Balloon, radius: float) -> float:
    """T0 = Δp R / 2: the inflated membrane's tension (Laplace, thin sphere)."""
    return b.pressure_pa * radius / 2


def pop_force_n(rim_m: npt.ArrayLike, radius: float, b: Balloon, lim: Limits) -> np.ndarray:
    """F_pop = 2π a (T_rup − T0): a contact's normal force that raises the tension at its
    rim (radius ``rim_m``) by F / (2π a) to the rupture tension (0 for a skin inflated to
    it already)."""
    t_free = max(lim.rupture_tension_n_per_m - skin_tension_n_per_m(b, radius), 0.0)
    return 2 * np.pi * np.asarray(rim_m) * t_free


def over_deform_depth_m(rim_m: npt.ArrayLike, radius: float, lim: Limits) -> np.ndarray:
    """δ_max = s a ln(R/a): the indentation at which the dimple w(r) = δ ln(R/r) / ln(R/a)
    reaches the slope s (``lim.rim_slope``) at its rim, where the skin there reaches the
    latex's break stretch."""
    a = np.asarray(rim_m)
    return lim.rim_slope * a * np.log(radius / a)


def skin_stiffness_n_per_m(rim_m: float, radius: float, b: Balloon) -> float:
    """k = 2π T0 / ln(R/a): a point load's force per indentation on the membrane."""
    return 2 * np.pi * skin_tension_n_per_m(b, radius) / np.log(radius / rim_m)


def contact_radius_m(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) the rim radius a geom's contact makes on the skin: a sphere's, capsule's or
    cylinder's radius, a box's smallest half-size."""
    size = model.geom_size
    box = model.geom_type == mujoco.mjtGeom.mjGEOM_BOX
    return np.where(box, size.min(axis=1), size[:, 0])


class DrawingScore:
    """Coverage and precision of ink against a template in the tangent plane, for every
    shift of the template within one line width (a 1 mm grid, nearest first), kept up
    incrementally as ink is laid: a template point is covered by ink within the line
    radius, an ink point is on the template within one line width."""

    def __init__(self, template_uv: np.ndarray, line_radius_m: float, step_m: float = 0.001):
        w = 2 * line_radius_m
        g = np.arange(-w, w + step_m / 2, step_m)
        shifts = np.array([(x, y) for x in g for y in g if x * x + y * y <= w * w + 1e-12])
        self.shifts = shifts[np.argsort(np.linalg.norm(shifts, axis=1), kind="stable")]  # (S, 2)
        self.template = np.asarray(template_uv)  # (t, 2)
        shifted = self.shifts[:, None, :] + self.template[None]  # (S, t, 2)
        self._x, self._y = shifted[..., 0].copy(), shifted[..., 1].copy()  # (S, t) each
        self.r_cover2, self.r_on2 = line_radius_m**2, w**2
        self.covered = np.zeros(self._x.shape, bool)
        self.n_covered = np.zeros(len(self.shifts))  # per shift: template points covered
        self.on = np.zeros(len(self.shifts))
        self.n = 0

    def add(self, uv) -> None:
        """Score one more ink point (u, v) m."""
        _score_point(
            self._x, self._y, float(uv[0]), float(uv[1]), self.r_cover2, self.r_on2,
            self.covered, self.n_covered, self.on,
        )  # fmt: skip
        self.n += 1

    def best(self, coverage: float, precision: float) -> tuple[float, float, float]:
        """(coverage, precision, score) at the shift whose min(coverage / target, precision
        / target) is highest; score is that min, capped at 1."""
        if self.n == 0:
            return 0.0, 0.0, 0.0
        cov = self.n_covered / self._x.shape[1]
        prec = self.on / self.n
        score = np.minimum(cov / coverage, prec / precision)
        k = int(np.argmax(score))
        return float(cov[k]), float(prec[k]), float(min(score[k], 1.0))


@numba.njit(cache=True, nogil=True)
def _score_point(x, y, u, v, r_cover2, r_on2, covered, n_covered, on):
    """One ink point (u, v) against every shifted template point (x, y) (S, t): mark the
    template points it covers (within the line radius) and count it as on the template
    for each shift with a template point within one line width."""
    for s in range(x.shape[0]):
        near = False
        for t in range(x.shape[1]):
            d2 = (x[s, t] - u) ** 2 + (y[s, t] - v) ** 2
            if d2 <= r_cover2 and not covered[s, t]:
                covered[s, t] = True
                n_covered[s] += 1.0
            near = near or d2 <= r_on2
        if near:
            on[s] += 1.0


class DrawBalloon(Task):
    name = "draw_balloon"
    spec_cls = DrawBalloonSpec
    failure_reasons = ("pop", "over_deform", "pen_slip", "drop")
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
        self.stand_geom = model.geom_bodyid == self.stand
        self.pen_geom = model.geom_bodyid == self.pen
        self.rim = contact_radius_m(model)  # (ngeom,) m
        self.pen_weight_n = float(model.body_mass[self.pen] * -model.opt.gravity[2])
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
        self._score: DrawingScore | None = None
        self._best = (0.0, 0.0, 0.0)  # coverage, precision, score at the best shift
        self._f_pop = self._d_max = None  # (ngeom,) per-geom contact limits on this skin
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
        self._score = DrawingScore(
            np.concatenate(template_strokes(self.spec.template)), self.spec.ink.line_radius_m
        )
        rim = np.maximum(self.rim, 1e-4)
        self._f_pop = np.maximum(
            pop_force_n(rim, radius, self.spec.balloon, self.spec.limits), 1e-9
        )
        self._d_max = over_deform_depth_m(np.minimum(rim, radius / 2), radius, self.spec.limits)

    # ------------------------------------------------------------------------- stepping
    def _contacts(self, model, data):
        """`_scan_contacts` once per physics state (after_step and evaluate share it)."""
        key = (data.time, data.ncon)
        if self._contact_cache is None or self._contact_cache[0] != key:
            self._contact_cache = (key, self._scan_contacts(model, data))
        return self._contact_cache[1]

    def _scan_contacts(self, model, data) -> dict:
        """The skin's contacts (the stand's ring aside) and the right hand's grip on the
        marker: tip normal force N and indentation m, the tip's contact point (world) or
        None, the worst contact's normal force / its `pop_force_n` and indentation / its
        `over_deform_depth_m`, whether the right hand touches the marker and whether its
        contacts could carry the marker's weight by friction (Σ μ F_n ≥ m g)."""
        n = data.ncon
        if n == 0:
            return dict(
                tip_f=0.0, tip_pen=0.0, point=None, pop=0.0, deform=0.0, touch=False, held=False
            )
        con = data.contact
        tip_f, tip_pen, tip_c, pop, deform, grips, carry = _scan(
            n, con.geom, con.dist, con.friction, all_normal_forces(model, data), self.skin,
            self.tip, self.stand_geom, self.pen_geom, self.right_hand_geom, self._f_pop,
            self._d_max,
        )  # fmt: skip
        return dict(
            tip_f=tip_f, tip_pen=tip_pen, point=con.pos[tip_c].copy() if tip_c >= 0 else None,
            pop=pop, deform=deform, touch=grips > 0,
            held=grips > 0 and carry >= self.pen_weight_n,  # (no grip carries nothing)
        )  # fmt: skip

    def _pen_in_palm(self, data) -> tuple[np.ndarray, np.ndarray]:
        rp = data.xmat[self.right_palm].reshape(3, 3)
        rel_pos = rp.T @ (data.xpos[self.pen] - data.xpos[self.right_palm])
        rel_rot = rp.T @ data.xmat[self.pen].reshape(3, 3)
        return rel_pos, rel_rot

    def after_step(self, model, data) -> None:
        c = self._contacts(model, data)
        lo, hi = self.spec.ink.force_band_n
        if c["point"] is not None and lo <= c["tip_f"] <= hi:
            rb = data.xmat[self.balloon].reshape(3, 3)
            self.add_ink(rb.T @ (c["point"] - data.xpos[self.balloon]), model)
        # the slip reference: the marker's pose in the palm at the first step it is held
        if self._grasp_rel is None and c["held"]:
            self._grasp_rel = self._pen_in_palm(data)

    def add_ink(self, local: np.ndarray, model: mujoco.MjModel) -> None:
        """Lay ink at a balloon-frame point (projected onto the skin), scored at once; a
        point within 0.5 mm of the last one adds nothing (the tip resting in place)."""
        radius = float(model.geom_size[self.skin, 0])
        local = radius * np.asarray(local, float) / max(norm3(local), 1e-9)
        if self.ink and norm3(local - self.ink[-1]) < 0.0005:
            return
        self.ink.append(local)
        self._score.add(point_to_plane(local, radius))
        t = self.spec.template
        self._best = self._score.best(t.coverage, t.precision)

    def pen_slip(self, data) -> tuple[float, float]:
        """(translation m, tilt deg of its axis) of the marker in the right palm frame
        since the grasp reference was taken (0, 0 before); a roll about its own axis does
        not count (the barrel is round)."""
        if self._grasp_rel is None:
            return 0.0, 0.0
        pos, rot = self._pen_in_palm(data)
        cos = min(max(float(self._grasp_rel[1][:, 2] @ rot[:, 2]), -1.0), 1.0)
        moved = pos - self._grasp_rel[0]
        return math.sqrt(float(moved @ moved)), math.degrees(math.acos(cos))

    # ------------------------------------------------------------------------- judging
    def evaluate(self, model, data) -> TaskStatus:
        lim = self.spec.limits
        c = self._contacts(model, data)
        slip_m, slip_deg = self.pen_slip(data)
        dx, dy = (data.xpos[self.balloon, :2] - model.body_pos[self.stand, :2]).tolist()
        off = math.sqrt(dx * dx + dy * dy)  # np.linalg.norm's numbers
        vz_b = data.qvel[self.balloon_v + 2]
        vz_p = data.qvel[self.pen_v + 2]
        failure = None
        if c["pop"] > 1.0:
            failure = "pop"
        elif c["deform"] > 1.0:
            failure = "over_deform"
        elif slip_m > lim.pen_slip_m or slip_deg > lim.pen_slip_deg:
            # slid in a grip that still carries it, or out of a hand that no longer does
            failure = "pen_slip" if c["held"] else "drop"
        elif (
            min(vz_b, vz_p) < -lim.drop_speed_mps
            or off > self.spec.stand.radius_m  # its centre outside the ring: it rolls off
            or data.xpos[self.pen, 2] < TABLE_Z
        ):
            failure = "drop"
        cov, prec, score = self._best
        success = score >= 1.0 and c["held"]
        terms = {
            "coverage": cov, "precision": prec, "ink_points": float(len(self.ink)),
            "tip_force_n": c["tip_f"], "tip_indent_m": c["tip_pen"],
            "pop_ratio": c["pop"], "deform_ratio": c["deform"],
            "pen_slip_m": slip_m, "pen_slip_deg": slip_deg, "balloon_off_m": off,
            "pen_grasped": float(c["touch"]), "pen_held": float(c["held"]),
        }  # fmt: skip
        return TaskStatus(success, failure, score, terms)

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
            "coverage": np.array(self._best[0]),
        }


@numba.njit(cache=True, nogil=True)
def _scan(n, geom, dist, friction, fn, skin, tip, stand_geom, pen_geom, hand_geom, f_pop, d_max):
    """One pass over the contacts for `DrawBalloon._scan_contacts`: (tip force N, the
    indentation m of the tip's strongest skin contact and that contact's id or -1, the
    largest force / pop force and indentation / limit over skin contacts, the number of
    hand-marker contacts and Σ μ F_n over them)."""
    tip_f = tip_pen = pop = deform = carry = 0.0
    tip_c, grips, tip_best = -1, 0, -1.0
    for c in range(n):
        g1, g2 = geom[c, 0], geom[c, 1]
        if g1 == skin or g2 == skin:
            other = g2 if g1 == skin else g1
            if stand_geom[other]:
                continue
            depth = max(-dist[c], 0.0)
            pop = max(pop, fn[c] / f_pop[other])
            deform = max(deform, depth / d_max[other])
            if other == tip:
                tip_f += fn[c]
                if fn[c] > tip_best:
                    tip_best, tip_c, tip_pen = fn[c], c, depth
        elif (pen_geom[g1] and hand_geom[g2]) or (pen_geom[g2] and hand_geom[g1]):
            grips += 1
            carry += friction[c, 0] * fn[c]
    return tip_f, tip_pen, tip_c, pop, deform, grips, carry


def _tangent_capsule_quat(a: float) -> tuple[float, float, float, float]:
    """A capsule (axis local z) lying horizontal along a ring's tangent at azimuth a:
    local z turned onto y (a -90° roll), then a yaw by a."""
    q = np.zeros(4)
    yaw = np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])
    roll = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    mujoco.mju_mulQuat(q, yaw, roll)
    return tuple(float(v) for v in q)
