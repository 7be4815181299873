"""OpenBook in the full scene: every failure from a physical action, success reachable by
the scripted expert (and the force-blind one crumpling the pages), reset randomisation."""

from __future__ import annotations

import numpy as np

from haco_bench.expert.motions import hold_start_grips
from tests.stepping import rollout, run

TASK = "open_book"  # the `env` fixture (tests/conftest.py) makes this task's env


def test_holding_still_is_neither_success_nor_failure(env):
    info = run(env, hold_start_grips(env), 30)
    assert info["failure"] is None and not info["success"]
    assert info["task/flat_plates"] == env.task.spec.book.blocks + 1
    assert info["task/max_hinge_load_n"] < 0.5


def test_thumb_pressed_into_the_fore_edge_crumples_the_pages(env):
    """The thumb driven 1 cm into the fore-edge (the plan's approach, deeper)."""
    from haco_bench.expert.plans.open_book import thumb_turn

    info = {}
    for action in thumb_turn(env, height_m=0.009, depth_m=0.01, turn_deg=5.0):
        _, _, terminated, _, info = env.step(action)
        if terminated:
            break
    assert info["failure"] == "crumple"
    assert info["task/hand_page_force_n"] > env.task.spec.limits.crumple_force_n


def test_a_block_wrenched_away_from_the_spine_tears(env):
    t, d = env.task, env.data
    block = t.physics.plates[4]

    def wrench():
        d.xfrc_applied[block, :3] = [0.0, -5.0, 0.0]

    info = run(env, hold_start_grips(env), 20, wrench)
    assert info["failure"] == "tear"
    assert info["task/max_hinge_load_n"] > t.spec.limits.tear_force_n


def test_book_shoved_along_drops(env):
    t, d = env.task, env.data

    def shove():
        d.xfrc_applied[t.book, :3] = [6.0, 0.0, 0.0]  # along the spine, twice the friction

    info = run(env, hold_start_grips(env), 60, shove)
    assert info["failure"] == "drop"


def test_expert_opens_the_book_and_nominal_crumples_the_pages(env):
    info = rollout(env, "expert", seed=3)
    assert info["success"], info
    k = info["task/section_plates"]
    assert 2 <= k <= env.task.spec.book.blocks - 1 and info["task/held_open"] == 1.0
    nominal = rollout(env, "expert-nominal", seed=3)
    assert nominal["failure"] == "crumple", nominal


def test_reset_randomises_the_book(env):
    t, m, d = env.task, env.model, env.data
    pos0, mass0 = d.xpos[t.book].copy(), m.body_mass[t.physics.plates[0]]
    env.reset(seed=1)
    assert not np.allclose(d.xpos[t.book], pos0)
    assert m.body_mass[t.physics.plates[0]] != mass0
    assert np.all(np.abs(t.physics.angles_deg(d)) < 0.5)
