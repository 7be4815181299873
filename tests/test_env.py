"""The Gymnasium env of every registered task: API, spaces, registration, determinism,
robustness to hostile actions, sensor dropout, rendering, CLI and model invariants."""

from __future__ import annotations

import hashlib
import importlib
import subprocess
import sys
import time
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import haco_bench
from haco_bench.control import mat_to_rot6d
from haco_bench.envs.base import HACoEnv
from haco_bench.sim import constants as C
from haco_bench.spaces import ACTION_SLICES
from haco_bench.tasks.base import compiled_model, task_class
from tests.conftest import REPO, subprocess_env

TASKS = haco_bench.registered_tasks()
ENV_IDS = sorted(TASKS)
IMG = 64


def _run(code: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter (repository root as cwd, no pytest state)."""
    return subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=subprocess_env(), capture_output=True,
        text=True, timeout=timeout,
    )  # fmt: skip


def _assert_obs(obs: dict, space: gym.spaces.Dict, cameras, res: int = 16) -> None:
    """Keys, shapes, dtypes of DESIGN §4; finite; inside the space."""
    expected = {
        "state": ((130,), np.float32), "tactile/wrench": ((10, 9, 6), np.float32),
        "tactile/deform": ((10, res, res), np.float32), "torque": ((9, 44), np.float32),
        "masks/tactile": ((10,), np.float32), "masks/torque": ((44,), np.float32),
    }  # fmt: skip
    expected |= {f"images/{c}": ((IMG, IMG, 3), np.uint8) for c in cameras}
    assert set(obs) == set(expected)
    for key, (shape, dtype) in expected.items():
        assert obs[key].shape == shape and obs[key].dtype == dtype, key
        assert np.all(np.isfinite(obs[key])), key
    assert space.contains(obs), [k for k in obs if not space[k].contains(obs[k])]


# ------------------------------------------------------------------ every task: API
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_and_spaces(env_id: str) -> None:
    env = gym.make(env_id, image_size=IMG)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(infinity|symmetric and normalized).*")
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    _assert_obs(obs, env.observation_space, C.CAMERAS)
    assert env.action_space.shape == (62,) and env.action_space.dtype == np.float32
    assert info["instruction"] == env.unwrapped.instruction == TASKS[env_id]["instruction"]
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        _assert_obs(obs, env.observation_space, C.CAMERAS)
        assert np.isfinite(reward)
        assert info["fingertip_force"].shape == (10,) and 0.0 <= info["progress"] <= 1.0
        for key in ("success", "failure", "excess_force", "instruction", "action_clipped"):
            assert key in info, key
        if terminated or truncated:
            obs, info = env.reset()
    # state layout: the EE poses in the state are the EE sites' poses (world frame)
    u = env.unwrapped
    for k, site in enumerate(C.EE_SITES):
        sid = u.model.site(site).id
        np.testing.assert_allclose(
            obs["state"][112 + 9 * k : 115 + 9 * k], u.data.site_xpos[sid], rtol=1e-6
        )
        np.testing.assert_allclose(
            obs["state"][115 + 9 * k : 121 + 9 * k], mat_to_rot6d(u.data.site_xmat[sid]), atol=1e-6
        )
    env.close()


def _equality_bodies(model: mujoco.MjModel, i: int) -> set[int]:
    """Every body equality `i` acts on (world = 0 included)."""
    t, o1, o2 = (
        mujoco.mjtEq(int(model.eq_type[i])),
        int(model.eq_obj1id[i]),
        int(model.eq_obj2id[i]),
    )
    eq = mujoco.mjtEq
    obj = mujoco.mjtObj

    def tendon_bodies(tid: int) -> set[int]:
        out = set()
        adr, num = model.tendon_adr[tid], model.tendon_num[tid]
        for w in range(adr, adr + num):
            wt, wid = mujoco.mjtWrap(int(model.wrap_type[w])), model.wrap_objid[w]
            if wt == mujoco.mjtWrap.mjWRAP_JOINT:
                out.add(int(model.jnt_bodyid[wid]))
            elif wt == mujoco.mjtWrap.mjWRAP_SITE:
                out.add(int(model.site_bodyid[wid]))
            elif wt in (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER):
                out.add(int(model.geom_bodyid[wid]))
        return out

    def flex_bodies(fid: int) -> set[int]:
        adr, num = model.flex_vertadr[fid], model.flex_vertnum[fid]
        return {int(b) for b in model.flex_vertbodyid[adr : adr + num]}

    ids = [o for o in (o1, o2) if o >= 0]
    if t == eq.mjEQ_JOINT:
        return {int(model.jnt_bodyid[j]) for j in ids}
    if t == eq.mjEQ_TENDON:
        return set().union(*(tendon_bodies(j) for j in ids))
    if t in (eq.mjEQ_FLEX, eq.mjEQ_FLEXVERT, eq.mjEQ_FLEXSTRAIN):
        return set().union(*(flex_bodies(j) for j in ids))
    objtype = mujoco.mjtObj(int(model.eq_objtype[i]))
    if t in (eq.mjEQ_CONNECT, eq.mjEQ_WELD):
        if objtype == obj.mjOBJ_SITE:
            return {int(model.site_bodyid[s]) for s in (o1, o2)}
        return {max(o, 0) for o in (o1, o2)}  # bodies; -1 = world
    if t == eq.mjEQ_DISTANCE:
        return {int(model.geom_bodyid[g]) for g in ids}
    raise AssertionError(f"equality type {t} not handled by this test")


def _robot_object_equalities(model: mujoco.MjModel) -> list[str]:
    """Equalities that involve a robot body together with a non-robot body."""
    bad = []
    for i in range(model.neq):
        robot = {
            model.body(b).name.startswith(("left_", "right_")) for b in _equality_bodies(model, i)
        }
        if robot == {True, False}:
            bad.append(model.equality(i).name)
    return bad


def _task_model(env_id: str) -> mujoco.MjModel:
    cls = task_class(TASKS[env_id]["task"])
    return compiled_model(cls, cls().spec)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_no_equality_ties_object_to_robot_and_no_mocap(env_id: str) -> None:
    """DESIGN §5: objects are held by contact and friction only."""
    model = _task_model(env_id)
    assert model.nmocap == 0 and not np.any(model.body_mocapid >= 0)
    assert _robot_object_equalities(model) == []


def test_equality_check_catches_a_weld_to_the_hand() -> None:
    """The check above can fail: weld the unscrew-cap bottle to a fingertip."""
    from haco_bench.sim.scene import new_spec

    cls = task_class("unscrew_cap")
    spec = new_spec()
    cls(cls().spec).build(spec)
    spec.add_equality(
        name="cheat", type=mujoco.mjtEq.mjEQ_WELD, name1="right_index_DP", name2="bottle",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
    )  # fmt: skip
    spec.add_equality(
        name="cheat2", type=mujoco.mjtEq.mjEQ_CONNECT, name1="left_palm", name2="",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
    )  # fmt: skip
    assert _robot_object_equalities(spec.compile()) == ["cheat", "cheat2"]


# ------------------------------------------------------------------- registration
def test_make_after_import_uses_toml_episode_length() -> None:
    import tomllib

    toml = tomllib.loads((REPO / "tasks" / "unscrew_cap.toml").read_text())
    env = gym.make("HACo/UnscrewCap-v0", cameras=())
    assert env.spec.max_episode_steps == toml["max_episode_steps"]
    assert isinstance(env.unwrapped, HACoEnv)
    assert env.unwrapped.instruction == toml["instruction"]
    assert env.metadata["render_fps"] == toml["control_hz"]
    env.close()


def test_make_without_import_in_fresh_process() -> None:
    r = _run(
        "import sys, gymnasium as gym\n"
        "assert 'haco_bench' not in sys.modules\n"
        "env = gym.make('haco_bench:HACo/UnscrewCap-v0', cameras=())\n"
        "obs, info = env.reset(seed=0)\n"
        "print(env.spec.id, env.spec.max_episode_steps, obs['state'].shape)\n"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [
        "HACo/UnscrewCap-v0",
        str(TASKS["HACo/UnscrewCap-v0"]["max_episode_steps"]),
        "(130,)",
    ]


def test_import_builds_nothing() -> None:
    r = _run(
        "import sys, haco_bench, gymnasium as gym\n"
        "import haco_bench.tasks.base as b\n"
        "print(b.compiled_model.cache_info().currsize)\n"
        "print(all(f'haco_bench.tasks.{t}' not in sys.modules for t in b.TASKS))\n"
        "print(all(i in gym.registry for i in haco_bench.registered_tasks()))\n"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "True", "True"]


# -------------------------------------------------------------------- determinism
N_DET = 50


def _actions(env: gym.Env, n: int, seed: int) -> list[np.ndarray]:
    """Seeded actions near the start pose: EE targets ± 1 cm / small rotation noise,
    hand joints uniform in their range."""
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    start = env.unwrapped.task.initial_ee()
    out = []
    for _ in range(n):
        a = rng.uniform(low, high).astype(np.float32)
        for (pos, rot), side in zip(start, C.SIDES, strict=False):
            a[ACTION_SLICES[f"{side}_ee_pos"]] = pos + rng.uniform(-0.01, 0.01, 3)
            a[ACTION_SLICES[f"{side}_ee_rot6d"]] = mat_to_rot6d(rot) + rng.uniform(-0.05, 0.05, 6)
        out.append(np.clip(a, low, high))
    return out


def _rollout_observations(seed: int = 7, n: int = N_DET, image_size: int = IMG):
    """Observations (reset + n steps) of HACo/UnscrewCap-v0 under a fixed action sequence."""
    env = gym.make("HACo/UnscrewCap-v0", image_size=image_size)
    obs, _ = env.reset(seed=seed)
    yield obs
    for a in _actions(env, n, seed):
        obs, _, terminated, truncated, _ = env.step(a)
        yield obs
        if terminated or truncated:
            obs, _ = env.reset()
            yield obs
    env.close()


def _digest(observations) -> str:
    h = hashlib.sha256()
    for obs in observations:
        for key in sorted(obs):
            h.update(key.encode())
            h.update(np.ascontiguousarray(obs[key]).tobytes())
    return h.hexdigest()


def test_same_seed_same_trajectory_in_process() -> None:
    runs = [list(_rollout_observations()), list(_rollout_observations())]
    assert len(runs[0]) == len(runs[1]) >= N_DET + 1
    for k, (a, b) in enumerate(zip(*runs, strict=False)):
        for key in a:
            assert a[key].tobytes() == b[key].tobytes(), (k, key)
    # the rollout did something: the arms moved and images changed
    assert not np.array_equal(runs[0][0]["state"], runs[0][-1]["state"])
    assert not np.array_equal(runs[0][0]["images/ego"], runs[0][-1]["images/ego"])
    other = list(_rollout_observations(seed=8, n=5))
    assert _digest(other) != _digest(runs[0][: len(other)])  # the seed matters


def test_same_seed_same_trajectory_in_new_process() -> None:
    here = _digest(_rollout_observations())
    r = _run(
        "import sys; sys.path.insert(0, 'tests'); import test_env as t; print(t._digest(t._rollout_observations()))"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == here


# ------------------------------------------------------------------------- fuzzing
N_FUZZ = 2000


def _hostile_actions(space: gym.spaces.Box, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    low, high = space.low, space.high
    tiny = np.finfo(np.float32).smallest_subnormal
    kinds = [
        lambda: rng.uniform(low, high).astype(np.float32),
        lambda: low.copy(),
        lambda: high.copy(),
        lambda: np.zeros(62, np.float32),
        lambda: np.full(62, 1e6, np.float32),
        lambda: np.full(62, -1e6, np.float32),
        lambda: np.where(rng.random(62) < 0.5, 1e6, -1e6).astype(np.float32),
        lambda: np.where(np.arange(62) % 2 == 0, low, high),
        lambda: np.where(np.arange(62) % 2 == 0, high, low),
        lambda: (rng.choice([-1, 1], 62) * tiny).astype(np.float32),
        lambda: rng.uniform(low - 1.0, high + 1.0),  # float64, partly out of range
        lambda: np.nextafter(low, -np.inf) if rng.random() < 0.5 else np.nextafter(high, np.inf),
    ]
    for k in range(n):
        yield k % len(kinds), kinds[k % len(kinds)]()


def test_fuzz_hostile_actions() -> None:
    env = gym.make("HACo/UnscrewCap-v0", cameras=())
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    bad_qacc = []
    resets = 0
    t0 = time.perf_counter()
    for k, (kind, a) in enumerate(_hostile_actions(env.action_space, N_FUZZ)):
        obs, reward, terminated, truncated, info = env.step(a)
        for key, v in obs.items():
            assert np.all(np.isfinite(v)), (k, kind, key)
        assert np.isfinite(reward) and np.all(np.isfinite(info["fingertip_force"])), (k, kind)
        if kind in (4, 5, 6):
            assert info["action_clipped"] == 62
        if kind in (3, 9):  # zeros / denormals: no rotation in either rot6d, previous kept
            assert info["rot6d_degenerate"] == 2
        warn = u.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        if warn.number:  # MuJoCo silently reset the simulation: a blow-up
            bad_qacc.append((k, kind, warn.lastinfo))
            warn.number = 0
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
    elapsed = time.perf_counter() - t0
    env.close()
    print(
        f"\nfuzz: {N_FUZZ} steps in {elapsed:.1f} s ({N_FUZZ / elapsed:.0f} steps/s), {resets} resets"
    )
    assert resets > 0  # hostile actions end episodes (failures), and reset works after them
    assert not bad_qacc, f"unstable simulation (bad qacc, auto-reset by MuJoCo) at {bad_qacc[:5]}"


# ----------------------------------------------------------------- sensor dropout
def _press_steps(env: gym.Env, n: int = 30):
    """Bring the flat right hand over the cap and lower it until its pads touch, then press
    2 mm more; flex the left hand. Pads and joint torques get something to read. Closed
    loop on the true fingertip force, so it does not depend on exact geometry."""
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    m, d = u.model, u.data
    start = u.task.initial_ee()
    a = np.zeros(62, np.float32)
    for (pos, rot), side in zip(start, C.SIDES, strict=False):
        a[ACTION_SLICES[f"{side}_ee_pos"]], a[ACTION_SLICES[f"{side}_ee_rot6d"]] = (
            pos,
            mat_to_rot6d(rot),
        )
    a[ACTION_SLICES["left_hand_q"]] = env.action_space.high[ACTION_SLICES["left_hand_q"]]
    cap = u.task.privileged_state(m, d)["cap_pos"]
    pad = d.site_xpos[m.site("right_middle_pad_site").id] - d.site_xpos[m.site("right_ee").id]
    target = start[1][0].copy()
    target[:2] = cap[:2] - pad[:2]  # middle pad over the cap centre
    touched = None
    yield obs
    for k in range(n):
        if touched is None and np.any(u.haptics.fingertip_force()[5:] > 0.05):
            touched = target[2] - 0.002
        target[2] = touched if touched is not None else cap[2] - pad[2] + 0.03 - 0.003 * k
        a[ACTION_SLICES["right_ee_pos"]] = target
        obs, *_ = env.step(a)
        yield obs


def test_full_dropout_zeros_every_channel_and_mask() -> None:
    env = gym.make("HACo/UnscrewCap-v0", cameras=(), sensor_dropout=1.0)
    for obs in _press_steps(env):
        for key in ("masks/tactile", "masks/torque", "tactile/wrench", "tactile/deform", "torque"):
            assert not np.any(obs[key]), key
    haptics = env.unwrapped.haptics
    assert np.any(haptics.torque != 0) and np.any(haptics.wrench != 0)  # true readings were not
    env.close()


def test_no_dropout_all_masks_one() -> None:
    env = gym.make("HACo/UnscrewCap-v0", cameras=(), sensor_dropout=0.0)
    seen = dict.fromkeys(("tactile/wrench", "tactile/deform", "torque"), False)
    for obs in _press_steps(env):
        np.testing.assert_array_equal(obs["masks/tactile"], 1.0)
        np.testing.assert_array_equal(obs["masks/torque"], 1.0)
        for key in seen:
            seen[key] |= bool(np.any(obs[key] != 0))
    assert all(seen.values()), seen  # the press reached the pads: the zeros above mean something
    env.close()


def test_partial_dropout_zeros_exactly_the_dropped_channels() -> None:
    env = gym.make("HACo/UnscrewCap-v0", cameras=(), sensor_dropout=0.5)
    for obs in _press_steps(env):
        mt, mq = obs["masks/tactile"], obs["masks/torque"]
        assert set(np.unique(mt)) <= {0.0, 1.0} and set(np.unique(mq)) <= {0.0, 1.0}
        assert not np.any(obs["tactile/wrench"][mt == 0]) and not np.any(
            obs["tactile/deform"][mt == 0]
        )
        assert not np.any(obs["torque"][:, mq == 0])
    assert 0 < mq.sum() < 44  # p = 0.5 over 44 channels: all or none is ~1e-13
    env.close()


# ------------------------------------------------------------------------- render
def test_render_rgb_array_mosaic() -> None:
    size = 48
    env = gym.make("HACo/UnscrewCap-v0", cameras=(), render_mode="rgb_array", render_size=size)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (size, 3 * size, 3) and frame.dtype == np.uint8
    for k in range(3):  # every view shows something, and not the same thing
        view = frame[:, k * size : (k + 1) * size]
        assert view.std() > 5.0, k
    assert not np.array_equal(frame[:, :size], frame[:, size : 2 * size])
    env.close()
    plain = gym.make("HACo/UnscrewCap-v0", cameras=())
    plain.reset(seed=0)
    assert plain.render() is None  # render_mode None


# ---------------------------------------------------------------------------- CLI
def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "haco_bench.cli", *args], cwd=REPO, env=subprocess_env(),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_cli_list_envs() -> None:
    r = _cli("list-envs")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    for env_id, info in TASKS.items():
        (line,) = [ln for ln in lines if ln.split()[0] == env_id]
        assert info["instruction"] in line and str(info["max_episode_steps"]) in line


def test_cli_help() -> None:
    r = _cli("--help")
    assert r.returncode == 0 and r.stderr == ""
    for cmd in ("list-envs", "view", "demo"):
        assert cmd in r.stdout


def test_cli_view_unknown_task_is_one_line_error() -> None:
    r = _cli("view", "--task", "NoSuchTask-v0")
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("haco-bench: error: unknown task 'NoSuchTask-v0'")
    assert "HACo/UnscrewCap-v0" in line  # says what is registered


# ------------------------------------------------------------------------ __all__
@pytest.mark.parametrize(
    "module",
    [
        "haco_bench",
        "haco_bench.sensing",
        "haco_bench.control",
        "haco_bench.tasks",
        "haco_bench.envs",
        "haco_bench.eval",
        "haco_bench.expert",
        "haco_bench.expert.plans",
        "haco_bench.collect",
        "haco_bench.spaces",
        "haco_bench.policies",
        "haco_bench.registration",
        "haco_policy",
        "haco_policy.api",
        "haco_policy.haco",
    ],
)
def test_all_names_resolve(module: str) -> None:
    mod = importlib.import_module(module)
    assert mod.__all__, module
    assert len(set(mod.__all__)) == len(mod.__all__)
    for name in mod.__all__:
        assert getattr(mod, name, None) is not None, f"{module}.{name}"
