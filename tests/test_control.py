"""Low-level control: rot6d, differential IK against kinematics, action validation/clipping."""

from __future__ import annotations

import re

import mink
import mujoco
import numpy as np
import pytest

from haco_bench.control import ArmIK, action_bounds, mat_to_rot6d, rot6d_to_mat
from haco_bench.envs.base import HACoEnv
from haco_bench.sim import constants as C
from haco_bench.spaces import ACTION_DIM, ACTION_SLICES

DT = 0.05


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    mats = np.zeros((n, 9))
    for q, m in zip(quats, mats, strict=False):
        mujoco.mju_quat2Mat(m, q)
    return mats.reshape(n, 3, 3)


# ---------------------------------------------------------------------------- rot6d
def test_rot6d_round_trip() -> None:
    rng = np.random.default_rng(0)
    for rot in _random_rotations(rng, 200):
        r6 = mat_to_rot6d(rot)
        assert r6.shape == (6,)
        np.testing.assert_allclose(rot6d_to_mat(r6), rot, atol=1e-12)


def test_rot6d_gram_schmidt_of_unnormalised_input() -> None:
    """Scaled, skewed columns map to the rotation whose x is column 0 and whose y lies in
    the plane of the two columns."""
    rng = np.random.default_rng(1)
    for rot in _random_rotations(rng, 50):
        a = 3.7 * rot[:, 0]
        b = 0.2 * rot[:, 1] + 5.0 * rot[:, 0]
        out = rot6d_to_mat(np.r_[a, b])
        np.testing.assert_allclose(out, rot, atol=1e-10)
        np.testing.assert_allclose(out.T @ out, np.eye(3), atol=1e-12)
        assert np.linalg.det(out) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    "r6",
    [np.zeros(6), np.r_[0, 0, 0, 0, 1, 0], np.r_[1, 0, 0, 0, 0, 0], np.r_[1, 2, 3, 2, 4, 6],
     np.r_[1, 0, 0, 1e-9, 0, 0], np.r_[1e-9, 0, 0, 0, 1, 0]],
)  # fmt: skip
def test_rot6d_degenerate_returns_none(r6: np.ndarray) -> None:
    assert rot6d_to_mat(r6) is None


# ------------------------------------------------------------------------------- IK
def _rotation_angle(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking r_b to r_a."""
    qa, qb, v = np.zeros(4), np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(qa, np.ravel(r_a))
    mujoco.mju_mat2Quat(qb, np.ravel(r_b))
    mujoco.mju_subQuat(v, qa, qb)
    return float(np.linalg.norm(v))


def _pose_error(ik: ArmIK, targets) -> list[tuple[float, float]]:
    """(position error mm, rotation error deg) of each EE site against its target."""
    return [
        (np.linalg.norm(p - pos) * 1e3, np.degrees(_rotation_angle(r, rot)))
        for (p, r), (pos, rot) in zip(ik.ee_poses(), targets, strict=True)
    ]


def _rot_about(axis, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, float) / np.linalg.norm(axis), angle)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_ik_tracks_reachable_target_within_limits() -> None:
    ik = ArmIK(dt=DT)
    ik.reset(np.array(C.ARM_HOME * 2))
    start = ik.ee_poses()
    offsets = ([0.08, -0.06, -0.12], [0.10, 0.08, -0.05])
    targets = [
        (p + dp, r @ _rot_about(ax, 0.4))
        for (p, r), dp, ax in zip(start, offsets, ([0, 0, 1], [1, 1, 0]), strict=True)
    ]
    lo, hi = ik.model.jnt_range[:, 0], ik.model.jnt_range[:, 1]
    q_prev = ik.q.copy()
    steps = []
    for _ in range(40):
        q_arm = ik.solve(targets)
        q = ik.q
        np.testing.assert_array_equal(q_arm, q)
        steps.append(np.abs(q - q_prev).max())
        q_prev = q.copy()
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    steps = np.array(steps)
    assert steps.max() <= C.ARM_MAX_SPEED * DT + 1e-9  # velocity limit, per control step
    assert steps.max() > 0.9 * C.ARM_MAX_SPEED * DT  # ... and it was the binding constraint
    for pos_mm, rot_deg in _pose_error(ik, targets):
        assert pos_mm < 2.0 and rot_deg < 1.0


def test_ik_respects_joint_limit_when_target_lies_beyond() -> None:
    """A target whose only nearby solution has the elbow past its range: the elbow stops at
    the limit instead of going through it."""
    ik = ArmIK(dt=DT)
    model = ik.model
    elbow = model.joint("left_elbow")
    limit = model.jnt_range[elbow.id, 1]
    q_far = model.qpos0.copy()
    q_far[ik._qadr] = C.ARM_HOME * 2
    q_far[elbow.qposadr[0]] = limit + 0.25
    data = mujoco.MjData(model)
    data.qpos[:] = q_far
    mujoco.mj_kinematics(model, data)
    targets = []
    for s in C.EE_SITES:
        sid = model.site(s).id
        targets.append((data.site_xpos[sid].copy(), data.site_xmat[sid].reshape(3, 3).copy()))
    q0 = q_far[ik._qadr].copy()
    q0[C.ARM_JOINT_NAMES.index("left_elbow")] = limit - 0.2
    ik.reset(q0)
    for _ in range(40):
        q = ik.solve(targets)
        assert q[C.ARM_JOINT_NAMES.index("left_elbow")] <= limit + 1e-9
    assert q[C.ARM_JOINT_NAMES.index("left_elbow")] > limit - 0.02  # pressed against it


def test_ik_pose_error_moves_with_its_jacobian() -> None:
    """The IK's pose error e(q) = [p* − p, log(R* Rᵀ)] and its Jacobian: moving joint i by
    ±h changes e by ∓J[:, i]·h (central differences; the rotation part in world axes)."""
    ik = ArmIK(dt=DT)
    rng = np.random.default_rng(3)
    q0 = np.array(C.ARM_HOME * 2) + rng.uniform(-0.4, 0.4, 12)
    ik.reset(q0)
    targets = [(p + [0.01, -0.02, 0.01], r @ _rot_about([1, 2, 0], 0.1)) for p, r in ik.ee_poses()]
    jac = ik._residual(targets)[0].copy()
    h = 1e-6
    fd = np.zeros_like(jac)
    for i in range(12):
        ik.reset(q0 + h * np.eye(12)[i])
        e_plus = ik._residual(targets)[1].copy()
        ik.reset(q0 - h * np.eye(12)[i])
        fd[:, i] = -(e_plus - ik._residual(targets)[1]) / (2 * h)
    # exact in position; the rotation error's derivative is J_ω up to O(|log(R* Rᵀ)|)
    np.testing.assert_allclose(jac[[0, 1, 2, 6, 7, 8]], fd[[0, 1, 2, 6, 7, 8]], atol=1e-6)
    np.testing.assert_allclose(jac[[3, 4, 5, 9, 10, 11]], fd[[3, 4, 5, 9, 10, 11]], atol=0.06)
    np.testing.assert_array_equal(jac[:6, 6:], 0.0)  # each arm's site: its own six joints
    np.testing.assert_array_equal(jac[6:, :6], 0.0)


def _mink_step(q0: np.ndarray, targets, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mink 1.3's differential IK step with the costs and limits ArmIK states, from q0:
    (Δq, and the collision limit's active rows G, h)."""
    model = ArmIK(dt=dt).model
    cfg = mink.Configuration(model, q0)
    tasks = []
    for site, (pos, rot) in zip(C.EE_SITES, targets, strict=True):
        task = mink.FrameTask(
            site, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-3
        )
        task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot), pos))
        tasks.append(task)
    posture = mink.PostureTask(model, cost=1e-3)
    posture.set_target(q0)
    links = {
        s: [f"{s}_{b}_geom0" for b in ("upper_arm_link", "forearm_link", "wrist_1_link",
                                        "wrist_2_link", "wrist_3_link")]
        for s in C.SIDES
    }  # fmt: skip
    collision = mink.CollisionAvoidanceLimit(
        model,
        [(links["left"], ["table"]), (links["right"], ["table"]), (links["left"], links["right"])],
        minimum_distance_from_collisions=0.02,
        collision_detection_distance=0.08,
    )
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, {j: C.ARM_MAX_SPEED for j in C.ARM_JOINT_NAMES}),
        collision,
    ]
    v = mink.solve_ik(cfg, [*tasks, posture], dt, "daqp", damping=1e-3, limits=limits)
    rows = collision.compute_qp_inequalities(cfg, dt)
    active = np.isfinite(rows.h)
    return v * dt, rows.G[active], rows.h[active]


def _sorted_rows(G: np.ndarray, h: np.ndarray) -> np.ndarray:
    rows = np.column_stack([h, G])
    return rows[np.lexsort(rows.T[::-1])]


def test_ik_step_is_minks_to_first_order_in_the_error() -> None:
    """Against mink's FrameTask/PostureTask QP with the same limits: the collision rows
    are the same rows (also on states where links nearly touch or overlap), and the step
    agrees to within a fraction of it that shrinks with the pose error (ArmIK's decoupled
    error and mink's SE(3) logarithm differ at second order)."""
    ik = ArmIK(dt=DT)
    rng = np.random.default_rng(1)
    worst = {0.001: 0.0, 0.01: 0.0}
    with_rows = 0
    for _ in range(100):
        q0 = np.array(C.ARM_HOME * 2) + rng.uniform(-1.0, 1.0, 12)
        for scale in worst:
            ik.reset(q0)
            targets = [
                (p + rng.normal(0, scale, 3), r @ _rot_about(rng.normal(size=3), 2 * scale))
                for p, r in ik.ee_poses()
            ]
            G, h = ik._collision_rows(DT)
            dq_ref, G_ref, h_ref = _mink_step(q0, targets, DT)
            np.testing.assert_allclose(_sorted_rows(G, h), _sorted_rows(G_ref, h_ref), atol=1e-9)
            with_rows += h.size > 0
            dq = ik.solve(targets) - q0
            rel = np.linalg.norm(dq - dq_ref) / np.linalg.norm(dq_ref)
            worst[scale] = max(worst[scale], rel)
    assert with_rows >= 10  # the collision rows were exercised
    print(f"rows on {with_rows} states; worst relative step difference {worst}")
    assert worst[0.001] < 0.005 and worst[0.01] < 0.05
    assert worst[0.001] < worst[0.01] / 4  # the difference is second order


def test_ik_model_kinematics_match_full_robot() -> None:
    """The arm-only IK model puts the EE sites where the full robot (with hands) has them."""
    env = HACoEnv(cameras=())
    ik = ArmIK(dt=DT)
    rng = np.random.default_rng(4)
    m_full, d_full = env.model, mujoco.MjData(env.model)
    d_ik = mujoco.MjData(ik.model)
    full_adr = np.array([m_full.joint(j).qposadr[0] for j in C.ARM_JOINT_NAMES])
    for _ in range(5):
        q = np.array(C.ARM_HOME * 2) + rng.uniform(-1.0, 1.0, 12)
        d_full.qpos[full_adr] = q
        d_ik.qpos[ik._qadr] = q
        mujoco.mj_kinematics(m_full, d_full)
        mujoco.mj_kinematics(ik.model, d_ik)
        for s in C.EE_SITES:
            np.testing.assert_allclose(
                d_ik.site_xpos[ik.model.site(s).id], d_full.site_xpos[m_full.site(s).id], atol=1e-12
            )
            np.testing.assert_allclose(
                d_ik.site_xmat[ik.model.site(s).id], d_full.site_xmat[m_full.site(s).id], atol=1e-12
            )
    env.close()


# ------------------------------------------------------------------ action handling
@pytest.fixture(scope="module")
def env():
    e = HACoEnv(cameras=())
    yield e
    e.close()


def _hold_action(obs: dict) -> np.ndarray:
    """In-range action that holds the current EE poses and opens both hands."""
    state = obs["state"]
    a = np.zeros(ACTION_DIM, dtype=np.float32)
    a[ACTION_SLICES["left_ee_pos"]], a[ACTION_SLICES["left_ee_rot6d"]] = (
        state[112:115],
        state[115:121],
    )
    a[ACTION_SLICES["right_ee_pos"]], a[ACTION_SLICES["right_ee_rot6d"]] = (
        state[121:124],
        state[124:130],
    )
    low, high = action_bounds()
    assert np.all(a >= low) and np.all(a <= high)
    return a


def _snapshot(env: HACoEnv) -> tuple[np.ndarray, ...]:
    m, d = env.model, env.data
    size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.empty(size)
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return (
        state, d.ctrl.copy(), env.ik.q.copy(), *[r.copy() for r in env._rot_targets],
        env.haptics.wrench_hist.array(), env.haptics.torque_hist.array(), d.qacc_warmstart.copy(),
    )  # fmt: skip


def _assert_untouched(before, after) -> None:
    for x, y in zip(before, after, strict=True):
        assert x.tobytes() == y.tobytes()  # bitwise


@pytest.mark.parametrize("shape", [(61,), (63,), (2, 62), (62, 1), (), (0,)])
def test_wrong_shape_raises_and_leaves_state(env: HACoEnv, shape: tuple[int, ...]) -> None:
    obs, _ = env.reset(seed=0)
    env.step(_hold_action(obs))  # not a fresh state: contacts, warmstart, histories
    before = _snapshot(env)
    with pytest.raises(
        ValueError, match=re.escape(f"action has shape {shape}, expected ({ACTION_DIM},)")
    ):
        env.step(np.zeros(shape, dtype=np.float32))
    _assert_untouched(before, _snapshot(env))


@pytest.mark.parametrize(
    "bad",
    [{3: np.nan}, {0: np.inf, 61: -np.inf}, {17: np.nan, 18: np.inf, 40: np.nan, 61: np.nan}],
)
def test_non_finite_raises_naming_indices_and_leaves_state(env: HACoEnv, bad: dict) -> None:
    obs, _ = env.reset(seed=1)
    a = _hold_action(obs)
    env.step(a)
    before = _snapshot(env)
    for i, x in bad.items():
        a[i] = x
    msg = f"action has non-finite values (NaN/inf) at indices {sorted(bad)}; state unchanged"
    with pytest.raises(ValueError, match=re.escape(msg)):
        env.step(a)
    _assert_untouched(before, _snapshot(env))


def test_non_numeric_action_raises(env: HACoEnv) -> None:
    env.reset(seed=0)
    before = _snapshot(env)
    for junk in (["a"] * ACTION_DIM, {"x": 1}, [None] * ACTION_DIM):
        with pytest.raises(ValueError):
            env.step(junk)
    _assert_untouched(before, _snapshot(env))


@pytest.mark.parametrize("k", [0, 1, 7, ACTION_DIM])
def test_out_of_range_entries_clipped_and_counted(k: int) -> None:
    """k entries outside the box count k, and the step equals one with the clipped action."""
    rng = np.random.default_rng(k)
    low, high = action_bounds()
    env_a, env_b = HACoEnv(cameras=()), HACoEnv(cameras=())
    obs, _ = env_a.reset(seed=5)
    env_b.reset(seed=5)
    a = _hold_action(obs)
    a[ACTION_SLICES["left_hand_q"]] = rng.uniform(low[18:40], high[18:40])
    bad = rng.choice(ACTION_DIM, size=k, replace=False)
    up = rng.random(k) < 0.5
    a[bad] = np.where(up, high[bad] + rng.uniform(1e-3, 10, k), low[bad] - rng.uniform(1e-3, 10, k))
    _, _, _, _, info_a = env_a.step(a)
    assert info_a["action_clipped"] == k
    obs_b, _, _, _, info_b = env_b.step(np.clip(a, low, high))
    assert info_b["action_clipped"] == 0
    obs_a = env_a._observation()
    for key in obs_a:
        assert obs_a[key].tobytes() == obs_b[key].tobytes(), key
    env_a.close()
    env_b.close()
