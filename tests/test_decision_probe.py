"""tools/decision_probe.py: where an UnscrewCap demonstration's sweeps end and its lift begins."""

import numpy as np

from tests.tools_module import load_tool

probe = load_tool("decision_probe")


def test_sweep_ends_are_the_rises_of_the_pressing_hand_before_the_lift():
    nominal = np.zeros((300, 62), np.float32)
    nominal[:, probe.RIGHT_Z] = 1.10  # above the cap
    for a, b in ((30, 70), (100, 140), (170, 210)):
        nominal[a:b, probe.RIGHT_Z] = 1.04  # a press-and-turn sweep
    right_hand = probe.ACTION_SLICES["right_hand_q"]
    nominal[10:, right_hand.start] = 0.2  # the grasp at the start is not the lift
    nominal[210:, right_hand.start] = 0.6  # the scissor opens: the lift, from frame 210
    ends, lift = probe.sweep_ends(nominal)
    assert lift == 210 and ends == [70, 140, 210]  # the last sweep ends with the lift
