"""Expert takeover (DAgger-style collection): the expert resumes from another controller's
states and finishes the task; only its steps are recorded."""

from __future__ import annotations

import numpy as np
import pytest

from haco_bench.expert.takeover import TakeoverRule, record_takeover


def test_rule_is_seeded_and_checked():
    rule = TakeoverRule()
    assert rule.draw(7) == rule.draw(7)
    draws = [rule.draw(s) for s in range(400)]
    early = [e for e, _ in draws if e is not None]
    assert 0.2 < len(early) / len(draws) < 0.4  # early_share 0.3
    assert all(150 <= e <= 900 for e in early)
    assert all(0 <= d <= 200 for _, d in draws)
    assert len({d for _, d in draws}) > 50
    with pytest.raises(ValueError, match="early_share"):
        TakeoverRule(early_share=1.5)
    with pytest.raises(ValueError, match="step counts"):
        TakeoverRule(early_steps=(300, 200))


def test_expert_resumes_mid_turn_and_lifts_at_once_after_the_release():
    """Driven by the expert itself until step 300, in the middle of a sweep, a fresh
    expert takes over, rises, re-centres and finishes; taking over at the release, it
    lifts the cap off without another sweep."""
    mid = TakeoverRule(early_share=1.0, early_steps=(300, 300))
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=mid)
    assert meta["takeover_step"] == 300 and meta["released_at"] is None
    assert meta["success"], meta
    assert meta["steps"] == len(frames) > 300  # the rest of the turning, then the lift
    assert {"action", "action.nominal", "observation.state_next"} <= set(frames[0])

    at_release = TakeoverRule(early_share=0.0, after_max=0)
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=at_release)
    assert meta["success"], meta
    assert meta["takeover_step"] == meta["released_at"] is not None
    # the scissor lift alone: 8 + 8 + 15 + 10 steps to the grasp, then the lift
    assert len(frames) < 120
    hand = np.stack([f["action.nominal"][40:62] for f in frames])
    assert hand[:, 10].max() == pytest.approx(0.22)  # the middle finger spreads at once


def test_a_policy_that_ends_the_episode_records_nothing():
    rule = TakeoverRule(early_share=0.0, after_max=10_000)
    assert rule.draw(3)[1] > 300  # the expert lifts the cap well before that delay is up
    frames, meta = record_takeover("unscrew_cap", 3, cameras=(), policy="expert", rule=rule)
    assert frames == [] and meta["takeover_step"] is None and not meta["success"]
    assert meta["failure"] == "policy ended the episode: success"


def test_bad_takeover_arguments():
    with pytest.raises(ValueError, match="without action noise"):
        record_takeover("unscrew_cap", 0, cameras=(), policy="expert", noise=(0.001, 0.0))
    with pytest.raises(ValueError, match="needs the policy"):
        record_takeover("unscrew_cap", 0, cameras=())
