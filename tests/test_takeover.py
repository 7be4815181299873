"""Expert takeover (DAgger-style collection): the expert resumes from another controller's
states and finishes the task; only its steps are recorded."""

from __future__ import annotations

import numpy as np
import pytest

from haco_bench.collect import TakeoverRule, record_takeover


def test_rule_is_seeded_and_checked():
    assert TakeoverRule().draw(7) is None  # no early takeovers by default
    rule = TakeoverRule(early_share=0.3)
    assert rule.draw(7) == rule.draw(7)
    early = [e for e in map(rule.draw, range(400)) if e is not None]
    assert 0.2 < len(early) / 400 < 0.4 and all(150 <= e <= 900 for e in early)
    with pytest.raises(ValueError, match="early_share"):
        TakeoverRule(early_share=1.5)
    with pytest.raises(ValueError, match="step counts"):
        TakeoverRule(early_steps=(300, 200))
    with pytest.raises(ValueError, match="press detection"):
        TakeoverRule(hand="middle")


def test_expert_resumes_mid_turn():
    """Driven by the expert itself until step 300, in the middle of a sweep, a fresh
    expert takes over, rises, re-centres and finishes the turning and the lift."""
    mid = TakeoverRule(early_share=1.0, early_steps=(300, 300))
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=mid)
    assert meta["takeover_step"] == 300 and meta["released_at"] is None
    assert meta["success"] and not meta["lift_now"], meta
    assert meta["steps"] == len(frames) > 300  # the rest of the turning, then the lift
    assert {"action", "action.nominal", "observation.state_next"} <= set(frames[0])


def test_takeover_at_the_end_of_the_free_sweep_lifts_at_once():
    """The driving expert's first press that began with the thread out is its free sweep;
    when it ends, the taking-over expert lifts the cap off without another sweep. Taking
    over at the release instead (after_max 0), it sweeps the loose cap once first."""
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert")
    assert meta["success"] and meta["lift_now"], meta
    assert meta["takeover_step"] > meta["released_at"] + 60  # a whole sweep in between
    assert len(frames) < 100  # the scissor lift alone: 41 steps to the grasp, then up
    hand = np.stack([f["action.nominal"][40:62] for f in frames])
    assert hand[:20, 10].max() == pytest.approx(0.22)  # the middle finger spreads at once

    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert",
                                   rule=TakeoverRule(after_max=0))  # fmt: skip
    assert meta["success"] and not meta["lift_now"], meta
    assert meta["takeover_step"] == meta["released_at"]
    assert len(frames) > 120  # approach, a free sweep (75 steps), the lift


def test_takeover_early_in_the_free_sweep_finishes_it_then_lifts():
    """at_press_start: 10 steps into the driving expert's free sweep the expert takes
    over, turns on to the sweep's end without lifting the hand off the cap, and lifts."""
    rule = TakeoverRule(at_press_start=True)
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=rule)
    assert meta["success"] and meta["lift_now"], meta
    late = record_takeover("unscrew_cap", 3, cameras=(), policy="expert")[1]["takeover_step"]
    assert meta["released_at"] < meta["takeover_step"] < late
    yaw = [f["action.nominal"][12:18] for f in frames]
    assert not np.allclose(yaw[0], yaw[10])  # the wrist goes on turning first
    hand = np.stack([f["action.nominal"][40:62] for f in frames])
    assert hand[:10, 10].max() < 0.1 < hand[:, 10].max()  # the spread comes after


def test_a_policy_that_ends_the_episode_records_nothing():
    never = TakeoverRule(after_max=10_000, press_n=1000.0)
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=never)
    assert frames == [] and meta["takeover_step"] is None and not meta["success"]
    assert meta["failure"] == "policy ended the episode: success"


def test_bad_takeover_arguments():
    with pytest.raises(ValueError, match="without action noise"):
        record_takeover("unscrew_cap", 0, cameras=(), policy="expert", noise=(0.001, 0.0))
    with pytest.raises(ValueError, match="needs the policy"):
        record_takeover("unscrew_cap", 0, cameras=())
