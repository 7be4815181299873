"""Scripted, force-blind motions of InsertCard: slide card B into the grasp that holds card A.

The left hand (`LEFT_ROT`: palm down, fingers pointing away from the robot, tilted down so
the fingertip pads lead) holds card A on the table with three fingertips in a row along
its length (`left_card_q`): the ring pad just past A's far (+y) end, the middle and index
pads nearer B. The right hand holds card B by its trailing end in a scissor grip between
the index and middle pads (`RIGHT_ROT`, `right_card_q`: palm away from the robot, thumb
down, fingers along +y tilted down, so that B slopes down to its tip).

The plan: the left fingertips come down on A; B's tip is brought down on A's near end and
carried along +y at ``push_speed_m_s``; as the tip comes up to the left index, the left
index and middle open (MCP extension by ``open_rad``) and B slides under them, and once
it is under both they close on both cards. The ring pad, still pressing A, stops B's tip
about 90 % in; the operator pushes on to ``push_to`` of B's length (home, past that stop),
then opens the scissor grip and backs the right hand off along B. Every press is a pose
``*_depth_m`` into the cards and the grip closes ``grip_squeeze_rad`` past touching
(force-blind); the motions are steered by measured positions (the pads', the cards'),
never by forces. Force-blind, the push past the stop compresses B between the right grip
and the closed left fingertips until it buckles and creases; the regulated expert's soft
arm admittance gives way instead.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator

import mujoco
import numpy as np

from haco_bench.control import mat_to_rot6d
from haco_bench.expert.motions import hold_start_grips, rz
from haco_bench.sim import constants as C
from haco_bench.sim.robot import TABLE_Z

_TILT = np.radians(35.0)  # fingertips down from level: the pads touch before the phalanges


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# Left hand: palm down, fingers toward +x (across card A), tilted down; its digits then
# lie side by side along A, the index toward -y (where B comes from).
LEFT_ROT = _ry(_TILT) @ np.column_stack([(0, 0, -1), (0, 1, 0), (1, 0, 0)]).astype(float)

# MCP flexion of each finger (index, middle, ring, pinky) that puts its pad on the plane
# of the index pad's at MCP_PRESS (the fingers differ in length); a test recomputes them.
MCP_PRESS = 0.2
MCP_LEVEL = np.array([0.0, -0.013, 0.019, 0.053])
_MCP = (5, 9, 13, 18)
_TUCKED_THUMB = (1.6, 0.35, 0.8, 0.0, 1.0)  # under the palm, clear of the cards


def _curl(q: np.ndarray, fingers) -> None:
    for k in fingers:
        mcp = _MCP[k]
        q[mcp], q[mcp + 2], q[mcp + 3] = 1.57, 1.74, 1.39


def left_card_q(open_rad: float = 0.0) -> np.ndarray:
    """(22,) left hand: index, middle and ring pads in a row on the card (the index and
    middle opened by ``open_rad`` of MCP extension), pinky curled, thumb tucked."""
    q = np.zeros(22)
    q[:5] = _TUCKED_THUMB
    for k in range(3):
        q[_MCP[k]] = MCP_PRESS + MCP_LEVEL[k] - (open_rad if k < 2 else 0.0)
    _curl(q, (3,))
    return q


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Right hand holding card B in a scissor grip: palm away from the robot (+x), thumb down,
# fingers along +y tilted down by _B_TILT; the card lies between the index (below) and
# middle (above) pads, sloping down to its tip.
_B_TILT = np.radians(30.0)
RIGHT_ROT = _rx(-_B_TILT) @ np.column_stack([(1, 0, 0), (0, 0, -1), (0, 1, 0)]).astype(float)
# Scissor spread (index MCP_AA -s, middle +s) at which the index and middle pads touch a
# card of the spec's contact thickness between them (a test recomputes it).
GRIP_TOUCH = -0.0115


def grip_q(spread: float) -> np.ndarray:
    """(22,) right hand: index and middle straight, spread apart by ``spread`` each
    (negative closes them on each other: the scissor grip), ring and pinky curled, thumb
    tucked."""
    q = np.zeros(22)
    q[:5] = _TUCKED_THUMB
    q[6], q[10] = -spread, spread
    _curl(q, (2, 3))
    return q


def right_card_q(squeeze: float) -> np.ndarray:
    """(22,) right hand: the scissor grip closed ``squeeze`` past touching card B."""
    return grip_q(GRIP_TOUCH - squeeze)


def pad_low_point(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> np.ndarray:
    """World point: the lowest point of a capsule pad geom."""
    c = data.geom_xpos[geom]
    axis = data.geom_xmat[geom].reshape(3, 3)[:, 2] * model.geom_size[geom, 1]
    end = c + axis if (c + axis)[2] < (c - axis)[2] else c - axis
    return end - [0.0, 0.0, model.geom_size[geom, 0]]


def _pads(env, side: str, fingers) -> np.ndarray:
    m, d = env.unwrapped.model, env.unwrapped.data
    return np.mean([pad_low_point(m, d, m.geom(f"{side}_{f}_pad").id) for f in fingers], axis=0)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.array(v, dtype=np.float64)
    v[2] = 0.0
    return v / np.linalg.norm(v)


def _yaw(axis: np.ndarray, v: np.ndarray) -> float:
    """Angle (rad, about +z) from ``axis`` to ``v`` in the table plane."""
    u = _unit(v)
    return float(np.arctan2(axis[0] * u[1] - axis[1] * u[0], np.dot(axis[:2], u[:2])))


_ALIGN_GAIN = 0.2  # of B's yaw error per control step, while B slides free
_ALIGN_MAX = np.radians(8.0)


def _top(task) -> float:
    """Height of a card's top face lying on the table."""
    return TABLE_Z + task.spec.card.contact_thickness_m


def stop_point(task, ends_a) -> np.ndarray:
    """Where the left ring pad holds card A: on its centre line, ``stop_past_end_m`` past
    its +y end, at its top face."""
    a0, a1 = ends_a
    p = a1 + _unit(a1 - a0) * task.spec.plan.stop_past_end_m
    return np.r_[p[:2], _top(task)]


@functools.lru_cache(maxsize=8)
def _pads_in_ee(task_cls, spec) -> dict[str, np.ndarray]:
    """Pad geometry in the EE frames with the start grips (hand kinematics only):
    ``ring`` (3, 3), the left ring pad's centre, half-axis and (radius, 0, 0); ``grip``
    (3,), the midpoint of the right index and middle pad centres (where
    `InsertCard.reset` puts card B)."""
    from haco_bench.tasks.base import compiled_model

    m = compiled_model(task_cls, spec)
    d = mujoco.MjData(m)
    q = np.r_[left_card_q(), right_card_q(spec.plan.grip_squeeze_rad)]
    d.qpos[[m.joint(f"{s}_{j}").qposadr[0] for s in C.SIDES for j in C.HAND_JOINTS]] = q
    mujoco.mj_kinematics(m, d)

    def local(side: str, point: np.ndarray) -> np.ndarray:
        ee = m.site(f"{side}_ee").id
        return d.site_xmat[ee].reshape(3, 3).T @ (point - d.site_xpos[ee])

    g = m.geom("left_ring_pad").id
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
    ee_rot = d.site_xmat[m.site("left_ee").id].reshape(3, 3)
    ring = np.array([local("left", d.geom_xpos[g]), ee_rot.T @ axis, [m.geom_size[g, 0], 0, 0]])
    mid = 0.5 * sum(d.geom_xpos[m.geom(f"right_{f}_pad").id] for f in ("index", "middle"))
    return {"ring": ring, "grip": local("right", mid)}


def start_poses(task) -> list[tuple[np.ndarray, np.ndarray]]:
    """Left: the ring pad 4 cm over its point on A as built; right: card B's tip (in the
    grip) ``b_gap_m`` short of A's -y end, ``b_lift_m`` over A's top."""
    c, lay = task.spec.card, task.spec.layout
    a0 = np.array([lay.x_m, lay.a_start_y_m, TABLE_Z])
    along = np.array([0.0, c.length_m, 0.0])
    pads = _pads_in_ee(type(task), task.spec)
    centre, half = (LEFT_ROT @ v for v in pads["ring"][:2])
    low = min(centre + half, centre - half, key=lambda v: v[2]) - [0.0, 0.0, pads["ring"][2, 0]]
    left = stop_point(task, (a0, a0 + along)) + [0.0, 0.0, 0.04] - low
    tip = np.array([lay.x_m, lay.a_start_y_m - lay.b_gap_m, _top(task) + lay.b_lift_m])
    grip = tip - RIGHT_ROT[:, 2] * (c.length_m - task.spec.plan.grip_overlap_m)
    return [(left, LEFT_ROT), (grip - RIGHT_ROT @ pads["grip"], RIGHT_ROT)]


def slide_in(env, *, approach_steps: int = 30) -> Iterator[np.ndarray]:
    """Actions (62,) of the whole plan (see the module docstring)."""
    base = env.unwrapped
    task, d, m = base.task, base.data, base.model
    p, c = task.spec.plan, task.spec.card
    a = hold_start_grips(env)
    a[3:9], a[12:18] = mat_to_rot6d(LEFT_ROT), mat_to_rot6d(RIGHT_ROT)
    ee = base._ee_sites
    a_ends = task.a.ends(d)
    axis = np.r_[_unit(a_ends[1] - a_ends[0])[:2], 0.0]
    stop = stop_point(task, a_ends)
    # the points each hand is steered by: the left ring pad's lowest point, card B's tip
    refs = (lambda: _pads(env, "left", ("ring",)), lambda: task.b.ends(d)[1])

    def move(n: int, left=None, right=None) -> Iterator[np.ndarray]:
        """Reference points of the hands to ``left``/``right`` (None: hold) in n steps."""
        p0 = a[0:3].copy(), a[9:12].copy()
        for i in range(1, n + 1):
            for k, target in ((0, left), (1, right)):
                if target is not None:
                    a[9 * k : 9 * k + 3] = p0[k] + (target + offset[k] - p0[k]) * i / n
            yield a.copy()

    yield from move(10)  # the grip settles on B
    offset = [d.site_xpos[ee[k]] - refs[k]() for k in (0, 1)]  # EE minus reference point
    # the left fingertips come down on A; then B's tip is brought over A's -y end and down
    # on it
    yield from move(approach_steps, left=stop + [0.0, 0.0, 0.01])
    offset[0] = d.site_xpos[ee[0]] - refs[0]()
    yield from move(10, left=stop - [0.0, 0.0, p.hold_depth_m])
    top = _top(task)
    landing = a_ends[0] + axis * 0.012
    yield from move(approach_steps, right=np.r_[landing[:2], top + 0.005])
    yield from move(6, right=np.r_[landing[:2], top - p.push_depth_m])
    # slide B along +y; the left index and middle open as its tip comes up to them and
    # close on both cards once it is under both; the ring pad stops it, and the operator
    # pushes on to the plan's end
    index_y = float(np.dot(pad_low_point(m, d, m.geom("left_index_pad").id), axis))
    middle_y = float(np.dot(pad_low_point(m, d, m.geom("left_middle_pad").id), axis))
    start = a[9:12].copy()
    travel = float(np.dot(a_ends[0] + axis * p.push_to * c.length_m - landing, axis))
    n = max(1, int(np.ceil(travel / (p.push_speed_m_s * base.dt))))
    state, psi = "closed", 0.0
    for i in range(1, n + 1):
        a[9:12] = start + axis * travel * i / n
        b0, b1 = task.b.ends(d)
        if state != "shut":  # keep B along A: the wrist turns against B's yaw in the grip
            psi = float(np.clip(psi - _ALIGN_GAIN * _yaw(axis, b1 - b0), -_ALIGN_MAX, _ALIGN_MAX))
            a[12:18] = mat_to_rot6d(rz(psi) @ RIGHT_ROT)
        tip = float(np.dot(b1, axis))
        if state == "closed" and tip > index_y - 0.02:
            state = "open"
            yield from _ramp(a, 18, left_card_q(p.open_rad), 5)
        elif state == "open" and tip > middle_y + 0.005:
            state = "shut"
            yield from _ramp(a, 18, left_card_q(-p.close_rad), 5)
        yield a.copy()
    if state != "shut":
        yield from _ramp(a, 18, left_card_q(-p.close_rad), 5)
    # the operator squares B up: its tip is held by the left fingertips, so the grip is
    # moved across A to turn B about it onto A's line
    b0, b1 = task.b.ends(d)
    side = np.array([-axis[1], axis[0], 0.0])
    swing = side * float(np.linalg.norm((b1 - b0)[:2]) * np.sin(_yaw(axis, b1 - b0)))
    r0 = a[9:12].copy()
    for i in range(1, 11):
        a[9:12] = r0 + swing * i / 10
        yield a.copy()
    # the right hand lets go of B and backs off along it
    yield from _ramp(a, 40, grip_q(0.35), 8)
    yield from move(5)
    r0 = a[9:12].copy()
    for i in range(1, 21):
        a[9:12] = r0 + (-axis * 0.05 + [0.0, 0.0, 0.01]) * i / 20
        yield a.copy()


def _ramp(a: np.ndarray, at: int, q: np.ndarray, n: int) -> Iterator[np.ndarray]:
    """Actions that take a[at:at + 22] (one hand's joint targets) to ``q`` over ``n`` steps
    (updating ``a`` in place)."""
    q0 = a[at : at + 22].copy()
    for i in range(1, n + 1):
        a[at : at + 22] = q0 + (q - q0) * i / n
        yield a.copy()
