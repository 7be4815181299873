"""The compiled per-step kernels (sensing, task checks, the IK, the env's action and state) give
the numbers of the numpy expressions they replaced, bit for bit, on live task states. The references below are
those expressions, kept here as the definition the kernels are held to."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from haco_bench.control.actions import action_bounds, clip_action, validate_action
from haco_bench.control.ik import (
    COLLISION_DETECTION_DISTANCE,
    COLLISION_GAIN,
    COLLISION_MIN_DISTANCE,
    ArmIK,
)
from haco_bench.envs.assembly import check_and_clip
from haco_bench.envs.base import HACoEnv
from haco_bench.expert import scripted_plan
from haco_bench.sensing.haptics import deformation_maps, fingertip_wrench, pad_readings
from haco_bench.sensing.pad_kernel import force_terms
from haco_bench.sim import constants as C
from haco_bench.sim.contacts import contact_forces, normal_forces
from haco_bench.tasks.base import (
    compiled_model,
    geom_sets_touch,
    robot_normal_forces,
    task_class,
)
from haco_bench.tasks.draw_balloon import DrawBalloonSpec, DrawingScore, template_strokes
from haco_bench.tasks.spec import load_spec

TASKS = ["unscrew_cap", "draw_balloon", "squeeze_toothpaste", "open_book", "insert_card"]


def _live_states(task: str, steps: int = 60, seed: int = 0):
    """The env after each step of the task's scripted plan (contacts, loads, slips)."""
    env = HACoEnv(task=task, cameras=())
    env.reset(seed=seed)
    plan = scripted_plan(task)(env)
    for _ in range(steps):
        _, _, terminated, _, _ = env.step(next(plan))
        yield env
        if terminated:
            break
    env.close()


def contacts_between(geoms: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(ncon,) bool: which contacts (rows of their (ncon, 2) geom pairs) are between a geom
    of ``first`` and one of ``second`` ((ngeom,) bool masks), either way round."""
    return (first[geoms] & second[geoms[:, ::-1]]).any(axis=1)


def _robot_normal_forces_ref(model, data, group_of_geom, n_groups, robot_geom):
    out = np.zeros(n_groups)
    g = data.contact.geom[: data.ncon]
    hit = np.flatnonzero(contacts_between(g, group_of_geom >= 0, robot_geom))
    if hit.size:
        grp = group_of_geom[g[hit]].max(axis=1)
        np.add.at(out, grp, normal_forces(model, data, hit))
    return out


@pytest.mark.parametrize("task", TASKS)
def test_pad_readings_and_contact_scans_equal_their_numpy_definitions(task: str) -> None:
    loaded = 0
    for env in _live_states(task):
        m, d, suite = env.model, env.data, env.haptics
        mask = np.ones(len(suite.pads.sites), np.float32)
        mask[3] = 0.0  # a dropped pad reads zero
        wrench, masked, deform = pad_readings(m, d, suite.pads, suite.res, mask)
        assert np.array_equal(wrench, fingertip_wrench(m, d, suite.pads))
        assert np.array_equal(masked, wrench * mask[:, None])
        ref = deformation_maps(d, suite.pads, suite.res).astype(np.float32)
        assert np.array_equal(deform, ref * mask[:, None, None])
        loaded += int(np.count_nonzero(deform))
        robot = env.task.robot_geom if hasattr(env.task, "robot_geom") else None
        if robot is not None:
            groups = np.where(robot, -1, np.arange(m.ngeom) % 3)  # every other geom grouped
            got = robot_normal_forces(m, d, groups, 3, robot)
            assert np.array_equal(got, _robot_normal_forces_ref(m, d, groups, 3, robot))
            others = ~robot
            g = d.contact.geom[: d.ncon]
            assert geom_sets_touch(d, robot, others) == bool(
                contacts_between(g, robot, others).any()
            )
    assert loaded > 0  # some pad was indented


def test_unscrew_cap_shell_loads_equal_their_numpy_definition() -> None:
    for env in _live_states("unscrew_cap", 80):
        task, m, d = env.task, env.model, env.data
        out = np.zeros(3)
        g = d.contact.geom[: d.ncon]
        hit = np.flatnonzero(contacts_between(g, task.load_group >= 0, task.robot_geom))
        if hit.size:
            axis = d.xmat[task.bottle].reshape(3, 3)[:, 2]
            radial = (g[hit] == task.wall).any(axis=1) & (
                np.abs(d.contact.frame[hit, :3] @ axis) < 0.5
            )
            part = np.where(task.load_group[g[hit]].max(axis=1) == 1, 2, np.where(radial, 0, 1))
            np.add.at(out, part, normal_forces(m, d, hit))
        assert task.shell_loads(m, d) == tuple(out.tolist())
        pull = 0.0
        if task.threaded(d) and d.nefc and d.efc_type[0] == mujoco.mjtConstraint.mjCNSTR_EQUALITY:
            if d.efc_id[0] == task.eq_thread:
                pull = float(max(0.0, -d.efc_force[0]))
        assert task.axial_pull_n(d) == pull


def test_draw_balloon_contact_scan_equals_its_numpy_definition() -> None:
    held = inked = 0
    for env in _live_states("draw_balloon", 120):
        task, m, d = env.task, env.model, env.data
        got = task._scan_contacts(m, d)
        con, n = d.contact, d.ncon
        g = con.geom[:n]
        skin0 = g[:, 0] == task.skin
        other = np.where(skin0, g[:, 1], g[:, 0])
        skin = np.flatnonzero((skin0 | (g[:, 1] == task.skin)) & ~task.stand_geom[other])
        grip = np.flatnonzero(contacts_between(g, task.pen_geom, task.right_hand_geom))
        if len(skin):
            fn, oth = normal_forces(m, d, skin), other[skin]
            depth = np.maximum(-con.dist[skin], 0.0)
            assert got["pop"] == float(np.max(fn / task._f_pop[oth]))
            assert got["deform"] == float(np.max(depth / task._d_max[oth]))
            tip = np.flatnonzero(oth == task.tip)
            if len(tip):
                k = tip[np.argmax(fn[tip])]
                assert got["tip_f"] == pytest.approx(float(fn[tip].sum()), rel=1e-12)
                assert got["tip_pen"] == float(depth[k])
                assert np.array_equal(got["point"], con.pos[skin[k]])
                inked += 1
        assert got["touch"] == (len(grip) > 0)
        if len(grip):
            carry = float(con.friction[grip, 0] @ normal_forces(m, d, grip))
            assert got["held"] == (carry >= task.pen_weight_n)
            held += got["held"]
    assert held > 0 and inked > 0


def test_squeeze_toothpaste_brush_lift_equals_its_numpy_definition() -> None:
    lifted = 0
    for env in _live_states("squeeze_toothpaste", 80):
        task, m, d = env.task, env.model, env.data
        g = d.contact.geom[: d.ncon]
        hit = np.flatnonzero(contacts_between(g, task.brush_geom_mask, task.robot_geom))
        lift = 0.0
        if hit.size:
            f = contact_forces(m, d, hit)[:, None, :3]
            up = np.matmul(f, d.contact.frame[hit].reshape(-1, 3, 3))[:, 0, 2]
            second = task.brush_geom_mask[g[hit, 1]].tolist()
            for z, brush_is_second in zip(up.tolist(), second, strict=True):
                lift += z if brush_is_second else -z
        assert task.brush_lift_n(m, d) == lift
        lifted += lift > 0
    assert lifted > 0


def test_drawing_score_equals_its_numpy_definition() -> None:
    spec = load_spec(DrawBalloonSpec, "draw_balloon")
    template = np.concatenate(template_strokes(spec.template))
    score = DrawingScore(template, spec.ink.line_radius_m)
    covered = np.zeros(score._x.shape, bool)
    on = np.zeros(len(score.shifts))
    rng = np.random.default_rng(0)
    for k in range(60):  # ink along the template, off it, and repeated
        uv = template[rng.integers(len(template))] + rng.normal(0, 0.002, 2)
        score.add(uv)
        d2 = (score._x - uv[0]) ** 2 + (score._y - uv[1]) ** 2
        covered |= d2 <= score.r_cover2
        on += d2.min(axis=1) <= score.r_on2
        assert np.array_equal(score.covered, covered) and np.array_equal(score.on, on)
        assert np.array_equal(score.n_covered, covered.sum(axis=1))
        cov, prec = covered.mean(axis=1), on / (k + 1)
        s = np.minimum(cov / spec.template.coverage, prec / spec.template.precision)
        best = int(np.argmax(s))
        want = (float(cov[best]), float(prec[best]), float(min(s[best], 1.0)))
        assert score.best(spec.template.coverage, spec.template.precision) == want


def test_action_check_and_clip_equal_validate_and_clip() -> None:
    low, high = (b.astype(np.float64) for b in action_bounds())
    rng = np.random.default_rng(0)
    for dtype in (np.float64, np.float32):
        for _ in range(200):
            a = rng.uniform(low - 0.3, high + 0.3).astype(dtype)  # some entries out of range
            out = np.empty(a.size)
            n = check_and_clip(a, low, high, out)
            want, want_n = clip_action(validate_action(a), low, high)
            assert n == want_n and np.array_equal(out, want)
        a[7] = np.nan
        assert check_and_clip(a, low, high, np.empty(a.size)) == -1


def test_force_terms_equal_norm_and_sum() -> None:
    rng = np.random.default_rng(0)
    for _ in range(500):
        w = rng.normal(size=(10, 6)) * rng.uniform(0.01, 20)
        w[rng.random(10) < 0.4] = 0.0  # unloaded pads
        force = np.empty(10, np.float32)
        excess = force_terms(w, 3.0, force)
        ref = np.linalg.norm(w[:, :3], axis=1)
        assert np.array_equal(force, ref.astype(np.float32))
        assert excess == float(np.maximum(ref - 3.0, 0.0).sum())


def test_state_vector_is_the_concatenated_joint_and_ee_readings() -> None:
    for env in _live_states("open_book", 5):
        d, s = env.data, env._ee_sites
        ee = np.concatenate([d.site_xpos[s], d.site_xmat[s][:, [0, 3, 6, 1, 4, 7]]], axis=1)
        want = np.concatenate([d.qpos[env._q_state], d.qvel[env._v_state], ee.ravel()])
        assert np.array_equal(env._observation()["state"], want.astype(np.float32))


def _card_geometry_ref(task, data) -> dict[str, float]:
    """InsertCard's geometry of B on A in numpy, as it was written before it ran on floats."""
    a0, a1 = task.a.ends(data)
    b0, b1 = task.b.ends(data)
    axis = (a1 - a0)[:2]
    length = float(np.linalg.norm(axis))
    axis /= length
    s0, s1 = (float(np.dot((p - a0)[:2], axis)) for p in (b0, b1))
    overlap = max(0.0, min(max(s0, s1), length) - max(min(s0, s1), 0.0))
    bdir = (b1 - b0)[:2]
    cross = axis[0] * bdir[1] - axis[1] * bdir[0]
    m = (0.5 * (b0 + b1))[:2] - a0[:2]
    return {
        "inserted": overlap / task.spec.card.length_m,
        "yaw_deg": float(np.degrees(np.arctan2(abs(cross), float(np.dot(axis, bdir))))),
        "offset_m": float(abs(axis[0] * m[1] - axis[1] * m[0])),
    }


def test_card_geometry_and_page_loads_equal_their_numpy_definitions() -> None:
    for env in _live_states("insert_card", 80):
        task, d = env.task, env.data
        assert task.geometry(d) == _card_geometry_ref(task, d)
        for card in (task.a, task.b):
            plastic = np.abs(d.plastic[env.model.jnt_plasticadr[card.hinges]])
            assert card.crease_deg(env.model, d) == float(np.degrees(plastic.max()))
    loaded = 0
    for env in _live_states("open_book", 80):
        ph, m, d = env.task.physics, env.model, env.data
        got = ph.hinge_normal_loads(m, d)  # (runs mj_rnePostConstraint)
        f = d.cfrc_int[ph.plates, 3:]
        normal = d.xmat[ph.plates].reshape(-1, 3, 3)[:, :, 2]
        assert np.array_equal(got, np.abs(np.einsum("ij,ij->i", f, normal)))
        loaded += int(got.max() > 0)
    assert loaded > 0


def _ik_terms_ref(ik: ArmIK, targets, step: float):
    """The IK's weighted residual, collision rows and forward kinematics through the
    Python bindings, one MuJoCo call at a time (what the kernels call from compiled code)."""
    m, d = ik.model, ik.data
    jac, err, quat = np.empty((12, m.nv)), np.empty(12), np.empty((3, 4))
    for k, (site, (pos, rot)) in enumerate(zip(ik._sites, targets, strict=True)):
        mujoco.mj_jacSite(m, d, jac[6 * k : 6 * k + 3], jac[6 * k + 3 : 6 * k + 6], site)
        mujoco.mju_mat2Quat(quat[0], rot.ravel())
        mujoco.mju_mat2Quat(quat[1], d.site_xmat[site])
        mujoco.mju_subQuat(quat[2, :3], quat[0], quat[1])
        mujoco.mju_mulMatVec3(err[6 * k + 3 : 6 * k + 6], d.site_xmat[site], quat[2, :3])
        err[6 * k : 6 * k + 3] = pos - d.site_xpos[site]
    w = ik._cost
    weighed = (w[:, None] * jac, w * err)
    mujoco.mj_collision(m, d)
    n, con = d.ncon, d.contact
    nearest: dict[tuple[int, int], int] = {}  # a pair's contact of least distance
    for i in range(n):
        pair = tuple(con.geom[i].tolist())
        if con.dist[i] < COLLISION_DETECTION_DISTANCE and (
            pair not in nearest or con.dist[i] < con.dist[nearest[pair]]
        ):
            nearest[pair] = i
    G, h = [], []
    for (g1, g2), i in nearest.items():
        normal, dist = con.frame[i, :3], con.dist[i]
        jacs = []
        for g, sign in ((g1, -1.0), (g2, 1.0)):
            j = np.empty((3, m.nv))
            mujoco.mj_jac(m, d, j, None, con.pos[i] + sign * 0.5 * dist * normal, m.geom_bodyid[g])
            jacs.append(j)
        G.append(normal @ (jacs[0] - jacs[1]))
        gap = dist - COLLISION_MIN_DISTANCE
        h.append(COLLISION_GAIN * gap / step if gap > 0 else 0.0)
    moved = mujoco.MjData(m)
    moved.qpos[:] = d.qpos + 0.01
    mujoco.mj_kinematics(m, moved)
    mujoco.mj_comPos(m, moved)
    return weighed, (np.array(G).reshape(-1, m.nv), np.array(h)), moved


def test_ik_kernels_equal_their_one_call_at_a_time_definitions() -> None:
    ik = ArmIK(dt=0.04)
    rng = np.random.default_rng(3)
    with_rows = 0
    for _ in range(100):
        ik.reset(np.array(C.ARM_HOME * 2) + rng.uniform(-1.0, 1.0, 12))
        targets = [(p + rng.normal(0, 0.01, 3), r @ _rot(rng)) for p, r in ik.ee_poses()]
        (wj, we), (G, h), moved = _ik_terms_ref(ik, targets, 0.04)
        got_wj, got_we = ik._residual(targets)
        assert np.array_equal(got_wj, wj) and np.array_equal(got_we, we)
        got_G, got_h = ik._collision_rows(0.04)
        assert np.array_equal(got_G, G) and np.array_equal(got_h, h)
        with_rows += h.size > 0
        ik.data.qpos[:] += 0.01
        ik._update()
        for field in ("xpos", "xmat", "site_xpos", "site_xmat", "cdof", "subtree_com"):
            assert np.array_equal(getattr(ik.data, field), getattr(moved, field)), field
    assert with_rows >= 10  # the collision rows were exercised


def _rot(rng: np.random.Generator) -> np.ndarray:
    """A small random rotation (3, 3)."""
    q = np.r_[1.0, rng.normal(0, 0.02, 3)]
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    return mat.reshape(3, 3)


@pytest.mark.parametrize("task", ["unscrew_cap", "squeeze_toothpaste"])
def test_scans_reading_constraint_rows_refuse_a_pyramidal_cone(task: str) -> None:
    cls = task_class(task)
    t = cls()
    model = copy.deepcopy(compiled_model(cls, t.spec))
    model.opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    with pytest.raises(ValueError, match="elliptic"):
        t.bind(model)
