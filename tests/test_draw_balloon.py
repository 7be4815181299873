"""DrawBalloon: the skin's limits from the membrane's physics and its force–indentation
calibration, ink only inside the force band, the drawing's score (coverage and precision
up to a line-width shift) and the surface map on known shapes, every failure from a
physical action, progress only from ink, and the regulated expert against the force-blind
operator on one draw of the retargeting error."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.envs.base import HACoEnv
from haco_bench.expert import hold_action
from haco_bench.expert.operator import OperatorError
from haco_bench.tasks.draw_balloon import (
    DrawingScore,
    over_deform_depth_m,
    plane_to_sphere,
    point_to_plane,
    pop_force_n,
    skin_stiffness_n_per_m,
    skin_tension_n_per_m,
    sphere_to_plane,
    template_strokes,
)
from tests.stepping import episode, run

TASK = "draw_balloon"  # the `env` fixture (tests/conftest.py) makes this task's env


def gripping(env) -> np.ndarray:
    """Hold both arms where they are, right hand still squeezing the marker."""
    a = hold_action(env)
    a[40:62] = env.task.initial_hand_q()[22:]
    return a


# ----------------------------------------------------------------------- geometry
def test_plane_to_sphere_keeps_arc_length_from_the_pole():
    r = 0.06
    uv = np.array([[0.0, 0.0], [0.01, 0.0], [0.0, -0.03], [0.02, 0.02]])
    p = plane_to_sphere(uv, r)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), r)
    arc = r * np.arccos(np.clip(p[:, 2] / r, -1, 1))  # great-circle distance from the pole
    np.testing.assert_allclose(arc, np.linalg.norm(uv, axis=1), atol=1e-12)
    # direction: u along +x, v along +y
    assert p[1, 0] > 0 and abs(p[1, 1]) < 1e-12 and p[2, 1] < 0


def test_point_to_plane_is_sphere_to_plane_bit_for_bit():
    rng = np.random.default_rng(0)
    pts = rng.standard_normal((20000, 3))
    pts *= 0.06 / np.linalg.norm(pts, axis=1, keepdims=True)
    pts[:10, :2], pts[10:20, 2] = 0.0, 0.0  # the poles and the equator
    ref = sphere_to_plane(pts, 0.06)
    got = np.array([point_to_plane(p, 0.06) for p in pts])
    assert got.tobytes() == ref.tobytes()


def test_sphere_to_plane_inverts_plane_to_sphere():
    uv = np.array([[0.0, 0.001], [0.01, 0.0], [0.0, -0.03], [0.02, 0.02], [-0.015, 0.004]])
    np.testing.assert_allclose(sphere_to_plane(plane_to_sphere(uv, 0.06), 0.06), uv, atol=1e-12)


def _raster(lo, hi, pitch_m: float, step_m: float = 0.0005) -> np.ndarray:
    """(k, 2) a back-and-forth scribble over the box lo..hi, rows ``pitch_m`` apart."""
    rows = []
    for i, v in enumerate(np.arange(lo[1], hi[1] + 1e-9, pitch_m)):
        u = np.arange(lo[0], hi[0] + 1e-9, step_m)
        rows.append(np.column_stack([u[:: (-1) ** i], np.full(len(u), v)]))
    return np.concatenate(rows)


def score_of(t, ink_uv: np.ndarray) -> tuple[float, float, float]:
    s = DrawingScore(np.concatenate(template_strokes(t)), 0.003)
    for p in ink_uv:
        s.add(p)
    return s.best(t.coverage, t.precision)


def test_score_needs_coverage_and_precision_up_to_a_line_width_shift(env):
    t = env.task.spec.template
    tpl = np.concatenate(template_strokes(t, step_m=0.0005))
    assert score_of(t, tpl) == (1.0, 1.0, 1.0)
    # the whole face shifted by 4 mm (2 sigma of the operator's lateral error): still it
    assert score_of(t, tpl + [0.004, 0.0]) == (1.0, 1.0, 1.0)
    # shifted 12 mm, two line widths: not the face where it belongs
    assert score_of(t, tpl + [0.0, 0.012])[2] < 0.5
    # the eyes only: full precision, the eyes' share of coverage
    eyes = np.concatenate(template_strokes(t, step_m=0.0005)[:2])
    cov, prec, _ = score_of(t, eyes)
    assert prec == 1.0 and cov < 0.5
    # a scribble over the template's box covers it, but most of its ink is off it
    lo, hi = tpl.min(axis=0) - 0.002, tpl.max(axis=0) + 0.002
    cov, prec, score = score_of(t, _raster(lo, hi, 0.004))
    assert cov >= t.coverage and prec < t.precision and score < 1.0


def test_limits_from_the_membrane(env):
    """The spec's limits are their derivations from the latex figures (ASTM D3578: 18 MPa,
    650 % elongation; 0.10 mm wall; working stretch 4); F_pop = 2π a (T_rup − T0) with
    T0 = p R / 2, and the depth at which the rim reaches the break stretch agrees with
    F_pop at the tip's stiffness (one membrane, two criteria)."""
    b, lim = env.task.spec.balloon, env.task.spec.limits
    assert lim.rupture_tension_n_per_m == pytest.approx(18e6 * 1.0e-4 / 7.5)
    assert lim.rim_slope == pytest.approx(np.sqrt((7.5 / 4.0) ** 2 - 1.0), abs=1e-3)
    assert skin_tension_n_per_m(b, 0.06) == pytest.approx(90.0)
    assert pop_force_n(0.002, 0.06, b, lim) == pytest.approx(1.885, abs=0.005)
    assert over_deform_depth_m(0.002, 0.06, lim) == pytest.approx(0.0108, abs=2e-4)
    k = skin_stiffness_n_per_m(0.002, 0.06, b)
    assert k == pytest.approx(166.0, abs=1.0)
    ratio = k * over_deform_depth_m(0.002, 0.06, lim) / pop_force_n(0.002, 0.06, b, lim)
    assert 0.9 < ratio < 1.1
    # a fingertip pad spreads the load: a higher pop force and a deeper limit
    assert pop_force_n(0.008, 0.06, b, lim) > 3 * pop_force_n(0.002, 0.06, b, lim)
    assert over_deform_depth_m(0.008, 0.06, lim) > 2 * over_deform_depth_m(0.002, 0.06, lim)


def test_barrel_touch_constants_match_the_geometry(env):
    """BARREL_TOUCH is where each digit first touches the marker's barrel placed at
    BARREL_AXIS (the marker is the barrel grip's barrel)."""
    from haco_bench.sim.poses import (
        BARREL_AXIS,
        BARREL_RADIUS,
        BARREL_TOUCH,
        touch_closures,
        wrap_hand_q,
    )
    from haco_bench.tasks.draw_balloon import PEN_IN_PALM

    t, m, d = env.task, env.model, env.data
    env.reset(seed=0)
    rot = d.xmat[t.right_palm].reshape(3, 3)
    quat = np.zeros(4)  # the barrel's axis along the palm's y (as reset places it)
    mujoco.mju_mat2Quat(quat, (rot @ PEN_IN_PALM).ravel())
    d.qpos[t.pen_q : t.pen_q + 7] = np.r_[d.xpos[t.right_palm] + rot @ BARREL_AXIS, quat]
    assert m.geom_size[m.geom("pen_barrel").id, 0] == pytest.approx(BARREL_RADIUS)
    c = touch_closures(m, d, "right", m.geom("pen_barrel").id, wrap_hand_q)
    np.testing.assert_allclose(c, BARREL_TOUCH, atol=2e-3)


# -------------------------------------------------------------------------- skin
def press_tip(env, force_n: float, steps: int = 30, slide_after: int | None = None) -> dict:
    """Stand the marker on the balloon's top and push it straight down with force_n (an
    external force; negative lifts), the right hand open and out of the way; a guide
    (set every physics step) keeps the marker upright over the pole, or, from control
    step ``slide_after`` on, slides it along +x at 2 cm/s."""
    t, d = env.task, env.data
    top = d.xpos[t.balloon] + [0.0, 0.0, env.model.geom_size[t.skin, 0]]
    a = hold_action(env)
    a[40:62] = 0.0  # open the right hand: the marker is free
    a[9:12] += [0.0, -0.15, 0.08]  # and the hand out of the way
    xy = top[:2].copy()
    d.qpos[t.pen_q : t.pen_q + 7] = np.r_[top + [0, 0, 0.07 + 0.001], 1.0, 0, 0, 0]
    d.qvel[t.pen_v : t.pen_v + 6] = 0.0
    mujoco.mj_forward(env.model, d)
    t0 = d.time

    def guide(m, dd):
        if slide_after is not None and dd.time > t0 + slide_after * env.dt:
            xy[0] += 0.02 * m.opt.timestep
        dd.qpos[t.pen_q : t.pen_q + 2] = xy
        dd.qpos[t.pen_q + 3 : t.pen_q + 7] = [1.0, 0, 0, 0]
        dd.qvel[t.pen_v : t.pen_v + 2] = 0.0
        dd.qvel[t.pen_v + 3 : t.pen_v + 6] = 0.0
        dd.xfrc_applied[t.pen] = [0, 0, -force_n, 0, 0, 0]

    mujoco.set_mjcb_control(guide)
    try:
        return run(env, a, steps)
    finally:
        mujoco.set_mjcb_control(None)
        d.xfrc_applied[:] = 0.0


def test_skin_indentation_grows_with_force_and_sharp_load_pops(env):
    """The skin's stiffness under the tip is the membrane's 2π T0 / ln(R/a); a push over
    the tip's pop force pops it."""
    t = env.task
    light = press_tip(env, 0.3)
    assert light["failure"] is None
    f_light, d_light = light["task/tip_force_n"], light["task/tip_indent_m"]
    env.reset(seed=0)
    firm = press_tip(env, 1.2)
    assert firm["failure"] is None
    f_firm, d_firm = firm["task/tip_force_n"], firm["task/tip_indent_m"]
    stiffness = (f_firm - f_light) / (d_firm - d_light)  # N/m
    radius = env.model.geom_size[t.skin, 0]
    k = skin_stiffness_n_per_m(t.rim[t.tip], radius, t.spec.balloon)
    assert stiffness == pytest.approx(k, rel=0.15)
    assert firm["task/pop_ratio"] < 1.0 and firm["task/deform_ratio"] < 1.0
    env.reset(seed=0)
    hard = press_tip(env, 3.0)
    assert hard["failure"] == "pop"
    assert hard["task/tip_force_n"] > pop_force_n(
        t.rim[t.tip], radius, t.spec.balloon, t.spec.limits
    )


def test_ink_only_inside_the_force_band(env):
    t = env.task
    lo, hi = t.spec.ink.force_band_n
    # an upward 0.09 N leaves 0.03 N of the marker's 0.12 N weight on the skin: a touch;
    # settle 8 steps, then slide 1 cm along the skin
    settled = press_tip(env, -0.09, steps=8)["task/ink_points"]  # the landing may ink once
    env.reset(seed=0)
    light = press_tip(env, -0.09, steps=20, slide_after=8)
    assert 0.0 < light["task/tip_force_n"] < lo
    assert light["task/ink_points"] == settled
    env.reset(seed=0)
    good = press_tip(env, 0.5, steps=20, slide_after=8)
    assert lo <= good["task/tip_force_n"] <= hi
    assert good["task/ink_points"] >= 8


# ------------------------------------------------------------------------ failures
def test_marker_falls_when_the_hand_opens(env):
    held = run(env, gripping(env), 3)
    assert held["task/pen_held"] == 1.0  # the grip's friction carries the marker's weight
    a = hold_action(env)
    a[40:62] = 0.0
    info = run(env, a, 40)
    assert info["failure"] == "drop"
    assert info["task/pen_held"] == 0.0


def test_marker_slips_in_the_grasp_when_pushed_hard(env):
    """A 6 N push up the marker's axis (its tip jammed against something hard) slides it
    through the fingers."""
    t, d = env.task, env.data

    def push():
        axis = d.xmat[t.pen].reshape(3, 3)[:, 2]
        d.xfrc_applied[t.pen, :3] = 6.0 * axis

    gentle = run(env, gripping(env), 10)
    assert gentle["failure"] is None and gentle["task/pen_slip_m"] < 0.005
    info = run(env, gripping(env), 40, push)
    assert info["failure"] == "pen_slip"


def test_balloon_pushed_off_its_stand_drops(env):
    t, d = env.task, env.data

    def shove():
        d.xfrc_applied[t.balloon, :3] = [0.0, -0.2, 0.0]

    info = run(env, gripping(env), 60, shove)
    assert info["failure"] == "drop"


def test_fingers_pressed_deep_into_the_skin_over_deform_it(env):
    from haco_bench.expert.plans.draw_balloon import balloon_brace

    info = {}
    for action in balloon_brace(env, depth_m=0.1):  # the fingertips 10 cm down
        _, _, terminated, _, info = env.step(action)
        if terminated:
            break
    else:
        info = run(env, action, 20)
    assert info["failure"] == "over_deform"
    assert info["task/deform_ratio"] > 1.0


def test_a_scribble_over_the_template_does_not_succeed(env):
    """Ink laid through the task's own ink API: a raster scribble covering the template
    fails on precision; the face itself, 3 mm off, succeeds (the marker held)."""
    t = env.task
    radius = env.model.geom_size[t.skin, 0]
    tpl = np.concatenate(template_strokes(t.spec.template, step_m=0.0005))
    lo, hi = tpl.min(axis=0) - 0.002, tpl.max(axis=0) + 0.002
    for p in plane_to_sphere(_raster(lo, hi, 0.004), radius):
        t.add_ink(p, env.model)
    info = run(env, gripping(env), 10)
    assert info["task/coverage"] >= t.spec.template.coverage
    assert info["task/precision"] < t.spec.template.precision
    assert not info["success"] and info["failure"] is None
    env.reset(seed=0)
    for p in plane_to_sphere(tpl + [0.0, 0.003], radius):
        t.add_ink(p, env.model)
    assert run(env, gripping(env), 10)["success"]


def test_progress_starts_at_zero_and_needs_ink(env):
    _, info = env.reset(seed=0)
    assert info["progress"] == 0.0
    info = run(env, gripping(env), 10)  # holding still, the marker in hand: no ink
    assert info["task/pen_held"] == 1.0 and info["progress"] == 0.0
    env.reset(seed=0)
    info = press_tip(env, 0.5, steps=20, slide_after=8)  # the tip drawing 1 cm
    assert info["task/ink_points"] > 0 and 0.0 < info["progress"] < 1.0


# ------------------------------------------------------------------------- episode
def test_expert_at_the_p95_depth_error_succeeds_with_less_force_than_nominal():
    """One draw (seed 500003, the p95 depth error 9.9 mm): the regulated expert draws the
    face; the force-blind operator's peak tip force exceeds the expert's."""
    from haco_bench.policies import CompliantExpert, NominalExpert

    error = OperatorError(depth_m=0.0099)
    results = {}
    for name, cls in (("expert", CompliantExpert), ("nominal", NominalExpert)):
        env = HACoEnv(task="draw_balloon", cameras=())
        tip_force = lambda info: info["task/tip_force_n"]  # noqa: E731
        results[name] = episode(env, cls(env, error=error), seed=500003, measure=tip_force)
        env.close()
    expert, peak_expert = results["expert"]
    assert expert["success"], expert
    assert results["nominal"][1] > peak_expert


def test_reset_randomises_and_clears_ink(env):
    t = env.task
    press_tip(env, 0.5, steps=10)
    assert t.ink
    r0 = env.model.geom_size[t.skin, 0]
    stand0 = env.model.body_pos[t.stand].copy()
    env.reset(seed=1)
    assert not t.ink and t._best == (0.0, 0.0, 0.0)
    assert env.model.geom_size[t.skin, 0] != r0
    assert not np.allclose(env.model.body_pos[t.stand], stand0)
    # the balloon rests on its stand, the marker is held
    info = run(env, gripping(env), 5)
    assert info["failure"] is None and info["task/pen_grasped"] == 1.0
    assert info["task/balloon_off_m"] < 0.005


def test_ink_is_drawn_into_the_camera_images():
    env = HACoEnv(task="draw_balloon", cameras=("ego",), image_size=96)
    env.reset(seed=0)
    t = env.task
    before = env._render_views()["ego"].astype(int)
    radius = env.model.geom_size[t.skin, 0]
    t.ink = [radius * np.array([np.sin(a), 0.0, np.cos(a)]) for a in np.linspace(-0.5, 0.5, 40)]
    after = env._render_views()["ego"].astype(int)
    assert np.abs(after - before).sum() > 0
    env.close()
