"""The regulation layer: admittance step responses, the fingertip QP's optimality and
limits, the pad Jacobian against finite differences, the wrist-wrench sign on the real
robot, and compliant commands that press the cap more gently than the nominal ones."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.control import rot6d_to_mat
from haco_bench.envs.base import HACoEnv
from haco_bench.errors import InvalidTaskSpec
from haco_bench.expert import hold_action
from haco_bench.expert.compliance import (
    ArmAdmittance,
    ComplianceLayer,
    ComplianceParams,
    FingertipForceQP,
    excess_wrench,
    pad_jacobians,
    qp_bounds,
    rotvec_to_mat,
    solve_fingertip_qp,
    unloading_targets,
)
from haco_bench.expert.plans.unscrew_cap import cap_press_turn
from haco_bench.sim import constants as C

M, K = 2.0, 800.0
CRITICAL = 2.0 * np.sqrt(K * M)


@pytest.fixture(scope="module")
def env():
    e = HACoEnv(task="unscrew_cap", cameras=())
    e.reset(seed=0)
    yield e
    e.close()


def step_response(damping: float, wrench, steps: int = 400, dt: float = 0.05) -> np.ndarray:
    p = ComplianceParams(
        mass_kg=M, damping_ns_per_m=damping, stiffness_n_per_m=K, deadband_n=5.0, max_offset_m=1.0
    )
    adm = ArmAdmittance(p)
    return np.array([adm.step(wrench, dt) for _ in range(steps)])  # (steps, 3)


# ------------------------------------------------------------------------ params
def test_params_validate_with_expected_and_actual():
    with pytest.raises(InvalidTaskSpec, match=r"compliance.mass_kg must be > 0, got 0.0"):
        ComplianceParams(mass_kg=0.0)
    with pytest.raises(InvalidTaskSpec, match=r"deadband_n must be >= 0, got 'five'"):
        ComplianceParams.from_dict({"deadband_n": "five"})
    with pytest.raises(InvalidTaskSpec, match=r"weights must be in \[0, 1\], got 1.5"):
        ComplianceParams(weights=1.5)
    with pytest.raises(InvalidTaskSpec, match=r"force_limit_n: expected 1, 5 or 10 values"):
        ComplianceParams(force_limit_n=(1.0, 2.0))
    with pytest.raises(InvalidTaskSpec, match=r"unknown keys \['stiffness'\]"):
        ComplianceParams.from_dict({"stiffness": 1.0})
    p = ComplianceParams.from_dict({"force_limit_n": [2, 2, 3, 3, 3], "deadband_n": 4.0})
    assert p.force_limit_n == (2, 2, 3, 3, 3) and p.deadband_n == 4.0


# ------------------------------------------------------------------------- arm
@pytest.mark.parametrize("dt", [0.002, 0.05, 0.5])
def test_critically_damped_step_settles_at_excess_over_k_without_overshoot(dt):
    wrench = np.array([-25.0, 12.0, 3.0, 0.0, 0.0, 0.0])  # z inside the 5 N deadband
    x = step_response(CRITICAL, wrench, steps=max(round(4.0 / dt), 40), dt=dt)
    final = np.array([20.0, -7.0, 0.0]) / K  # −(|f| − db)·sign(f)/K: away from the push
    np.testing.assert_allclose(x[-1], final, rtol=1e-9, atol=1e-12)
    for axis in range(2):
        traj = x[:, axis] * np.sign(final[axis])
        assert np.all(traj <= abs(final[axis]) * (1 + 1e-6))
        assert np.all(np.diff(traj) >= -1e-12)  # monotone approach
    assert np.all(x[:, 2] == 0.0)


def test_underdamped_step_overshoots():
    x = step_response(0.2 * CRITICAL, np.array([-25.0, 0, 0, 0, 0, 0]), steps=5000, dt=0.002)
    final = 20.0 / K
    assert x[-1, 0] == pytest.approx(final, rel=1e-6)
    assert x[:, 0].max() > 1.4 * final  # continuous ζ = 0.2: 53 % overshoot


def test_deadband_and_offset_bound():
    assert np.all(step_response(CRITICAL, np.array([4.9, -4.9, 5.0, 0, 0, 0])) == 0.0)
    np.testing.assert_array_equal(excess_wrench([7.0, -7.0, 1.0], 5.0), [2.0, -2.0, 0.0])
    p = ComplianceParams(max_offset_m=0.01)
    adm = ArmAdmittance(p)
    x = np.array([adm.step([300.0, 300.0, 0, 0, 0, 0], 0.05) for _ in range(100)])
    assert np.linalg.norm(x, axis=1).max() <= 0.01 + 1e-12
    assert np.linalg.norm(x[-1]) == pytest.approx(0.01)


# ------------------------------------------------------------------------ hand QP
def test_unloading_targets_clip_and_direction():
    force = np.array([[0.0, 0.0, 5.0], [2.0, 0.0, 0.0], [0.0, -8.0, 6.0]])  # N
    d, active = unloading_targets(force, np.full(3, 3.0), np.full(3, 500.0))
    assert active.tolist() == [True, False, True]
    np.testing.assert_allclose(d[0], [0.0, 0.0, -2.0 / 500.0])  # (f̄ − |f|)/K along f
    np.testing.assert_array_equal(d[1], 0.0)
    np.testing.assert_allclose(d[2], -7.0 / 500.0 * np.array([0.0, -0.8, 0.6]))


def test_qp_tracks_a_feasible_target():
    rng = np.random.default_rng(0)
    for _ in range(20):
        jac = rng.normal(0.0, 0.05, (5, 3, 22))
        dq_true = rng.uniform(-0.05, 0.05, 22)
        d = np.einsum("kij,j->ki", jac, dq_true)
        dq = solve_fingertip_qp(jac, d, np.ones(5), np.zeros(22), -np.ones(22), np.ones(22),
                                lambda_reg=1e-9, lambda_smooth=0.0)  # fmt: skip
        err = np.einsum("kij,j->ki", jac, dq) - d
        assert np.linalg.norm(err) < 1e-4 * np.linalg.norm(d)


def test_qp_respects_limits_and_is_optimal_on_random_problems():
    rng = np.random.default_rng(1)
    lo, hi = np.array([C.HAND_RANGE[C.hand_joint_key(j)] for j in C.HAND_JOINTS]).T
    for _ in range(200):
        jac = rng.normal(0.0, 0.05, (5, 3, 22))
        d = rng.normal(0.0, 0.01, (5, 3))
        w = rng.uniform(0, 1, 5) * (rng.random(5) < 0.7)
        q_nom = rng.uniform(lo - 0.1, hi + 0.1)  # some nominal targets out of range
        prev = rng.uniform(-0.2, 0.2, 22)
        step, lr, ls = rng.uniform(0.01, 0.1), 10 ** rng.uniform(-6, -3), 10 ** rng.uniform(-5, -2)
        q_nom_c, lb, ub = qp_bounds(q_nom, prev, lo, hi, step)
        dq = solve_fingertip_qp(jac, d, w, prev, lb, ub, lr, ls)
        assert np.all((q_nom_c + dq >= lo - 1e-12) & (q_nom_c + dq <= hi + 1e-12))
        feasible = (prev + step >= lo - q_nom_c) & (prev - step <= hi - q_nom_c)
        assert np.all(np.abs(dq - prev)[feasible] <= step + 1e-9)
        # KKT of the box QP: zero gradient inside, pointing outward at an active bound
        grad = np.einsum("k,kji,kjl,l->i", w, jac, jac, dq) - np.einsum("k,kji,kj->i", w, jac, d)
        grad += lr * dq + ls * (dq - prev)
        tol = 1e-6 * (np.max(w) * 0.05**2 * 15 + lr + ls)
        at_lb, at_ub = dq <= lb + 1e-9, dq >= ub - 1e-9
        assert np.all(np.abs(grad[~at_lb & ~at_ub]) <= tol)
        assert np.all(grad[at_lb & ~at_ub] >= -tol) and np.all(grad[at_ub & ~at_lb] <= tol)


def test_qp_is_exactly_zero_below_the_force_limit_then_relaxes(env):
    qp = FingertipForceQP(env.model, "right", ComplianceParams(force_limit_n=3.0))
    q_nom = (qp.q_lo + qp.q_hi) / 2  # inside every joint range
    light = np.zeros((5, 6))
    light[:, :3] = [1.5, -1.0, 2.0]  # |f| = 2.7 N < f̄ on every pad
    dq, q_cmp = qp.step(env.data, light, q_nom)
    assert np.all(dq == 0.0) and np.all(q_cmp == q_nom)
    heavy = light.copy()
    heavy[1, :3] = [0.0, 0.0, 9.0]  # index pad pushes 9 N along its normal
    dq, _ = qp.step(env.data, heavy, q_nom)
    assert np.abs(dq).max() > 0.0
    sizes = [np.abs(qp.step(env.data, light, q_nom)[0]).max() for _ in range(200)]
    assert np.all(np.diff(sizes) <= 0.0) and sizes[-1] < 1e-6  # gradual, toward 0


def test_pad_jacobian_matches_finite_differences(env):
    m = env.model
    d = mujoco.MjData(m)
    d.qpos[:] = env.data.qpos
    joints = [m.joint(f"right_{j}") for j in C.HAND_JOINTS]
    qadr = np.array([j.qposadr[0] for j in joints])
    dofs = np.array([j.dofadr[0] for j in joints])
    sites = np.array([m.site(s).id for s in C.PAD_SITES[5:]])
    d.qpos[qadr] = np.random.default_rng(2).uniform(0.1, 0.8, 22)
    mujoco.mj_forward(m, d)
    jac = pad_jacobians(m, d, sites, dofs)
    fd, eps = np.zeros_like(jac), 1e-6
    q0 = d.qpos.copy()
    for i, a in enumerate(qadr):
        pos = []
        for sgn in (1, -1):
            d.qpos[:] = q0
            d.qpos[a] += sgn * eps
            mujoco.mj_kinematics(m, d)
            pos.append(d.site_xpos[sites].copy())
        fd[:, :, i] = (pos[0] - pos[1]) / (2 * eps)
    np.testing.assert_allclose(jac, fd, atol=1e-8)
    assert np.abs(jac).max() > 0.05  # the fingers really move the pads


# ------------------------------------------------------------------------- on the robot
def test_wrist_wrench_is_what_the_hand_exerts_and_admittance_yields(env):
    env.reset(seed=0)
    layer = ComplianceLayer(env)
    a = hold_action(env)
    for _ in range(3):
        env.step(a)
    np.testing.assert_allclose(layer.wrist_wrench(1), 0.0, atol=0.3)  # gravity compensated
    flange = env.model.site_bodyid[env.model.site("right_wrist_ft").id]
    env.data.xfrc_applied[flange, :3] = [12.0, 0.0, 0.0]  # something pushes the hand +x
    env.step(a)
    w = layer.wrist_wrench(1)
    env.data.xfrc_applied[flange] = 0.0
    np.testing.assert_allclose(w[:3], [-12.0, 0.0, 0.0], atol=0.5)
    dx = layer.arms[1].step(w, env.dt)
    assert dx[0] > 0 and abs(dx[1]) < 1e-12  # the EE gives way along the push


def test_rotational_admittance_turns_the_ee_with_an_applied_torque(env):
    p = ComplianceParams(rot_stiffness_nm_per_rad=10.0, rot_inertia_kgm2=0.02,
                         rot_damping_nms_per_rad=2 * np.sqrt(10.0 * 0.02), deadband_nm=0.3)  # fmt: skip
    adm = ArmAdmittance(p)
    x = [adm.step([0, 0, 0, 0.0, -0.8, 0.1], 0.05) for _ in range(200)]
    np.testing.assert_allclose(x[-1], [0, 0, 0, 0, 0.05, 0], atol=1e-9)  # (0.8 − 0.3)/10
    env.reset(seed=0)
    layer = ComplianceLayer(env, p)
    a = hold_action(env)
    flange = env.model.site_bodyid[env.model.site("right_wrist_ft").id]
    env.data.xfrc_applied[flange, 3:] = [0.0, 0.0, 0.8]  # something twists the hand about +z
    env.step(a)
    env.data.xfrc_applied[flange] = 0.0
    np.testing.assert_allclose(layer.wrist_wrench(1)[3:], [0.0, 0.0, -0.8], atol=0.05)
    out = layer.regulate(a)
    dtheta = layer.dx[1][3:]
    assert dtheta[2] > 0 and np.abs(dtheta[:2]).max() < 0.1 * dtheta[2]
    r_nom, r_cmp = rot6d_to_mat(a[12:18]), rot6d_to_mat(out[12:18])
    np.testing.assert_allclose(r_cmp @ r_nom.T, rotvec_to_mat(dtheta), atol=1e-9)


def rollout(env, params: ComplianceParams | None, steps: int = 70):
    """Right index and middle pad forces N (n, 2) under cap_press_turn(depth 2 cm), run
    nominally (params None) or through the layer, until `steps` or a failure."""
    env.reset(seed=0)
    layer = ComplianceLayer(env, params) if params else None
    force, info = [], {}
    for nominal, _ in zip(cap_press_turn(env, depth_m=0.02), range(steps), strict=False):
        action = layer.regulate(nominal) if layer else nominal
        if layer:
            assert np.all(action[40:62] >= env.action_space.low[40:62])
            assert np.all(action[40:62] <= env.action_space.high[40:62])
        _, _, terminated, _, info = env.step(action)
        force.append(info["fingertip_force"][6:8])
        if terminated:
            break
    return np.array(force), info["failure"]


def test_compliant_commands_press_the_cap_more_gently(env):
    nominal, nominal_failure = rollout(env, None)
    compliant, failure = rollout(env, ComplianceParams())
    hand_only, hand_failure = rollout(env, ComplianceParams(deadband_n=1e6))  # arm off
    n = len(nominal)  # compare over the same steps (the nominal press may crush the cap)
    print(f"over {n} steps, mean index/middle force N: nominal {nominal.mean(0)} "
          f"(failure {nominal_failure}), compliant {compliant[:n].mean(0)} (failure "
          f"{failure}), hand QP only {hand_only[:n].mean(0)} (failure {hand_failure})")  # fmt: skip
    assert nominal.max() > 15.0  # the nominal press goes through the cap
    assert failure is None and len(compliant) == 70
    assert np.all(compliant[:n].mean(0) < 0.7 * nominal.mean(0))
    # the hand QP alone helps less: the press runs along the fingers, where joint motion
    # barely moves the tips
    assert hand_only[:n].sum(1).mean() < 0.85 * nominal.sum(1).mean()
