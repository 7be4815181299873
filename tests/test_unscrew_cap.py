"""UnscrewCap physics: every failure detector fires from its physical cause (a squeeze
that displaces more liquid than the headspace of an open bottle, a tilt past the spill or
the tip-over angle, a fall), the thread advances 3 mm per turn and releases after 1.5
turns, and the force-blind operator presses harder than the expert on the same draw."""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np
import pytest

from haco_bench.envs.base import HACoEnv
from haco_bench.expert import hold_action
from haco_bench.expert.operator import OperatorError
from haco_bench.expert.plans.unscrew_cap import bottle_wrap, cap_press_turn, cap_scissor_lift
from haco_bench.policies import CompliantExpert, NominalExpert
from haco_bench.tasks.unscrew_cap import spill_tilt_deg, tip_over_deg
from tests.stepping import episode, run

TASK = "unscrew_cap"  # the `env` fixture (tests/conftest.py) makes this task's env


def pull_cap(env, force_n=0.0, torque_nm=0.0):
    """A wrench on the cap about/along the bottle axis, and the opposite wrench on the
    bottle (what a stabilising hand supplies), each control step."""
    t, d = env.task, env.data

    def apply():
        d.xfrc_applied[t.cap, 2], d.xfrc_applied[t.cap, 5] = force_n, torque_nm
        d.xfrc_applied[t.bottle, 2], d.xfrc_applied[t.bottle, 5] = -force_n, -torque_nm

    return apply


@contextlib.contextmanager
def turning_cap(env, speed_rad_s=3.0):
    """A torque on the cap, updated every physics step (the cap weighs 20 g: control-rate
    regulation would spin it up to hundreds of rad/s), that overcomes the thread friction
    and holds its spin relative to the bottle at `speed_rad_s`, like a turning hand; the
    bottle gets the opposite torque plus damping, like a stabilising hand."""
    t = env.task

    def control(m, d):
        if not t.threaded(d):  # the thread ran out: the hand stops turning
            d.xfrc_applied[[t.cap, t.bottle], 5] = 0.0
            return
        spin = d.qvel[t.hinge_dof]
        torque = 1.2 * m.dof_frictionloss[t.hinge_dof] + 0.01 * (speed_rad_s - spin)
        d.xfrc_applied[t.cap, 5] = torque
        d.xfrc_applied[t.bottle, 5] = -torque - 0.005 * d.qvel[t.bottle_v + 5]

    mujoco.set_mjcb_control(control)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(None)
        env.data.xfrc_applied[:] = 0.0


def test_thread_carries_an_axial_pull(env):
    """The thread equality carries a pull on the cap (measured in ``task/axial_pull_n``)
    and holds it on the neck: a beverage thread does not strip at fingertip forces."""
    a = hold_action(env)
    small = run(env, a, 10, pull_cap(env, 6.0))
    assert small["failure"] is None
    # the thread carries the pull, less the cap's weight (0.2 N)
    assert small["task/axial_pull_n"] == pytest.approx(6.0 - 0.2, abs=0.6)
    assert small["task/cap_lift_m"] < 0.002  # and holds the cap on the neck (thread compliance)
    big = run(env, a, 20, pull_cap(env, 25.0))
    assert big["failure"] is None and big["task/released"] == 0.0
    assert big["task/axial_pull_n"] == pytest.approx(25.0 - 0.2, abs=2.5)


def test_thread_pitch_and_release(env):
    """Turning the cap (a torque about its axis) advances it 3 mm/turn; at 1.5 turns the
    equalities switch off and the cap is a free body on the neck."""
    t, d, m = env.task, env.data, env.model
    a = hold_action(env)
    z0 = d.xpos[t.cap, 2]
    with turning_cap(env):
        info = run(env, a, 40)
        turns = info["task/cap_turns"]
        assert 0.2 < turns < 1.5
        rise = d.qpos[m.joint("cap_slide").qposadr[0]]
        # 3 mm per turn, less up to 0.4 mm of thread-equality compliance under the cap weight
        assert rise == pytest.approx(0.003 * turns, abs=4e-4)
        info = run(env, a, 400)
    assert info["task/released"] == 1.0
    assert d.eq_active[t.eq_thread] == 0 and d.eq_active[t.eq_weld] == 0
    assert info["failure"] is None
    # Free now: a small lift takes it off the neck with no thread force.
    d.xfrc_applied[:] = 0.0
    lift = run(env, a, 5, lambda: d.xfrc_applied.__setitem__((t.cap, 2), 0.3))
    assert lift["task/axial_pull_n"] == 0.0
    assert d.xpos[t.cap, 2] > z0


def test_fingertips_turn_cap_by_friction_until_thread_releases():
    """Index and middle fingertips pressed on the cap top and turned with the wrist:
    friction alone turns the cap, it rises 3 mm per turn, and after 1.5 turns the
    thread runs out and the cap is a free body."""
    env = HACoEnv(task="unscrew_cap", cameras=())
    env.reset(seed=1)
    t, d, m = env.task, env.data, env.model
    slide = m.joint("cap_slide").qposadr[0]
    pad_force, turns, rise = [], [], []
    info = {}
    for action in cap_press_turn(env):
        _, _, terminated, _, info = env.step(action)
        assert not terminated, info["failure"]
        pad_force.append(info["fingertip_force"][6:8].sum())  # right index + middle
        if t.threaded(d):
            turns.append(info["task/cap_turns"])
            rise.append(d.qpos[slide])
    assert info["task/released"] == 1.0 and d.eq_active[t.eq_thread] == 0
    assert turns[-1] > 1.4
    # the cap turned only while the fingertips pressed on it
    pad_force, dturn = np.array(pad_force[: len(turns)]), np.diff(turns, prepend=0.0)
    assert dturn[pad_force < 0.05].sum() < 0.02
    assert np.median(pad_force[dturn > 1e-3]) > 1.0
    # 3 mm per turn, read while the fingers are lifted (the thread equality yields
    # ~0.1 mm/N under the press, a modelling compliance, not a thread property)
    rise, turns = np.array(rise), np.array(turns)
    free = np.flatnonzero(pad_force < 0.05)
    pitch = np.polyfit(turns[free], rise[free], 1)[0]
    assert pitch == pytest.approx(0.003, rel=0.1)
    env.close()


def test_press_turn_ends_with_a_free_sweep_that_shows_the_release():
    """After the thread runs out, cap_press_turn turns the loose cap one more full sweep
    before it stops: the cue a policy learns the lift from. The cap has dropped onto the
    neck, so the pressing hand sits lower than in the threaded sweeps."""
    env = HACoEnv(task="unscrew_cap", cameras=())
    env.reset(seed=1)
    t, d = env.task, env.data
    z, threaded, pressed = [], [], []
    for action in cap_press_turn(env):
        _, _, terminated, _, info = env.step(action)
        assert not terminated, info["failure"]
        z.append(env.ee_pos("right")[2])
        threaded.append(t.threaded(d))
        pressed.append(info["fingertip_force"][6:8].sum() > 1.0)  # right index + middle
    z, threaded, pressed = np.array(z), np.array(threaded), np.array(pressed)
    sweep = round(3.0 / (2.0 * env.dt))  # the default sweep_rad / speed_rad_s, in steps
    last = slice(len(z) - sweep, None)
    assert not threaded[last].any() and pressed[last].mean() > 0.8
    before = pressed & threaded
    before[: np.flatnonzero(before)[-1] - sweep] = False  # the last threaded sweep
    drop = np.median(z[before]) - np.median(z[last][pressed[last]])
    assert drop > 0.002  # the cap sits ~4 mm lower once the thread has run out
    env.close()


def test_success_is_reachable_by_contact_alone():
    """Press-and-turn until the thread runs out, then a scissor grasp between the index
    and middle fingertips lifts the cap 3 cm clear of the neck: success, no failure."""
    env = HACoEnv(task="unscrew_cap", cameras=())
    env.reset(seed=1)
    info, success_step = {}, None
    for phase in (cap_press_turn, cap_scissor_lift):
        for k, action in enumerate(phase(env)):
            _, reward, terminated, _, info = env.step(action)
            if terminated:
                success_step = k
                break
        if success_step is not None:
            break
    assert info["success"] and info["failure"] is None
    assert info["task/released"] == 1.0 and info["task/cap_lift_m"] >= 0.03
    assert info["task/cap_force_n"] > 0.0  # held by the fingertips
    assert reward >= 1.0  # progress increment + success bonus
    env.close()


def test_released_bottle_drops(env):
    d, m = env.data, env.model
    q = m.joint("bottle_free").qposadr[0]
    cq = m.joint("cap_free").qposadr[0]
    d.qpos[q + 2] += 0.08  # the bottle is let go 8 cm above the table
    d.qpos[cq + 2] += 0.08
    mujoco.mj_forward(m, d)
    info = run(env, hold_action(env), 20)
    assert info["failure"] == "drop"


def open_bottle(env):
    """The thread runs out now: the cap rests loose on the neck and seals nothing."""
    env.data.eq_active[[env.task.eq_thread, env.task.eq_weld]] = 0


def wrap_peak(env, close, opened):
    """Reset (seed 0), open the bottle or not, wrap it with the left hand closed by
    `close`; returns the last info and the peak displaced volume mL."""
    env.reset(seed=0)
    if opened:
        open_bottle(env)
    info, peak = {}, 0.0
    for action in bottle_wrap(env, close=close):
        _, _, terminated, _, info = env.step(action)
        peak = max(peak, info["task/displaced_ml"])
        if terminated:
            break
    return info, peak


def test_squeezing_an_open_bottle_spills_and_a_closed_one_does_not(env):
    """The left hand wraps the bottle's side wall: the dents of a snug wrap displace less
    liquid than the headspace; an over-closed (through-the-wall) wrap displaces more, and
    the open bottle spills, while the closed one only builds pressure."""
    snug, snug_peak = wrap_peak(env, 1.0, opened=True)
    head = snug["task/headspace_ml"]
    assert snug["failure"] is None and 1.0 < snug_peak < head
    # the wrap knocks the bottle over (``tip``) at many closures between (with either IK):
    # 2.0 is well through the wall
    tight, _ = wrap_peak(env, 2.0, opened=True)
    assert tight["failure"] == "spill" and tight["task/displaced_ml"] > head
    # the displaced volume is the dent model's: (π/3) R² F / k for the side wall
    b, r = env.task.spec.bottle, env.task.radius_m
    per_n = np.pi / 3 * r**2 / b.wall_stiffness_n_per_m * 1e6
    assert tight["task/displaced_ml"] == pytest.approx(
        per_n * tight["task/bottle_wall_force_n"]
        + per_n * b.wall_stiffness_n_per_m / b.shoulder_stiffness_n_per_m
        * tight["task/bottle_shoulder_force_n"], rel=1e-6
    )  # fmt: skip
    # the same squeeze on the bottle closed (the thread engaged again): it spills nothing
    env.data.eq_active[[env.task.eq_thread, env.task.eq_weld]] = 1
    closed = env.task.evaluate(env.model, env.data)
    assert closed.failure != "spill" and closed.terms["displaced_ml"] > head


def tilt_bottle(env, deg):
    """Set the bottle (and the cap on it) tilted `deg` about world x, then forward."""
    t, d, m = env.task, env.data, env.model
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.array([1.0, 0.0, 0.0]), np.radians(deg))
    for adr in (t.bottle_q, t.cap_q):
        mujoco.mju_mulQuat(d.qpos[adr + 3 : adr + 7], q, d.qpos[adr + 3 : adr + 7].copy())
    mujoco.mj_forward(m, d)
    return t.evaluate(m, d)


def test_tilt_past_the_spill_angle_spills_an_open_bottle_and_tips_a_closed_one(env):
    """Past its static tipping angle a bottle falls over (``tip``); an open one tilted
    past the angle at which the liquid reaches the mouth spills first."""
    t = env.task
    assert t.tip_deg < t.spill_deg
    env.reset(seed=0)
    assert tilt_bottle(env, t.tip_deg - 2.0).failure is None
    env.reset(seed=0)
    assert tilt_bottle(env, t.tip_deg + 2.0).failure == "tip"
    env.reset(seed=0)
    assert tilt_bottle(env, t.spill_deg + 2.0).failure == "tip"  # closed: nothing pours
    env.reset(seed=0)
    open_bottle(env)
    assert tilt_bottle(env, t.spill_deg - 2.0).failure == "tip"
    env.reset(seed=0)
    open_bottle(env)
    assert tilt_bottle(env, t.spill_deg + 2.0).failure == "spill"


def test_spill_and_tip_angles_from_the_geometry():
    """The spill angle puts the headspace in the wedge above the free surface through the
    mouth of a flat-topped cylinder (checked by integrating the wedge on a grid); the
    tipping angle puts the centre of mass over the base rim."""
    r, head = 0.033, 27e-6
    theta = np.radians(spill_tilt_deg(head, r))
    x, y = np.meshgrid(*(np.linspace(-r, r, 801),) * 2)
    inside = x**2 + y**2 <= r**2
    wedge = np.sum(np.where(inside & (x > 0), x * np.tan(theta), 0.0)) * (2 * r / 800) ** 2
    assert wedge == pytest.approx(head, rel=1e-2)
    assert np.tan(np.radians(tip_over_deg(r, 0.075))) == pytest.approx(r / 0.075)


def test_gentle_push_at_neck_tips(env):
    """A light push on the neck whose moment about the base rim beats the weight's
    (1.5 N × 0.19 m > 0.52 kg × g × 33 mm) tips the bottle past its tipping angle."""
    t, d = env.task, env.data
    a = hold_action(env)
    info = run(env, a, 40, lambda: d.xfrc_applied.__setitem__((t.bottle, 0), 0.0))
    assert info["failure"] is None
    push = lambda: d.xfrc_applied.__setitem__((t.bottle, slice(0, 3)), [1.5, 0.0, 0.0])  # noqa: E731
    # apply at the neck: a force at the COM plus the moment it makes about the COM
    arm = d.site_xpos[t.neck_site] - d.xipos[t.bottle]

    def push_at_neck():
        push()
        d.xfrc_applied[t.bottle, 3:] = np.cross(arm, [1.5, 0.0, 0.0])

    info = run(env, a, 60, push_at_neck)
    assert info["failure"] == "tip"


def test_reset_randomises_and_clears_thread(env):
    t, d, m = env.task, env.data, env.model
    env.reset(seed=1)
    b, lo_hi = t.spec.bottle, t.spec.randomization.headspace_fraction
    # a product fill: the bottle weighs its shell and its liquid, the headspace in range
    mass = b.shell_mass_kg + b.liquid_density_kg_m3 * t.liquid_m3
    assert m.body_mass[t.bottle] == pytest.approx(mass)
    assert lo_hi[0] <= t.headspace_m3 / (t.headspace_m3 + t.liquid_m3) <= lo_hi[1]
    r1 = (m.geom_size[t.wall, 0], d.xpos[t.bottle].copy(), m.dof_frictionloss[t.hinge_dof])
    run(env, hold_action(env), 200, lambda: d.xfrc_applied.__setitem__((t.cap, 5), 0.2))
    env.reset(seed=2)
    r2 = (m.geom_size[t.wall, 0], d.xpos[t.bottle].copy(), m.dof_frictionloss[t.hinge_dof])
    assert r1[0] != r2[0] and not np.allclose(r1[1], r2[1]) and r1[2] != r2[2]
    assert d.eq_active[t.eq_thread] == 1 and abs(t.turns(d)) < 1e-3
    assert np.all(d.xfrc_applied == 0)


def test_try_lift_plan_tries_on_the_thread_then_lifts_the_loose_cap():
    """With ``plan.try_lift_turns`` (a variant the shipped TOML leaves off) the expert tries
    the scissor lift at the end of each sweep from 1.2 turns on: a try on a cap still on
    its thread slips off the skirt (the cap and the bottle stay down: no strip, no drop)
    and the hand goes back to turning; the try after the release lifts the cap off."""
    import dataclasses

    from haco_bench.registration import make_env
    from haco_policy import load_policy

    env = make_env("unscrew_cap", cameras=())
    task = env.unwrapped.task
    plan = dataclasses.replace(task.spec.plan, try_lift_turns=1.2)
    task.spec = dataclasses.replace(task.spec, plan=plan)
    obs, info = env.reset(seed=0)
    policy = load_policy("expert", env=env)
    policy.reset()
    d = env.unwrapped.data
    z_bottle = d.xpos[task.bottle][2]
    spread, threaded, bottle_up = [], [], 0.0
    for _ in range(1000):
        action = policy.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        spread.append(action[46] < -0.1)  # the right index spreads: a scissor grasp
        threaded.append(task.threaded(d))
        bottle_up = max(bottle_up, d.xpos[task.bottle][2] - z_bottle)
        if terminated or truncated:
            break
    env.close()
    assert info["success"], info.get("failure")
    spread = np.array(spread)
    starts = np.flatnonzero(spread[1:] & ~spread[:-1]) + 1
    assert len(starts) >= 2, "at least one try on the thread, then the lift"
    assert threaded[starts[0]] and not threaded[starts[-1]]
    assert bottle_up < 0.005  # a failed try does not lift the bottle with the cap


def test_plan_keys_with_defaults_may_be_left_out_and_others_may_not(tmp_path):
    """The shipped TOML leaves the try-lift variant's keys out (off); a required key
    left out is still a one-line error."""
    from haco_bench.errors import InvalidTaskSpec
    from haco_bench.paths import tasks_dir
    from haco_bench.tasks.spec import load_spec
    from haco_bench.tasks.unscrew_cap import UnscrewCapSpec

    spec = load_spec(UnscrewCapSpec, "unscrew_cap")
    assert spec.plan.try_lift_turns == 0.0 and spec.plan.try_rise_m == 0.015
    text = (tasks_dir() / "unscrew_cap.toml").read_text()
    bad = tmp_path / "unscrew_cap.toml"
    bad.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("press_depth_m")))
    with pytest.raises(InvalidTaskSpec, match=r"missing keys \['press_depth_m'\]"):
        load_spec(UnscrewCapSpec, "unscrew_cap", bad)


def test_scissor_grasp_steps_counts_the_lift_before_its_rise(env):
    """The try-lift plan reads the cap's height when the fingers have closed, at step
    SCISSOR_GRASP_STEPS of cap_scissor_lift: with no rise and no hold that is all of it."""
    from haco_bench.expert.plans.unscrew_cap import SCISSOR_GRASP_STEPS

    assert len(list(cap_scissor_lift(env, lift_m=0.0, hold_steps=0))) == SCISSOR_GRASP_STEPS


def test_progress_starts_at_zero_and_holding_still_earns_none(env):
    """Progress comes from the cap's turns and lift, not from the step count."""
    env.reset(seed=0)
    info = run(env, hold_action(env), 20)
    assert info["progress"] == 0.0 and info["failure"] is None


def test_nominal_presses_harder_than_the_expert_and_the_expert_succeeds_at_p95():
    """On the same draw (the 95th-percentile depth error, seed 500003) the force-blind
    operator's peak fingertip force exceeds the regulated expert's, and the expert
    unscrews and lifts the cap."""
    env = HACoEnv(task="unscrew_cap", cameras=())
    error = OperatorError(depth_m=0.0099, lateral_m=(0.001, -0.001))
    peak, result = {}, {}
    for name, cls in (("expert", CompliantExpert), ("nominal", NominalExpert)):
        result[name], peak[name] = episode(env, cls(env, error=error), seed=500003)
    env.close()
    assert result["expert"]["success"], result["expert"]["failure"]
    assert peak["nominal"] > peak["expert"]
