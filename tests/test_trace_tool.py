"""tools/trace_unscrew_cap.py: press segmentation and an expert episode's summary."""

import numpy as np

from tests.tools_module import load_tool

trace_tool = load_tool("trace_unscrew_cap")


def test_segments_bridge_short_gaps_only():
    flags = np.array([0, 1, 1, 0, 0, 1, 0, 0, 0, 1, 1], bool)
    assert trace_tool.segments(flags, 2) == [(1, 5), (9, 10)]
    assert trace_tool.segments(flags, 0) == [(1, 2), (5, 5), (9, 10)]
    assert trace_tool.segments(np.zeros(4, bool), 2) == []


def test_expert_trace_has_threaded_presses_one_free_sweep_and_one_lift():
    out = trace_tool.trace("expert", 500_000, None, image_size=32, every=0)  # validation
    assert out["success"] and out["failure"] is None
    release = out["release"]
    presses = out["presses"]
    threaded = [p for p in presses if p["threaded"]]
    free = [p for p in presses if not p["threaded"] and p["steps"][0] > release]
    assert len(threaded) >= 5 and all(p["steps"][0] <= release for p in threaded)
    assert free, "the expert makes a free sweep after the release"
    # the free sweep presses lower than the early threaded ones: the cue the policy learns
    early = min(p["ee_z"] for p in threaded[:3])
    assert free[0]["ee_z"] < early - 0.002
    brace = out["brace"]  # both left pads hold the ring's edge, and the bottle stays put
    assert brace["loaded"] > 0.9 and abs(brace["yaw_drift_deg"]) < 10.0
    assert all(abs(r - brace["wall_radius_mm"]) < 4.0 for r in brace["pad_axis_mm"])
    lifts = out["lifts"]  # the scissor lift, after the release (a pad may lose touch briefly)
    assert lifts and all(not lift["threaded"] and lift["steps"][0] > release for lift in lifts)
    assert all(lift["lowest_pad_mm"] < 5.0 and lift["max_off_mm"] < 5.0 for lift in lifts)


def test_lift_step_is_the_first_scissor_spread_of_a_chunk():
    chunk = np.zeros((40, 62), np.float32)
    assert trace_tool.lift_step(chunk) is None
    chunk[17:, trace_tool.AA_INDEX] = -0.3  # the index finger spreads from step 17 on
    chunk[5, trace_tool.AA_MIDDLE] = -0.3  # the middle finger alone is no spread
    assert trace_tool.lift_step(chunk) == 17
