"""tools/swap_probe.py: which frames it probes and which observations it asks about."""

import numpy as np

from tests.tools_module import load_tool

probe = load_tool("swap_probe")


def test_loose_presses_are_pressing_steps_after_the_release():
    steps = [
        {"threaded": True, "press": 3.0, "psi": 2.0},  # the thread still holds
        {"threaded": False, "press": 0.5, "psi": 2.0},  # not pressing
        {"threaded": False, "press": 2.0, "psi": 1.0},  # pressing, early in the sweep
        {"threaded": False, "press": 2.0, "psi": 2.5},
    ]
    assert probe.loose_presses(steps, probe.LATE_RAD) == [3]
    assert probe.loose_presses(steps, None) == [2, 3]
    assert probe.loose_presses(steps, (0.0, 1.2)) == [2]


def test_variants_swap_one_block_each():
    keys = [
        "images/ego",
        "images/right_wrist",
        "state",
        "tactile/wrench",
        "torque",
        "masks/tactile",
    ]
    own = {k: np.zeros(2) for k in keys}
    expert = {k: np.ones(2) for k in keys}
    out = probe.variants(own, expert)
    assert set(out) == {"own", "expert", "images", "state", "haptics", "tactile/wrench", "torque"}
    taken = {name: sorted(k for k, v in obs.items() if v[0] == 1) for name, obs in out.items()}
    assert taken["own"] == [] and taken["expert"] == sorted(keys)
    assert taken["images"] == ["images/ego", "images/right_wrist"]
    assert taken["haptics"] == ["masks/tactile", "tactile/wrench", "torque"]
    assert taken["torque"] == ["torque"] and taken["state"] == ["state"]
    assert own["state"][0] == 0  # the policy's own observation is not touched


def test_pad_forces_are_the_latest_force_magnitudes():
    wrench = np.zeros((10, 9, 6), np.float32)
    wrench[6, -1, :3] = [3.0, 4.0, 0.0]
    wrench[6, 0, :3] = [9.0, 9.0, 9.0]  # an older reading
    f = probe.pad_forces({"tactile/wrench": wrench})
    assert f.shape == (10,) and f[6] == 5.0 and f.sum() == 5.0
