"""tools/unscrew_cap_seeds.py: a seed's drawn scene, radius bins, outcomes read back."""

import json
import sys

import numpy as np
import pytest

from tests.tools_module import TOOLS, load_tool

_ROOT = TOOLS.parent
seeds_tool = load_tool("unscrew_cap_seeds")


def test_seed_params_are_the_resets_draws_within_the_task_ranges():
    a = seeds_tool.seed_params([1_000_001, 1_000_000, 1_000_000])
    assert sorted(a) == [1_000_000, 1_000_001]
    assert a == seeds_tool.seed_params([1_000_000, 1_000_001])  # the same draws again
    for p in a.values():
        assert 0.92 * 33.0 <= p["radius_mm"] <= 1.08 * 33.0
        assert 130.0 <= p["x_mm"] <= 170.0 and -20.0 <= p["y_mm"] <= 20.0
        assert 0.8 <= p["friction"] <= 1.2
    assert a[1_000_000]["radius_mm"] != a[1_000_001]["radius_mm"]


def test_by_bin_counts_half_open_bins():
    r = np.array([30.5, 31.9, 32.0, 33.0, 35.6])
    ok = np.array([True, False, True, True, False])
    assert seeds_tool.by_bin(r, ok) == [(30.0, 32.0, 1, 2), (32.0, 34.0, 2, 2), (34.0, 36.0, 0, 1)]


def test_outcomes_from_a_result_and_a_collection(tmp_path):
    path = _ROOT / "leaderboards" / "results" / "expert.json"
    task = json.loads(path.read_text())["tasks"]["HACo/UnscrewCap-v0"]
    out = seeds_tool.result_outcomes(path)
    assert len(out) == len(task["episodes"]) and min(out) == 1_000_000
    assert sum(out.values()) == task["summary"]["successes"]
    (tmp_path / "meta").mkdir()
    attempts = [{"seed": 3, "success": False}, {"seed": 4, "success": True}]
    (tmp_path / "meta" / "collect_state.json").write_text(json.dumps({"attempts": attempts}))
    assert seeds_tool.dataset_outcomes(tmp_path) == {3: False, 4: True}
    with pytest.raises(SystemExit, match="collect_state"):
        seeds_tool.dataset_outcomes(tmp_path / "meta")


def test_main_prints_bins_and_correlations(monkeypatch, capsys):
    results = _ROOT / "leaderboards" / "results"
    argv = ["unscrew_cap_seeds.py", str(results / "expert.json"), str(results / "haco.json")]
    monkeypatch.setattr(sys, "argv", argv)
    seeds_tool.main()
    text = capsys.readouterr().out
    m = json.loads((results / "expert.json").read_text())["tasks"]["HACo/UnscrewCap-v0"]["summary"]
    assert f"expert.json: {m['successes']}/{m['episodes']};  by radius: 30-32 mm" in text
    assert "20 seeds in all 2 results" in text and "radius_mm" in text
