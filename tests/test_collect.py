"""haco-bench collect: same dataset for any worker count, resume after kill -9 with no lost
or duplicated attempt, failures dropped or kept, one-line errors. Episodes are capped
(--max-steps) so the whole file runs in well under a minute on two cores."""

from __future__ import annotations

import fcntl
import json
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import haco_bench
from haco_bench.cli import main
from haco_bench.collect import LOCK_PATH, STATE_PATH, CollectError, collect, record_episode
from haco_bench.data import load_dataset
from tests.conftest import REPO, subprocess_env

SHORT = {"max_steps": 30, "image_size": 32, "progress": False}


def fake_record(task, seed, mode, cameras, image_size, max_steps, noise=None):
    """A real (short) episode, reported successful on odd seeds (spawn workers import this)."""
    frames, meta = record_episode(task, seed, mode, cameras, image_size, max_steps, noise)
    ok = seed % 2 == 1
    return frames, {**meta, "success": ok, "failure": None if ok else "timeout"}


def broken_record(task, seed, mode, cameras, image_size, max_steps, noise=None):
    """Fails on seed 1 (a bug or a crash inside a worker)."""
    if seed == 1:
        raise RuntimeError("worker crashed on seed 1")
    return record_episode(task, seed, mode, cameras, image_size, max_steps, noise)


def _files(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "info.json"
    }


def _info(root: Path) -> dict:
    info = json.loads((root / "meta" / "info.json").read_text())
    info.pop("provenance")
    return info


def _state(root: Path) -> dict:
    return json.loads((root / STATE_PATH).read_text())


def _seeds(root: Path) -> list[int]:
    return load_dataset(root).episodes.column("seed").to_pylist()


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """2 attempts, failures kept, 3 cameras at 32 px, one worker."""
    root = tmp_path_factory.mktemp("collect") / "w1"
    res = collect("unscrew_cap", 2, root, workers=1, keep_failures=True, **SHORT)
    assert (res.attempts, res.episodes, res.frames, res.new_attempts) == (2, 2, 60, 2)
    return root


def test_worker_count_does_not_change_the_dataset(base, tmp_path):
    other = tmp_path / "w2"
    collect("HACo/UnscrewCap-v0", 2, other, workers=2, keep_failures=True, **SHORT)
    assert _files(base) == _files(other)  # data, episodes, stats, tasks, collect state
    assert _info(base) == _info(other)
    prov = json.loads((other / "meta" / "info.json").read_text())["provenance"]
    assert prov["workers"] == 2 and prov["seeds"]["seed_start"] == 0
    assert {"git", "versions", "cpu", "date", "command"} <= prov.keys()
    assert prov["versions"]["mujoco"] and prov["config"]["mode"] == "expert"

    ds = load_dataset(base)
    assert ds.num_episodes == 2 and _seeds(base) == [0, 1]
    assert ds.episodes.column("failure").to_pylist() == ["timeout", "timeout"]
    assert "observation.images.ego" in ds.features and "action.nominal" in ds.features
    ep = ds.episode(1)
    assert ep["observation.images.ego"].shape == (30, 32, 32, 3)
    # state_next of a step is the state observed at the next step
    np.testing.assert_array_equal(ep["observation.state_next"][:-1], ep["observation.state"][1:])
    assert ep["action"].shape == ep["action.nominal"].shape == (30, 62)
    assert np.isfinite(ep["action.nominal"]).all()


def test_failures_dropped_by_default_kept_on_request(tmp_path):
    drop, keep = tmp_path / "drop", tmp_path / "keep"
    r = collect("unscrew_cap", 3, drop, workers=2, recorder=fake_record, images=False, **SHORT)
    assert (r.attempts, r.successes, r.episodes) == (3, 1, 1)
    assert _seeds(drop) == [1]
    assert [a["episode_index"] for a in _state(drop)["attempts"]] == [None, 0, None]
    r = collect("unscrew_cap", 3, keep, recorder=fake_record, keep_failures=True, **SHORT)
    assert (r.attempts, r.successes, r.episodes) == (3, 1, 3)
    eps = load_dataset(keep).episodes
    assert eps.column("seed").to_pylist() == [0, 1, 2]
    assert eps.column("success").to_pylist() == [False, True, False]
    assert eps.column("failure").to_pylist() == ["timeout", None, "timeout"]


def test_seed_start_shifts_the_seeds_and_keeps_off_the_eval_seeds(tmp_path, capsys):
    root = tmp_path / "later"
    r = collect("unscrew_cap", 3, root, recorder=fake_record, images=False, seed_start=200, **SHORT)
    assert (r.attempts, r.episodes) == (3, 1) and _seeds(root) == [201]
    assert [a["seed"] for a in _state(root)["attempts"]] == [200, 201, 202]
    assert _state(root)["config"]["seed_start"] == 200
    args = ["--task", "unscrew_cap", "--episodes", "3", "--out", str(root), "--no-images"]
    args += ["--max-steps", "30", "--no-progress"]
    assert "seed_start=200, not 0" in _error(capsys, *args)  # a resume keeps its seeds
    first = tomllib.loads((REPO / "tasks" / "unscrew_cap.toml").read_text())["eval_seed_start"]
    new = str(tmp_path / "y")
    assert f"overlap HACo/UnscrewCap-v0's eval seeds {first}.." in _error(
        capsys, *args[:4], "--out", new, *args[6:], "--seed-start", str(first - 2)
    )
    assert "--seed-start must be a non-negative integer, got -1" in _error(
        capsys, *args[:4], "--out", new, *args[6:], "--seed-start", "-1"
    )
    assert not (tmp_path / "y").exists()


def _children(pid: int) -> list[int]:
    """Descendants of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.append(k)
            todo.append(k)
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_killed_mid_run_resumes_without_loss_or_duplicates(tmp_path):
    root = tmp_path / "ds"
    cmd = [sys.executable, "-m", "haco_bench.cli", "collect", "--task", "unscrew_cap"]
    cmd += ["--episodes", "3", "--out", str(root), "--max-steps", "150", "--no-images"]
    cmd += ["--keep-failures", "--no-progress"]
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    state = root / STATE_PATH
    deadline = time.monotonic() + 60
    done = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if state.is_file():
                done = len(json.loads(state.read_text())["attempts"])
                if done >= 1:
                    break
            time.sleep(0.01)
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert 1 <= done < 3, f"killed after {done} attempts; stderr: {proc.stderr.read().decode()}"
    assert workers, "collect started no worker process"
    deadline = time.monotonic() + 10  # orphaned workers notice and exit
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers)
    assert load_dataset(root).num_episodes <= 2  # what was committed before the kill loads

    rerun = subprocess.run(
        cmd + ["--workers", "2"],
        cwd=REPO,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rerun.returncode == 0, rerun.stderr
    assert "3 attempts" in rerun.stdout
    attempts = _state(root)["attempts"]
    assert [a["seed"] for a in attempts] == [0, 1, 2]
    assert [a["episode_index"] for a in attempts] == [0, 1, 2]
    assert _seeds(root) == [0, 1, 2]
    assert len(load_dataset(root)) == 450
    prov = json.loads((root / "meta" / "info.json").read_text())["provenance"]
    assert prov["resumed"][-1]["workers"] == 2

    ref = tmp_path / "ref"  # uninterrupted: the same bytes
    collect("unscrew_cap", 3, ref, keep_failures=True, images=False, max_steps=150, progress=False)
    assert _files(root) == _files(ref)
    assert _info(root) == _info(ref)


def test_commit_before_state_write_is_not_recorded_twice(base, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(base, root)
    before = _files(root)
    state = _state(root)
    state["attempts"] = state["attempts"][:1]  # as if killed between the two writes
    (root / STATE_PATH).write_text(json.dumps(state))
    res = collect("unscrew_cap", 2, root, keep_failures=True, **SHORT)
    assert (res.attempts, res.episodes, res.new_attempts) == (2, 2, 0)
    assert _files(root) == before
    res = collect("unscrew_cap", 3, root, keep_failures=True, **SHORT)  # extend by one
    assert (res.attempts, res.episodes, res.new_attempts) == (3, 3, 1)
    assert _seeds(root) == [0, 1, 2]


def test_worker_error_stops_the_run_and_a_rerun_completes_it(base, tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="worker crashed on seed 1"):
        collect("unscrew_cap", 2, root, keep_failures=True, recorder=broken_record, **SHORT)
    assert [a["seed"] for a in _state(root)["attempts"]] == [0]
    assert load_dataset(root).num_episodes == 1
    collect("unscrew_cap", 2, root, workers=2, keep_failures=True, **SHORT)
    assert _files(root) == _files(base)


def _error(capsys, *args: str) -> str:
    assert main(["collect", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("haco-bench: error: ") and "\n" not in err, err
    return err


def test_bad_input_is_a_one_line_error(base, tmp_path, capsys):
    out = str(tmp_path / "x")
    short = ["--max-steps", "30", "--image-size", "32", "--no-progress"]
    assert "unknown task 'Nope-v0'" in _error(
        capsys, "--task", "Nope-v0", "--episodes", "1", "--out", out
    )
    assert "--episodes must be a positive" in _error(
        capsys, "--task", "unscrew_cap", "--episodes", "0", "--out", out
    )
    assert "--workers must be a positive" in _error(
        capsys, "--task", "unscrew_cap", "--episodes", "1", "--out", out, "--workers", "0"
    )
    assert not (tmp_path / "x").exists()
    ok = ["--task", "UnscrewCap-v0", "--episodes", "2", "--out", str(base), "--keep-failures"]
    assert "mode='expert', not 'expert-nominal'" in _error(
        capsys, *ok, *short, "--mode", "expert-nominal"
    )
    assert "keep_failures=True, not False" in _error(capsys, *ok[:-1], *short)
    assert "cameras=" in _error(capsys, *ok, *short, "--no-images")
    assert "image_size=32, not 64" in _error(capsys, *ok, "--max-steps", "30", "--image-size", "64")
    limit = haco_bench.registered_tasks()["HACo/UnscrewCap-v0"]["max_episode_steps"]
    assert f"max_steps=30, not {limit}" in _error(capsys, *ok, "--image-size", "32")
    foreign = tmp_path / "foreign"
    shutil.copytree(base, foreign)
    (foreign / STATE_PATH).unlink()
    assert "not written by haco-bench collect" in _error(
        capsys, *ok[:4], "--out", str(foreign), *short
    )
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    assert "not empty" in _error(capsys, *ok[:4], "--out", str(tmp_path / "junk"), *short)
    (tmp_path / "file").write_text("x")
    assert "not a directory" in _error(capsys, *ok[:4], "--out", str(tmp_path / "file"), *short)
    with open(base / LOCK_PATH, "a+") as lock:  # another collect is writing there
        fcntl.flock(lock, fcntl.LOCK_EX)
        assert "another haco-bench collect is writing" in _error(capsys, *ok, *short)
        fcntl.flock(lock, fcntl.LOCK_UN)
    (foreign / STATE_PATH).write_text("{")
    assert "not valid JSON" in _error(capsys, *ok[:4], "--out", str(foreign), *short)
    noisy = ["--action-noise", "0", "0.01"]
    assert "action_noise=None, not {" in _error(capsys, *ok, *short, *noisy)
    assert "two finite numbers >= 0" in _error(
        capsys, *ok[:4], "--out", str(tmp_path / "n"), *short, "--action-noise", "0", "-1"
    )
    for bad in ((1.0,), ("a", 1.0)):
        with pytest.raises(CollectError, match=r"must be two numbers ARM_M HAND_RAD, got \("):
            collect("unscrew_cap", 1, tmp_path / "n", noise=bad, images=False)
    assert not (tmp_path / "n").exists()


def test_action_noise_is_stationary_seeded_and_spares_the_orientations():
    from haco_bench.collect import ActionNoise
    from haco_bench.control.actions import action_bounds
    from haco_bench.spaces import ACTION_SLICES

    a = np.mean(action_bounds(), axis=0)  # mid-box: no clipping
    first = lambda seed: ActionNoise(0.002, 0.03, seed)(a)  # noqa: E731
    np.testing.assert_array_equal(first(5), first(5))
    assert not np.array_equal(first(5), first(6))
    noise = ActionNoise(0.002, 0.03, seed=0)
    n = np.stack([noise(a) - a for _ in range(4000)])
    for side in ("left", "right"):
        assert np.all(n[:, ACTION_SLICES[f"{side}_ee_rot6d"]] == 0)
        np.testing.assert_allclose(n[:, ACTION_SLICES[f"{side}_ee_pos"]].std(), 0.002, rtol=0.15)
    lag1 = np.corrcoef(
        n[:-1, ACTION_SLICES["right_ee_pos"]].ravel(), n[1:, ACTION_SLICES["right_ee_pos"]].ravel()
    )
    assert 0.85 < lag1[0, 1] < 0.95  # AR(1), rho = 0.9
    with pytest.raises(ValueError, match="hand_rad must be a finite number >= 0"):
        ActionNoise(0.0, float("nan"), seed=0)


def test_noisy_episode_records_the_expert_command_not_the_executed_one():
    clean, _ = record_episode("unscrew_cap", 0, "expert", (), 32, 12)
    noisy, meta = record_episode("unscrew_cap", 0, "expert", (), 32, 12, (0.0, 0.05))
    again, _ = record_episode("unscrew_cap", 0, "expert", (), 32, 12, (0.0, 0.05))
    assert meta["steps"] == 12
    # the same first observation gives the same expert command: the frame holds it, clean
    np.testing.assert_array_equal(noisy[0]["action"], clean[0]["action"])
    # the env executed something else, recorded beside it: the next state differs, reproducibly
    assert "action.executed" not in clean[0]
    assert not np.array_equal(noisy[0]["action.executed"], noisy[0]["action"])
    assert not np.array_equal(
        noisy[0]["observation.state_next"], clean[0]["observation.state_next"]
    )
    for a, b in zip(noisy, again, strict=True):
        np.testing.assert_array_equal(a["observation.state_next"], b["observation.state_next"])


@pytest.mark.slow
def test_full_length_expert_and_nominal_episodes(tmp_path):
    """Uncapped episodes: kept episodes are the successes; the compliance layer changes
    the expert's commands, the nominal mode executes the nominal ones."""
    for mode in ("expert", "expert-nominal"):
        root = tmp_path / mode
        res = collect("unscrew_cap", 2, root, workers=2, mode=mode, images=False, progress=False)
        attempts = _state(root)["attempts"]
        assert res.attempts == 2 and res.episodes == res.successes
        assert [a["seed"] for a in attempts if a["success"]] == _seeds(root)
        assert all(a["success"] or a["failure"] for a in attempts)
        ds = load_dataset(root)
        for k in range(ds.num_episodes):
            ep = ds.episode(k)
            same = np.array_equal(ep["action"], ep["action.nominal"])
            assert same == (mode == "expert-nominal"), (mode, k)


def test_noisy_collect_stores_the_executed_command(tmp_path):
    from haco_policy.haco.config import HacoConfig
    from haco_policy.haco.inputs import compliant_intent
    from haco_policy.haco.windows import TrainingWindows

    root = tmp_path / "dart"
    collect("unscrew_cap", 1, root, keep_failures=True, images=False, noise=(0.0, 0.05), **SHORT)
    ds = load_dataset(root)
    ep = ds.episode(0)
    assert ep["action.executed"].shape == ep["action"].shape == (30, 62)
    assert np.abs(ep["action.executed"] - ep["action"]).max() > 0.01
    # Δq_ci is taken against the executed hand command, not the expert's
    windows = TrainingWindows(ds, HacoConfig.from_dict({"cameras": []}), progress=False)
    want = compliant_intent(ep["action.executed"], ep["observation.state_next"])
    np.testing.assert_allclose(windows.stats["intent.mean"], want.mean(0), atol=1e-5)
