"""InsertCard's card on its own (no robot): a card of strips on yielding hinges bends as
a beam does under a tip load, springs back from a gentle push, keeps a crease from a hard
one, and lies flat on the table."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.sim.robot import TABLE_Z
from haco_bench.sim.scene import new_spec
from haco_bench.tasks.insert_card import CardPhysics, InsertCardSpec, bending_stiffness, hinge_yield
from haco_bench.tasks.spec import load_spec

SPEC = load_spec(InsertCardSpec, "insert_card")


def clamped():
    """A card clamped by its first strip, level, 20 cm over the table."""
    ms = new_spec(with_hands=False)
    card = CardPhysics(SPEC.card, "card", bit=8)
    card.build(ms.worldbody, pos=(0.1, 0.0, TABLE_Z + 0.2), free=False)
    m = ms.compile()
    d = mujoco.MjData(m)
    card.bind(m)
    return card, m, d


def tip_point(card, m, d) -> np.ndarray:
    last = card.strips[-1]
    return d.xpos[last] + d.xmat[last].reshape(3, 3) @ [card.card.length_m / card.card.strips, 0, 0]


def settle_with_tip_force(card, m, d, force, seconds=1.0):
    for _ in range(round(seconds / m.opt.timestep)):
        d.qfrc_applied[:] = 0.0
        if force:
            mujoco.mj_applyFT(m, d, np.array([0.0, 0.0, -force]), np.zeros(3),
                              tip_point(card, m, d), int(card.strips[-1]), d.qfrc_applied)  # fmt: skip
        mujoco.mj_step(m, d)


def test_tip_deflection_matches_beam_theory():
    card, m, d = clamped()
    c = SPEC.card
    gravity = m.opt.gravity.copy()
    m.opt.gravity[:] = 0.0
    mujoco.mj_forward(m, d)
    z0 = tip_point(card, m, d)[2]
    force = 0.002  # 2 mN: elastic
    settle_with_tip_force(card, m, d, force)
    sag = z0 - tip_point(card, m, d)[2]
    span = c.length_m * (1 - 1 / c.strips)  # from the clamped strip's hinge to the tip
    theory = force * span**3 / (3 * bending_stiffness(c))
    assert sag == pytest.approx(theory, rel=0.2)
    assert card.crease_deg(m, d) < 0.1
    m.opt.gravity[:] = gravity


def test_gentle_push_springs_back_hard_push_creases():
    card, m, d = clamped()
    settle_with_tip_force(card, m, d, 0.005)
    settle_with_tip_force(card, m, d, 0.0)
    assert card.crease_deg(m, d) < 1.0
    assert np.all(np.abs(card.bend_deg(d)) < 2.0)
    # a hard push at the tip bends the hinge by the clamp past its yield
    settle_with_tip_force(card, m, d, 0.8)
    assert np.degrees(hinge_yield(SPEC.card)) < np.abs(card.bend_deg(d)).max()
    settle_with_tip_force(card, m, d, 0.0)
    assert card.crease_deg(m, d) > 5.0  # the card stays bent: a crease
    assert np.abs(card.bend_deg(d)).max() > 5.0


def test_free_card_lies_flat_on_the_table():
    ms = new_spec(with_hands=False)
    card = CardPhysics(SPEC.card, "card", bit=8)
    card.build(ms.worldbody, pos=(0.1, 0.0, TABLE_Z + 0.002))
    m = ms.compile()
    d = mujoco.MjData(m)
    card.bind(m)
    for _ in range(1000):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    assert np.abs(card.bend_deg(d)).max() < 1.0 and card.crease_deg(m, d) < 0.1
    z = d.xpos[card.strips, 2]
    assert np.all(np.abs(z - TABLE_Z - SPEC.card.thickness_m / 2) < 1e-3)
