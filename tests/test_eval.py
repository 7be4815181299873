"""haco-bench evaluate / leaderboard: seeds, parallelism, bad input, artifacts, resume."""

from __future__ import annotations

import json
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from haco_bench import kernels
from haco_bench.cli import main
from haco_bench.errors import UnknownTask
from haco_bench.eval import (
    EvalError,
    ResultError,
    evaluate,
    leaderboard,
    load_result,
    wilson_interval,
)
from haco_bench.eval.metrics import summarize
from haco_bench.eval.runner import code_files, code_sha256

REPO = Path(__file__).resolve().parents[1]
STEPS = 12  # short episodes: every test here is about the machinery, not the task


def _eval(tmp_path, policy="tests.fake_policies:hold", **kw):
    kw = {"episodes": 2, "max_steps": STEPS, "progress": False, "workers": 1} | kw
    return evaluate(policy, "UnscrewCap-v0", out=tmp_path / "r.json", **kw)


def _rows(result):
    return [
        {k: v for k, v in row.items() if k != "wall_s"}
        for task in result["tasks"].values()
        for row in task["episodes"]
    ]


def test_wilson_interval_known_values():
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=1e-4)
    assert wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)
    assert wilson_interval(10, 20) == pytest.approx((0.2993, 0.7007), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_eval_seeds_rows_and_provenance(tmp_path):
    res = _eval(tmp_path, policy="random", episodes=3)
    task = res["tasks"]["HACo/UnscrewCap-v0"]
    assert task["seeds"] == [1_000_000, 1_000_002]  # the spec's eval seeds, not collect's 0..
    assert [r["seed"] for r in task["episodes"]] == [1_000_000, 1_000_001, 1_000_002]
    s = task["summary"]
    assert s["episodes"] == 3 and s["successes"] + sum(s["failures"].values()) == 3
    assert s["ci95"] == pytest.approx(list(wilson_interval(s["successes"], 3)), abs=1e-4)
    p = res["provenance"]
    for key in ("git", "versions", "cpu", "cpu_count", "kernels", "date", "command", "policy_checksum"):  # fmt: skip
        assert key in p
    assert p["kernels"] == kernels.state()  # the pins this process runs under (conftest)
    assert set(p["versions"]) >= {"python", "mujoco", "gymnasium", "torch", "numpy", "haco-bench"}
    assert p["policy_checksum"].startswith("sha256:") and res["settings"]["images"] is False
    assert load_result(tmp_path / "r.json")["tasks"].keys() == res["tasks"].keys()
    # random episodes differ from each other (seeded per episode), but reruns do not
    again = _eval(tmp_path / "b", policy="random", episodes=3)
    assert _rows(again) == _rows(res)


def test_results_are_the_same_whatever_the_number_of_workers(tmp_path):
    one = _eval(tmp_path / "1", policy="expert", episodes=3, max_steps=40)
    two = _eval(tmp_path / "2", policy="expert", episodes=3, max_steps=40, workers=2)
    assert _rows(one) == _rows(two)
    assert one["tasks"]["HACo/UnscrewCap-v0"]["summary"]["mean_force_n"] > 0  # it touched


@pytest.mark.parametrize(
    ("factory", "error"),
    [
        ("tests.fake_policies:nan_at_3", "non-finite values (NaN/inf) at indices [5]"),
        ("tests.fake_policies:wrong_shape", "shape (40,), expected (62,)"),
        ("tests.fake_policies:raises_in_act", "RuntimeError: policy exploded"),
    ],
)
def test_policy_faults_end_the_episode_as_policy_error(tmp_path, factory, error):
    res = _eval(tmp_path, policy=factory)
    rows = res["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    assert [r["failure"] for r in rows] == ["policy_error", "policy_error"]  # both ran
    assert all(error in r["error"] and r["failure_step"] == 2 for r in rows)
    assert res["tasks"]["HACo/UnscrewCap-v0"]["summary"]["failures"] == {"policy_error": 2}


def test_a_good_factory_gets_only_the_spaces_it_asks_for(tmp_path):
    res = _eval(tmp_path, policy="tests.fake_policies:needs_spaces", episodes=1)
    row = res["tasks"]["HACo/UnscrewCap-v0"]["episodes"][0]
    assert row["failure"] == "timeout" and row["steps"] == STEPS and row["error"] is None


def _checkpoint(root: Path, config: str | None, weights: bool = True) -> str:
    root.mkdir(parents=True)
    if config is not None:
        (root / "config.json").write_text(config)
    if weights:
        (root / "model.safetensors").write_bytes(b"\0" * 16)
    return str(root)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("tests.fake_policies:raises_at_load", "RuntimeError: weights not found"),
        ("no_such_module:make", "cannot import policy factory"),
        ("./no/such/checkpoint", "no checkpoint directory"),
        ("CKPT_NO_CONFIG", "lacks config.json"),
        ("CKPT_BAD_JSON", "config.json is not valid JSON"),
        ("CKPT_UNKNOWN", "names policy 'act'"),
        ("CKPT_NO_WEIGHTS", "lacks model.safetensors"),
    ],
)
def test_policies_that_cannot_load_stop_the_run_before_it_starts(tmp_path, spec, message):
    ckpt = {
        "CKPT_NO_CONFIG": lambda: _checkpoint(tmp_path / "c", None),
        "CKPT_BAD_JSON": lambda: _checkpoint(tmp_path / "c", "{not json"),
        "CKPT_UNKNOWN": lambda: _checkpoint(tmp_path / "c", '{"policy": "act"}'),
        "CKPT_NO_WEIGHTS": lambda: _checkpoint(tmp_path / "c", '{"policy": "haco"}', False),
    }
    spec = ckpt[spec]() if spec in ckpt else spec
    with pytest.raises(EvalError, match=re.escape(message)) as err:
        _eval(tmp_path, policy=spec)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "r.json.partial.jsonl").exists()


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(UnknownTask, match="unknown task 'NoSuchTask-v0'"):
        evaluate("random", "NoSuchTask-v0", out=tmp_path / "r.json", progress=False)
    with pytest.raises(EvalError, match="50 eval seeds"):
        evaluate("random", "UnscrewCap-v0", episodes=51, out=tmp_path / "r.json")
    with pytest.raises(EvalError, match="--workers must be a positive integer"):
        evaluate("random", "UnscrewCap-v0", workers=0, out=tmp_path / "r.json")
    with pytest.raises(EvalError, match="--device must be cpu or cuda"):
        evaluate("random", "UnscrewCap-v0", device="tpu", out=tmp_path / "r.json")
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(EvalError, match="sees no CUDA device"):
            evaluate("random", "UnscrewCap-v0", device="cuda", out=tmp_path / "r.json")
    assert main(["evaluate", "--policy", "random", "--task", "Nope-v0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("haco-bench: error: unknown task") and "\n" not in err
    assert main(["evaluate", "--policy", "nope", "--task", "UnscrewCap-v0"]) == 2
    assert "unknown policy 'nope'" in capsys.readouterr().err
    with pytest.raises(EvalError, match="apply to checkpoint directories only, not 'random'"):
        evaluate("random", "UnscrewCap-v0", inference={"noise_scale": 0.5}, out=tmp_path / "r.json")
    with pytest.raises(EvalError, match="--inference noise_scale=nan: expected a setting name"):
        evaluate("random", "UnscrewCap-v0", inference={"noise_scale": float("nan")})
    for bad in ("noise_scale", "=1", "noise_scale=half"):
        assert main(["evaluate", "--policy", "random", "--inference", bad]) == 2
        assert f"--inference wants NAME=NUMBER, got '{bad}'" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--help"])
    assert exit_.value.code == 0 and "--video K" in capsys.readouterr().out


def test_video_and_plots_are_written_and_decodable(tmp_path):
    import imageio.v3 as iio

    res = _eval(tmp_path, policy="tests.fake_policies:nan_at_3", video=1, plots=True, max_steps=8)
    rows = res["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    assert set(rows[0]["artifacts"]) == {"video", "plot"} and set(rows[1]["artifacts"]) == {"plot"}
    video = tmp_path / rows[0]["artifacts"]["video"]
    frames = iio.imread(video, plugin="pyav")
    assert frames.shape[0] >= 11 and frames.shape[2] == 3 * 160  # start + a second of outcome
    band = frames[-1][70:90].astype(int)  # the red failure banner across the mosaic
    assert (band[..., 0] - band[..., 1]).mean() > 80
    assert (frames[0][70:90, ..., 0].astype(int) - frames[0][70:90, ..., 1]).mean() < 40
    for r in rows:
        png = iio.imread(tmp_path / r["artifacts"]["plot"])
        assert png.ndim == 3 and png.shape[0] > 300
    assert not list(tmp_path.rglob("*.tmp"))


def test_interrupted_runs_resume_and_mismatched_ones_refuse(tmp_path):
    first = _eval(tmp_path, policy="random", episodes=3)
    rows = first["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    header = {
        "format": 1,
        "policy": "random",
        "checksum": first["policy"]["checksum"],
        "tasks": ["HACo/UnscrewCap-v0"],
        "settings": {k: first["settings"][k] for k in (
            "episodes", "seed", "images", "image_size", "max_steps", "device", "video", "plots")},
        "kernels": kernels.state()["env"],
    }  # fmt: skip
    partial = tmp_path / "r.json.partial.jsonl"
    marked = rows[0] | {"wall_s": 1234.5}
    partial.write_text(json.dumps(header) + "\n" + json.dumps(marked) + "\n" + '{"task": "cut')
    res = _eval(tmp_path, policy="random", episodes=3)
    again = res["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    assert again[0]["wall_s"] == 1234.5  # kept, not rerun
    assert _rows(res) == _rows(first) and not partial.exists()
    for other in ({"policy": "expert"}, {"kernels": {"MKL_CBWR": "COMPATIBLE"}}):
        # other settings, or rows made under other CPU kernels, never join this file
        partial.write_text(json.dumps(header | other) + "\n")
        with pytest.raises(EvalError, match="interrupted evaluation with other settings"):
            _eval(tmp_path, policy="random", episodes=3)


DOC_FACTORY = re.compile(r"```python\n(# my_policy\.py.*?)```", re.S)


def test_the_documented_lerobot_wrapper_runs_on_a_fake_policy(tmp_path, monkeypatch):
    """docs/lerobot.md's in-process LeRobot example, verbatim, with a fake `lerobot` package."""
    from tests import fake_policies

    code = DOC_FACTORY.search((REPO / "docs" / "lerobot.md").read_text()).group(1)
    (tmp_path / "my_policy.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    made = []

    class ACTPolicy:
        @classmethod
        def from_pretrained(cls, path):
            made.append(fake_policies.FakeLeRobotPolicy())
            return made[-1]

    names = ["lerobot", "lerobot.policies", "lerobot.policies.act", "lerobot.policies.act.modeling_act"]  # fmt: skip
    for name in names:
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    sys.modules[names[-1]].ACTPolicy = ACTPolicy
    res = _eval(tmp_path, policy="my_policy:make", episodes=1, images=True, image_size=32)
    row = res["tasks"]["HACo/UnscrewCap-v0"]["episodes"][0]
    assert row["error"] is None and row["steps"] == STEPS
    batch = made[-1].batches[-1]
    assert batch["observation.images.ego"].shape == (1, 3, 32, 32)
    assert float(batch["observation.images.ego"].max()) <= 1.0


def _result_copy(tmp_path, src: dict, name: str, key: str = "spec_sha256", **changes) -> None:
    tmp_path.mkdir(parents=True, exist_ok=True)
    r = json.loads(json.dumps(src))
    r["policy"]["name"] = name
    for env_id, sha in changes.items():
        r["tasks"][env_id][key] = sha
    (tmp_path / f"{name}.json").write_text(json.dumps(r))


def test_leaderboard_marks_changed_specs_and_refuses_corrupt_results(tmp_path):
    res = _eval(tmp_path / "run", policy="random", episodes=2)
    results = tmp_path / "lb" / "results"
    _result_copy(results, res, "fresh")
    _result_copy(results, res, "stale", **{"HACo/UnscrewCap-v0": "sha256:old"})
    _result_copy(results, res, "recoded", "code_sha256", **{"HACo/UnscrewCap-v0": "sha256:old"})
    page = leaderboard.render(results)
    assert re.search(r"\| fresh \[\d\] \| \d/2 \|", page)
    assert re.search(r"\| stale \[\d\] \| \d/2 ‡ \|", page)
    assert re.search(r"\| recoded \[\d\] \| \d/2 ‡ \|", page)  # the task's code changed
    assert (
        "## Provenance" in page
        and res["provenance"]["git"]["sha"] is None
        or page.count("git ") >= 2
    )
    assert leaderboard.render(results) == page  # deterministic
    (results / "broken.json").write_text(
        '{"schema": "haco-bench/eval-result", "schema_version": 7}'
    )
    with pytest.raises(ResultError, match="schema_version 7"):
        leaderboard.render(results)


@pytest.mark.slow  # a local Ray instance takes ~30 s to start and stop
def test_ray_backend_gives_the_same_rows(tmp_path):
    pytest.importorskip("ray")
    import ray

    proc = _eval(tmp_path / "p", policy="random", episodes=2)
    try:
        via_ray = _eval(tmp_path / "r", policy="random", episodes=2, backend="ray", workers=2)
    finally:
        ray.shutdown()
    assert _rows(via_ray) == _rows(proc) and via_ray["settings"]["backend"] == "ray"


def test_ray_backend_without_ray_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(EvalError, match=r"needs Ray: pip install 'haco-bench\[ray\]'"):
        _eval(tmp_path, policy="random", backend="ray")


def test_committed_leaderboard_is_what_the_committed_results_give():
    root = REPO / "leaderboards"
    assert list((root / "results").glob("*.json")), "no committed results"
    assert (root / "README.md").read_text() == leaderboard.render(root / "results")
    assert main(["leaderboard", "--check", "--dir", str(root)]) == 0
    for f in (root / "results").glob("*.json"):
        r = load_result(f)
        assert r["policy"]["name"] in f.stem or f.stem in r["policy"]["name"]
        assert np.isfinite(r["mean_rate"])


def test_train_subcommand_passes_through_and_fails_in_one_line(tmp_path, capsys):
    assert main(["train", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "none" in err


def test_a_run_on_eval_seeds_says_they_are_for_final_rows(tmp_path, capsys):
    _eval(tmp_path / "eval", episodes=1, progress=True)
    assert "for final rows only" in capsys.readouterr().err
    _eval(tmp_path / "val", episodes=1, progress=True, seed=500_000)
    assert "final rows" not in capsys.readouterr().err


def test_the_code_hash_covers_the_task_its_plan_and_the_physics():
    names = {f.relative_to(REPO).as_posix() for f in code_files("open_book")}
    assert {"haco_bench/tasks/open_book.py", "haco_bench/expert/plans/open_book.py",
            "haco_bench/tasks/base.py", "haco_bench/sim/poses.py", "haco_bench/control/ik.py",
            "haco_bench/sensing/haptics.py", "haco_bench/envs/base.py"} <= names  # fmt: skip
    assert not any("unscrew_cap" in n for n in names)
    assert code_sha256("open_book") != code_sha256("unscrew_cap")


def test_table_one_puts_a_policys_per_task_results_on_one_row(tmp_path):
    """One result file per task (a reproduce recipe's cells) under one policy name share
    its Table I row; once two of the name's results cover the same task, each has a row."""
    lb = tmp_path / "lb"
    lb.mkdir()
    for task in ("UnscrewCap-v0", "OpenBook-v0"):
        r = evaluate("random", task, out=lb / f"cells__{task}.json", episodes=2,
                     max_steps=STEPS, progress=False, workers=1, name="cells")  # fmt: skip
        assert list(r["tasks"]) == [f"HACo/{task}"]
    table = leaderboard.render(lb).split("## Per task")[0]
    row = r"\| cells \[1, 2\] \| \d/2 \| n/r \| n/r \| \d/2 \| n/r \| \d+ % \(2 of 5 tasks\) \|"
    assert re.search(row, table) and table.count("| cells [") == 1
    evaluate("random", "OpenBook-v0", out=lb / "again.json", episodes=3, max_steps=STEPS,
             progress=False, workers=1, name="cells")  # fmt: skip
    page = leaderboard.render(lb)
    table = page.split("## Per task")[0]
    assert table.count("| cells [") == 3 and "| cells [1, " not in table
    assert page.count("**cells**") == 3  # each file keeps its own provenance entry


def test_table_one_gives_the_first_twenty_beside_a_longer_row(tmp_path):
    res = _eval(tmp_path / "run", policy="random", episodes=2)
    r = json.loads(json.dumps(res))
    r["policy"]["name"] = "long"
    task = r["tasks"]["HACo/UnscrewCap-v0"]
    start = task["seeds"][0]
    rows = [dict(task["episodes"][0], index=i, seed=start + i, success=i % 3 == 0, failure=None if i % 3 == 0 else "timeout") for i in range(25)]  # fmt: skip
    task["episodes"], task["seeds"], r["settings"]["episodes"] = rows, [start, start + 24], 25
    task["summary"] = summarize(rows)  # the leaderboard renders only what the rows give
    r["mean_rate"] = task["summary"]["rate"]
    (tmp_path / "lb").mkdir()
    (tmp_path / "lb" / "long.json").write_text(json.dumps(r))
    page = leaderboard.render(tmp_path / "lb")
    assert re.search(r"\| long \[1\] \| 9/25 \(7/20\) \|", page)  # 0, 3, ..., 18 of the first 20
