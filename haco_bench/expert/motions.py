"""Scripted, force-blind motion primitives over privileged object state.

`cap_press_turn` is the UnscrewCap turning primitive: the right hand points its fingers
down, presses the index and middle fingertips on the cap top and turns about the cap
axis with the wrist (wrist_3 is the flange axis, vertical here), then lifts, turns back
and presses again (regrasp cycles). Turning comes only from fingertip friction; the
press depth is a position target, so the force it makes is whatever the pad and arm
compliance give (force-blind, as a retargeted operator pose).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from haco_bench.control import mat_to_rot6d
from haco_bench.sim.robot import EE_POS

# Fingers down, palm facing +x, thumb toward -y (the UnscrewCap start orientation).
FINGERS_DOWN = np.column_stack([(1, 0, 0), (0, -1, 0), (0, 0, -1)]).astype(float)
# Point of the hand (palm frame) between the index and middle fingertips.
PRESS_POINT = np.array([0.002, 0.02, 0.200])
# Between the index and middle pad centres (fingers straight): where a scissor grasp
# holds the cap.
SCISSOR_POINT = np.array([0.0, 0.02, 0.189])


def hold_action(env) -> np.ndarray:
    """The action that keeps both EE poses and both hands where they are now."""
    d = env.unwrapped.data
    a = np.zeros(62)
    for k, s in enumerate(env.unwrapped._ee_sites):
        a[9 * k : 9 * k + 3] = d.site_xpos[s]
        a[9 * k + 3 : 9 * k + 9] = mat_to_rot6d(d.site_xmat[s])
    a[18:] = d.qpos[env.unwrapped._q_hand]
    return np.clip(a, env.action_space.low, env.action_space.high)


def hold_start_grips(env) -> np.ndarray:
    """`hold_action` with both hands commanded to the task's start targets
    (`Task.initial_hand_q`): the arms stay, the grips the task starts with keep closing."""
    a = hold_action(env)
    a[18:62] = env.unwrapped.task.initial_hand_q()
    return a


def rz(psi: float) -> np.ndarray:
    """Rotation by ``psi`` about world z."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def hand_yaw(env) -> float:
    """The right hand's yaw about world z, rad, relative to `FINGERS_DOWN` (the
    `cap_press_turn` sweep angle psi), in [-0.5, 2π - 0.5): an unscrewing sweep runs psi
    from 0 to about 3 rad, so it never wraps."""
    base = env.unwrapped
    x = base.data.site_xmat[base._ee_sites[1]].reshape(3, 3)[:, 0]
    psi = float(np.arctan2(x[1], x[0]))
    return psi + 2 * np.pi if psi < -0.5 else psi


def press_hand_q() -> np.ndarray:
    """(22,) right hand: index/middle nearly straight, ring/pinky curled, thumb tucked."""
    q = np.zeros(22)
    q[[8, 12]] = 0.3  # index, middle DIP
    q[[13, 15, 18, 20]] = 1.2  # ring and pinky MCP_FE, PIP
    q[17] = 0.2  # pinky CMC
    q[[0, 2, 4]] = 0.3, 0.6, 0.8  # thumb out of the way
    return q


def scissor_hand_q(spread_rad: float) -> np.ndarray:
    """(22,) right hand: index and middle abducted apart by `spread_rad` each (negative
    = squeezed together), the other digits as in `press_hand_q`."""
    q = press_hand_q()
    q[[8, 12]] = 0.0  # straight distal joints: the pads' sides face each other
    q[6], q[10] = -spread_rad, spread_rad  # index, middle MCP_AA
    return q


SCISSOR_GRASP_STEPS = 41  # cap_scissor_lift's steps before the rise: approach, spread, close
LIFT_M, LIFT_STEP_M, LIFT_HOLD_STEPS = 0.06, 0.0017, 20  # its rise: how far, per step, held


def cap_scissor_lift(
    env, *, psi_rad: float | None = None, squeeze_rad: float = 0.0, lift_m: float = LIFT_M,
    hold_steps: int = LIFT_HOLD_STEPS, track_cap: bool = False,
) -> Iterator[np.ndarray]:  # fmt: skip
    """Actions that take the cap between the index and middle fingertips (a scissor
    grasp: the fingers spread, straddle the skirt, and adduct to `-squeeze_rad`, a pose
    that goes through the cap) and lift it `lift_m`, holding there `hold_steps`.

    The grasp aims at where the cap is when the lift starts, or with `track_cap` at where
    it is at each step of the approach (for a cap that may still be rocking after
    another controller let go of it); the aim is frozen when the fingers close."""
    base = env.unwrapped
    task, d = base.task, base.data
    a = hold_action(env)
    if psi_rad is None:  # keep the hand's current yaw about the vertical
        psi_rad = hand_yaw(env)
    rot = rz(psi_rad) @ FINGERS_DOWN
    a[12:18] = mat_to_rot6d(rot)

    def aim() -> np.ndarray:
        return d.xpos[task.cap] + [0.0, 0.0, -0.002]  # upper skirt: the pads clear the neck

    mid = aim()

    def move(n: int, h: float, q: np.ndarray | None = None, track: bool = False) -> Iterator[np.ndarray]:  # fmt: skip
        nonlocal mid
        p0, q0 = a[9:12].copy(), a[40:62].copy()
        for i in range(1, n + 1):
            if track:
                mid = aim()
            pos = mid + [0.0, 0.0, h] + rot @ (np.asarray(EE_POS) - SCISSOR_POINT)
            a[9:12] = p0 + (pos - p0) * i / n
            if q is not None:
                a[40:62] = q0 + (q - q0) * i / n
            yield a.copy()

    yield from move(8, 0.04, track=track_cap)
    yield from move(8, 0.04, scissor_hand_q(0.22), track=track_cap)
    yield from move(15, 0.0, track=track_cap)
    yield from move(10, 0.0, scissor_hand_q(-squeeze_rad))  # SCISSOR_GRASP_STEPS in all
    yield from move(round(lift_m / LIFT_STEP_M), lift_m)
    yield from move(hold_steps, lift_m)


def cap_press_turn(
    env, *, depth_m: float = 0.004, sweep_rad: float = 3.0, speed_rad_s: float = 2.0,
    clearance_m: float = 0.015, cycles: int = 12, resume: bool = False,
    continue_sweep: bool = False, stop_turns: float = 0.0,
) -> Iterator[np.ndarray]:  # fmt: skip
    """Actions (62,) that unscrew the cap by press-and-turn regrasp cycles.

    Each cycle: press `depth_m` below the cap top, turn `sweep_rad` counter-clockwise
    (unscrewing), lift by `clearance_m`, turn back, re-centre on the cap. The left hand
    holds its start pose.

    ``resume``: start from wherever the right hand is (another controller drove it until
    now): first rise to `clearance_m` above the cap at the hand's current yaw, then the
    approach turns the wrist back to the start yaw. Without it the approach starts at
    the start yaw, as it does after a reset. ``continue_sweep``: the hand is pressing
    the cap already (another controller began the press): no approach, the first sweep
    goes on from the hand's current yaw to `sweep_rad`.

    It stops after `cycles` sweeps, or after the first sweep that began with the thread
    already run out: the way a person turns until the cap spins loose before lifting it.
    With ``stop_turns`` > 0 it also stops at the end of any sweep (the hand still
    pressing) once the cap is that many turns out (the try-lift plan, `UnscrewCap.plan`).
    That last, free sweep makes the release perceptible to a policy that learns from
    these demonstrations. The cap has dropped onto the neck (about 4 mm), so the
    pressing hand sits lower, and the index pad goes slack. Stopping at the sweep in
    which the thread runs out would leave no cue: it often runs out in the sweep's last
    steps, and that sweep looks like the ones before it.
    """
    base = env.unwrapped
    task, d = base.task, base.data
    a = hold_action(env)
    dt = base.dt
    psi0 = hand_yaw(env) if resume or continue_sweep else 0.0
    state = {"psi": psi0, "top": d.xpos[task.cap] + [0.0, 0.0, 0.004]}

    def ee(psi: float, h: float) -> np.ndarray:
        return (
            state["top"]
            + [0.0, 0.0, h]
            + rz(psi) @ FINGERS_DOWN @ (np.asarray(EE_POS) - PRESS_POINT)
        )

    def move(n: int, psi: float, h: float) -> Iterator[np.ndarray]:
        p0, q0, psi0 = a[9:12].copy(), a[40:62].copy(), state["psi"]
        for i in range(1, n + 1):
            f = i / n
            ps = psi0 + (psi - psi0) * f
            a[9:12] = p0 + (ee(ps, h) - p0) * f
            a[12:18] = mat_to_rot6d(rz(ps) @ FINGERS_DOWN)
            a[40:62] = q0 + (press_hand_q() - q0) * f
            yield a.copy()
        state["psi"] = psi

    n_turn = max(1, round(sweep_rad / (speed_rad_s * dt)))
    n_approach = 20
    far = 0.0
    if resume:  # straight up to the clearance height, then over the cap at <= 4 mm a step
        p0, rise = a[9:12].copy(), a[9:12].copy()
        rise[2] = max(rise[2], ee(state["psi"], clearance_m)[2])
        n_rise = int(np.ceil((rise[2] - p0[2]) / 0.003))  # none when already above
        for i in range(1, n_rise + 1):
            a[9:12] = p0 + (rise - p0) * i / n_rise
            yield a.copy()
        far = float(np.linalg.norm(ee(0.0, 0.03) - rise))
        n_approach = max(n_approach, int(np.ceil(far / 0.004)))
    if not continue_sweep:
        yield from move(n_approach, 0.0, 0.03)
    if far > 0.05:  # a long approach: wait (at most 1.5 s) until the hand is over the cap
        site = base._ee_sites[1]
        for _ in range(30):
            if np.linalg.norm(d.site_xpos[site] - a[9:12]) < 0.002:
                break
            yield a.copy()
    if not continue_sweep:
        yield from move(6, 0.0, -depth_m)
    for k in range(cycles):
        free = not task.threaded(d)
        n = n_turn
        if continue_sweep and k == 0:  # the rest of the sweep the hand is in
            n = max(1, round((sweep_rad - psi0) / (speed_rad_s * dt)))
        yield from move(n, sweep_rad, -depth_m)
        if free or (stop_turns and task.turns(d) >= stop_turns):
            return
        yield from move(4, sweep_rad, clearance_m)
        state["top"] = d.xpos[task.cap] + [0.0, 0.0, 0.004]  # follow the rising cap
        yield from move(n_turn, 0.0, clearance_m)  # back at the same speed: the IK keeps up
        yield from move(4, 0.0, clearance_m)  # settle over the cap before pressing again
        yield from move(4, 0.0, -depth_m)


# Left hand bracing the bottle from +y: palm down, fingers pointing at the bottle axis
# (-y), thumb toward -x; the index and middle pads press on the wall's top ring, below
# the right hand's working space.
BRACE_ROT = np.column_stack([(0, 0, -1), (1, 0, 0), (0, -1, 0)]).astype(float)
BRACE_POINT = np.array([0.008, -0.02, 0.188])  # under the left index/middle pads


def fingertip_brace(
    env, surface_point: np.ndarray, *, depth_m: float, steps: int = 30,
    approach_offset=(0.0, 0.04, 0.04), action: np.ndarray | None = None,
) -> Iterator[np.ndarray]:  # fmt: skip
    """Actions that bring the left index and middle fingertips (palm down, fingers toward
    -y, straight and together: the pads face down) onto `surface_point` and press
    `depth_m` straight down through it (a force-blind pose), coming in from
    `approach_offset` above it. `action`: the commands to start from for everything else
    (default `hold_action`)."""
    a = hold_action(env) if action is None else np.array(action, dtype=np.float64)
    touch = (
        np.asarray(surface_point) + [0.0, 0.0, -depth_m]
        + BRACE_ROT @ (np.asarray(EE_POS) - BRACE_POINT)
    )  # fmt: skip
    approach = touch + np.asarray(approach_offset)
    q = scissor_hand_q(0.0)
    p0, q0 = a[0:3].copy(), a[18:40].copy()
    a[3:9] = mat_to_rot6d(BRACE_ROT)
    two_thirds = 2 * steps // 3
    for i in range(1, two_thirds + 1):
        a[0:3] = p0 + (approach - p0) * i / two_thirds
        a[18:40] = q0 + (q - q0) * i / two_thirds
        yield a.copy()
    rest = steps - two_thirds
    for i in range(1, rest + 1):
        a[0:3] = approach + (touch - approach) * i / rest
        if two_thirds == 0:  # steps < 2: no first part to close the hand in
            a[18:40] = q
        yield a.copy()


def bottle_brace(
    env, *, depth_m: float = 0.012, radius_m: float = 0.027, steps: int = 30
) -> Iterator[np.ndarray]:
    """Actions that bring the left fingertips down on the bottle's wall-top ring
    `radius_m` from the axis on the +y side and press `depth_m` into it (a force-blind
    pose: it goes through the wall). The right hand holds its pose.

    The fingertips come straight down from 4 cm above the ring. Coming in on a slant from
    the +y side (the shared default) they still move toward the axis as they land, and
    friction drags the bottle 3-5 mm away; on a narrow bottle (the index pad near the
    wall's edge) the brace then slips off in the first sweeps and the bottle turns with
    the cap."""
    task, d = env.unwrapped.task, env.unwrapped.data
    top_ring = d.xpos[task.bottle] + [0.0, radius_m, task.spec.bottle.half_height_m]
    yield from fingertip_brace(
        env, top_ring, depth_m=depth_m, steps=steps, approach_offset=(0.0, 0.0, 0.04)
    )


def with_left_one(a: np.ndarray, left: np.ndarray) -> np.ndarray:
    """A copy of action `a` with the left arm and hand commands of `left`."""
    a = a.copy()
    a[0:9], a[18:40] = left[0:9], left[18:40]
    return a


def with_left(actions: Iterator[np.ndarray], left: np.ndarray) -> Iterator[np.ndarray]:
    """`actions` with the left arm and hand commands replaced by those of `left`."""
    for a in actions:
        yield with_left_one(a, left)


# Left hand wrapping the bottle from +y: palm normal -y, fingers pointing back (-x),
# thumb down (thumb up would reach the cap and the right hand).
WRAP_ROT = np.column_stack([(0, -1, 0), (0, 0, 1), (-1, 0, 0)]).astype(float)
# Bottle axis point in the left palm frame when the palm touches the wall: palm surface
# (x = 9 mm) plus the wall radius, at the finger bases' span.
WRAP_POINT = np.array([0.009, 0.0, 0.085])


def wrap_hand_q(close: float) -> np.ndarray:
    """(22,) left hand: fingers and thumb flexed by `close` (1 = a snug wrap of the
    bottle; more goes through the wall) round a bottle."""
    q = np.zeros(22)
    for mcp, pip, dip in ((5, 7, 8), (9, 11, 12), (13, 15, 16), (18, 20, 21)):
        q[mcp], q[pip], q[dip] = 1.0 * close, 1.0 * close, 0.6 * close
    q[[0, 2, 4]] = 1.2 * close, 0.6 * close, 0.6 * close
    return q


def bottle_wrap(
    env, *, close: float = 1.0, height_m: float = 0.03, steps: int = 30
) -> Iterator[np.ndarray]:
    """Actions that bring the left palm onto the bottle wall `height_m` above its centre
    and close the hand round it by `close`. The right hand holds its pose."""
    base = env.unwrapped
    task, d = base.task, base.data
    a = hold_action(env)
    radius = base.model.geom_size[task.wall, 0]
    centre = d.xpos[task.bottle] + [0.0, 0.0, height_m]
    touch = centre + WRAP_ROT @ (np.asarray(EE_POS) - (WRAP_POINT + [radius, 0.0, 0.0]))
    approach = touch + [0.0, 0.06, 0.0]
    p0, q0 = a[0:3].copy(), a[18:40].copy()
    a[3:9] = mat_to_rot6d(WRAP_ROT)
    for i in range(1, steps + 1):
        a[0:3] = p0 + (approach - p0) * i / steps
        yield a.copy()
    for i in range(1, steps // 2 + 1):
        a[0:3] = approach + (touch - approach) * i / (steps // 2)
        yield a.copy()
    for i in range(1, steps + 1):
        a[18:40] = q0 + (wrap_hand_q(close) - q0) * i / steps
        yield a.copy()
