"""InsertCard in the full scene: every failure from a physical action, success reachable by
the scripted expert (and the force-blind one creasing the card), reset randomisation, and
the grasp constants recomputed from the hand's geometry."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.expert.motions import hold_start_grips
from haco_bench.sim import constants as C
from tests.stepping import rollout, run

TASK = "insert_card"  # the `env` fixture (tests/conftest.py) makes this task's env


def test_holding_still_is_neither_success_nor_failure(env):
    info = run(env, hold_start_grips(env), 40)
    assert info["failure"] is None and not info["success"]
    assert info["task/right_touches_b"] == 1.0  # B stays in the scissor grip
    assert info["task/crease_deg"] == 0.0


def test_pushing_on_past_the_stop_creases_the_card(env):
    """The force-blind plan: B's tip stopped by the left ring pad and clamped by the closed
    left fingertips, the right hand pushes on and B buckles between the hands."""
    info = rollout(env, "expert-nominal", seed=3)
    assert info["failure"] == "crease", info
    assert info["task/crease_deg"] > env.task.spec.limits.crease_deg


def test_expert_inserts_the_card_and_the_left_hand_holds_both(env):
    info = rollout(env, "expert", seed=3)
    assert info["success"], info
    lim = env.task.spec.limits
    assert info["task/inserted"] >= lim.inserted and info["task/yaw_deg"] < lim.align_deg
    assert info["task/crease_deg"] == 0.0 and info["task/right_touches_b"] == 0.0


def test_grip_opened_in_the_air_drops_the_card(env):
    from haco_bench.sim.poses import grip_q

    a = hold_start_grips(env)
    a[40:62] = grip_q(0.35)
    info = run(env, a, 40)
    assert info["failure"] == "drop"
    assert info["task/b_loose_s"] >= env.task.spec.limits.drop_hold_s


def test_card_a_shoved_along_the_table_drops(env):
    t, d = env.task, env.data

    def shove():
        d.xfrc_applied[t.a.strips, :3] = [0.0, 0.0, 0.0]
        d.xfrc_applied[t.a.strips[5], :3] = [0.5, 0.0, 0.0]  # over the table's friction

    info = run(env, hold_start_grips(env), 60, shove)
    assert info["failure"] == "drop"
    assert info["task/a_moved_m"] > t.spec.limits.drop_distance_m


def test_reset_randomises_the_cards(env):
    t, m, d = env.task, env.model, env.data
    a0, b0, mu0 = t.a.ends(d)[0].copy(), t.b.ends(d)[0].copy(), m.geom_friction[t.a.geoms[0], 0]
    env.reset(seed=1)
    assert not np.allclose(t.a.ends(d)[0], a0) and not np.allclose(t.b.ends(d)[0], b0)
    assert m.geom_friction[t.a.geoms[0], 0] != mu0
    env.reset(seed=0)
    np.testing.assert_array_equal(t.a.ends(d)[0], a0)
    np.testing.assert_array_equal(t.b.ends(d)[0], b0)


def _pad_gap(m, d, adr, spread) -> float:
    from haco_bench.sim.poses import grip_q

    d.qpos[adr] = grip_q(spread)
    mujoco.mj_kinematics(m, d)
    pads = [m.geom(f"right_{f}_pad").id for f in ("index", "middle")]
    return mujoco.mj_geomDistance(m, d, pads[0], pads[1], 0.1, None)


def test_grip_touch_is_where_the_pads_meet_a_card(env):
    """GRIP_TOUCH: the scissor spread at which the right index and middle pads are one
    card (its contact thickness) apart, recomputed by bisection."""
    from haco_bench.sim.poses import GRIP_TOUCH

    m, d = env.model, env.data
    adr = np.array([m.joint(f"right_{j}").qposadr[0] for j in C.HAND_JOINTS])
    t = env.task.spec.card.contact_thickness_m
    lo, hi = -0.1, 0.1  # gap(lo) < t < gap(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _pad_gap(m, d, adr, mid) < t else (lo, mid)
    assert lo == pytest.approx(GRIP_TOUCH, abs=0.002)


def test_mcp_levels_put_the_left_pads_on_one_plane(env):
    """MCP_LEVEL: with the left hand in CARD_LEFT_ROT (its start pose), each finger's pad at
    MCP_PRESS + its level is as low as the index pad (recomputed by bisection)."""
    from haco_bench.expert.plans.insert_card import pad_low_point
    from haco_bench.sim.poses import MCP_LEVEL, MCP_PRESS

    m, d = env.model, env.data
    adr = np.array([m.joint(f"left_{j}").qposadr[0] for j in C.HAND_JOINTS])
    mcp = (5, 9, 13, 18)

    def low(finger: int, flex: float) -> float:
        q = np.zeros(22)
        q[mcp[finger]] = flex
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        return pad_low_point(m, d, m.geom(f"left_{C.DIGITS[finger + 1]}_pad").id)[2]

    target = low(0, MCP_PRESS)
    for k in range(1, 4):
        lo, hi = MCP_PRESS - 0.1, MCP_PRESS + 0.2  # low() falls as the MCP flexes
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if low(k, mid) > target else (lo, mid)
        assert lo - MCP_PRESS == pytest.approx(MCP_LEVEL[k], abs=0.003), k
