"""DrawBalloon: the skin's force–indentation calibration, ink only inside the force band,
coverage and the surface map on known shapes, every failure from a physical action, and
success reachable by the scripted expert."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.envs.base import HACoEnv
from haco_bench.expert import hold_action
from haco_bench.tasks.draw_balloon import coverage, plane_to_sphere, template_strokes
from tests.stepping import run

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


def test_coverage_on_known_shapes(env):
    t = env.task.spec.template
    strokes = template_strokes(t, step_m=0.001)
    pts = np.concatenate([plane_to_sphere(s, 0.06) for s in strokes])
    line = env.task.spec.ink.line_radius_m
    assert coverage(pts, pts, line) == 1.0
    assert coverage(pts, np.zeros((0, 3)), line) == 0.0
    # the eyes only: their share of the template points
    eyes = np.concatenate([plane_to_sphere(s, 0.06) for s in strokes[:2]])
    assert coverage(pts, eyes, line) == pytest.approx(len(eyes) / len(pts))
    # eye strokes (along v) drawn 1.1 line widths to the side cover nothing of the eyes;
    # 0.4 line widths to the side, all of them
    eye_uv = np.concatenate(strokes[:2])
    far = plane_to_sphere(eye_uv + [2.2 * line, 0.0], 0.06)
    near = plane_to_sphere(eye_uv + [0.8 * line, 0.0], 0.06)
    assert coverage(eyes, far, line) == 0.0
    assert coverage(eyes, near, line) == 1.0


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
    # the marker weighs 0.12 N; the skin takes about 0.2 N per mm
    light = press_tip(env, 0.3)
    assert light["failure"] is None
    f_light, d_light = light["task/tip_force_n"], light["task/tip_indent_m"]
    env.reset(seed=0)
    firm = press_tip(env, 1.2)
    assert firm["failure"] is None
    f_firm, d_firm = firm["task/tip_force_n"], firm["task/tip_indent_m"]
    stiffness = (f_firm - f_light) / (d_firm - d_light)  # N/m
    assert 120.0 < stiffness < 350.0
    env.reset(seed=0)
    hard = press_tip(env, 3.0)
    assert hard["failure"] == "pop"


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
    a = hold_action(env)
    a[40:62] = 0.0
    info = run(env, a, 40)
    assert info["failure"] == "drop"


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


def test_fingers_pressed_deep_into_the_skin_pop_it(env):
    from haco_bench.expert.plans.draw_balloon import balloon_brace

    info = {}
    for action in balloon_brace(env, depth_m=0.1):  # the fingertips 10 cm down
        _, _, terminated, _, info = env.step(action)
        if terminated:
            break
    else:
        info = run(env, action, 20)
    assert info["failure"] == "pop"


# ------------------------------------------------------------------------- episode
def test_expert_draws_the_smiley_and_nominal_pops_it():
    from haco_bench.policies import load_policy

    results = {}
    for name in ("expert", "expert-nominal"):
        env = HACoEnv(task="draw_balloon", cameras=())
        obs, _ = env.reset(seed=3)
        policy = load_policy(name, env=env)
        policy.reset()
        for _ in range(env.task.spec.max_episode_steps):
            obs, _, terminated, _, info = env.step(policy.act(obs))
            if terminated:
                break
        results[name] = info
        env.close()
    assert results["expert"]["success"], results["expert"]
    assert results["expert"]["task/coverage"] >= 0.8
    assert results["expert-nominal"]["failure"] == "pop"


def test_reset_randomises_and_clears_ink(env):
    t = env.task
    press_tip(env, 0.5, steps=10)
    assert t.ink
    r0 = env.model.geom_size[t.skin, 0]
    stand0 = env.model.body_pos[t.stand].copy()
    env.reset(seed=1)
    assert not t.ink and t._covered == 0.0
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
