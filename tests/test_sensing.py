"""Haptic sensing against known physics: pad wrench, deformation maps, joint torques."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.envs.base import HACoEnv
from haco_bench.expert import scripted_plan
from haco_bench.sensing import (
    History,
    Pads,
    deformation_map,
    deformation_maps,
    fingertip_wrench,
    hand_joint_torques,
)
from haco_bench.sensing.haptics import pad_grid
from haco_bench.sim import constants as C
from haco_bench.sim.hand import add_hand, add_hand_actuators

G = 9.81
R_PAD, H_PAD = C.PAD_RADIUS["finger"], C.PAD_HALFLEN["finger"]
PAD_MASS = 1.0  # kg, carried by the slide body
# Pad frame of the test site: z points down (from the pad toward the surface), x = world x,
# y = z × x = world -y: a 180° turn about world x.
SITE_QUAT_DOWN = (0.0, 1.0, 0.0, 0.0)


def _new_spec() -> mujoco.MjSpec:
    """Empty spec with the scene's physics options (haco_bench.sim.scene.new_spec)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    o = spec.option
    o.timestep = 0.002
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.impratio = 10.0
    o.gravity = (0.0, 0.0, -G)
    return spec


def _quat(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(rot, float).ravel())
    return q


def _tilted_pad_frame(tilt: float, roll: float = 0.2) -> np.ndarray:
    """Site quat of a pad frame on a pad tilted by `tilt` about world y: x along the pad
    axis (toward its lowered end), z its outward normal toward the surface rolled by
    `roll` about x, y = z × x. The roll makes the frame no half-turn (R ≠ Rᵀ), so a
    transposed rotation cannot pass unnoticed."""
    x = np.array([np.cos(tilt), 0.0, -np.sin(tilt)])
    z = np.array([-np.sin(tilt), 0.0, -np.cos(tilt)])
    z = np.cos(roll) * z + np.sin(roll) * np.cross(x, z)
    y = np.cross(z, x)
    rot = np.column_stack([x, y, z])
    assert not np.allclose(rot, rot.T)
    return _quat(rot)


def _press_model(
    surface: str = "box", tilt: float = 0.0, site_pos=(0.0, 0.0, 0.0), site_quat=SITE_QUAT_DOWN
) -> mujoco.MjModel:
    """A right-hand fingertip pad on a vertical slide above a fixed box (or plane) at z=0.

    `tilt` (rad) lowers the pad's +x end so that only one end touches (a single contact);
    a second, identical pad far above never touches anything.
    """
    spec = _new_spec()
    w = spec.worldbody
    if surface == "box":
        w.add_geom(
            name="surface",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=(0.05, 0.05, 0.01),
            pos=(0, 0, -0.01),
        )
    else:
        w.add_geom(name="surface", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(0.1, 0.1, 0.01))
    c, s = np.cos(tilt), np.sin(tilt)
    pad = dict(
        type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=(R_PAD, 0, 0), solref=C.PAD_SOLREF,
        friction=C.PAD_FRICTION, condim=C.PAD_CONDIM,
    )  # fmt: skip
    b = w.add_body(name="finger", pos=(0, 0, R_PAD + H_PAD * s + 0.001))
    b.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=(0, 0, 1))
    b.add_geom(
        name="pad",
        fromto=(-H_PAD * c, 0, H_PAD * s, H_PAD * c, 0, -H_PAD * s),
        mass=PAD_MASS,
        **pad,
    )
    b.add_site(name="pad_site", pos=site_pos, quat=site_quat)
    idle = w.add_body(name="idle", pos=(0.0, 0.0, 0.5))
    idle.add_geom(name="idle_pad", fromto=(-H_PAD, 0, 0, H_PAD, 0, 0), mass=0.01, **pad)
    idle.add_site(name="idle_site", quat=SITE_QUAT_DOWN)
    return spec.compile()


def _pads(model: mujoco.MjModel) -> Pads:
    pad_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
    pad_of_geom[model.geom("pad").id] = 0
    pad_of_geom[model.geom("idle_pad").id] = 1
    sites = np.array([model.site("pad_site").id, model.site("idle_site").id])
    # as HapticSuite: the capsule's half length with its caps
    return Pads(pad_of_geom, sites, np.full(2, H_PAD + R_PAD), np.full(2, R_PAD))


def _press(model: mujoco.MjModel, push_n: float, settle_s: float = 1.0) -> mujoco.MjData:
    """Push the slide body down with `push_n` on top of its weight and let it settle."""
    data = mujoco.MjData(model)
    data.xfrc_applied[model.body("finger").id, 2] = -push_n
    mujoco.mj_step(model, data, round(settle_s / model.opt.timestep))
    assert np.all(np.abs(data.qvel) < 1e-6), "the pad has not settled"
    return data


# ------------------------------------------------------------------------------ wrench
@pytest.mark.parametrize("surface", ["box", "plane"])  # pad is geom1 on a box, geom2 on a plane
@pytest.mark.parametrize("push_n", [2.0, 20.0])
def test_pad_wrench_reads_known_normal_force(surface: str, push_n: float) -> None:
    model = _press_model(surface)
    data = _press(model, push_n)
    pads = _pads(model)
    pad_geom = model.geom("pad").id
    touching = [pad_geom in data.contact.geom[i] for i in range(data.ncon)]
    assert data.ncon > 0 and all(touching)
    order = data.contact.geom[0].tolist()
    assert order == ([pad_geom, 0] if surface == "box" else [0, pad_geom])  # both sign branches

    w = fingertip_wrench(model, data, pads)  # (2, 6)
    expected = PAD_MASS * G + push_n
    assert w.shape == (2, 6)
    assert w[0, 2] == pytest.approx(expected, rel=0.05)  # the pad pushes along its +z
    assert np.abs(w[0, :2]).max() < 1e-3 * expected  # no tangential load on a level surface
    # Contacts are centred under the site (symmetric about the pad centre): no torque.
    assert np.abs(w[0, 3:]).max() < 1e-3 * expected * R_PAD
    np.testing.assert_array_equal(w[1], 0.0)  # the idle pad touches nothing


@pytest.mark.parametrize("phi", [0.3, -0.5])
def test_pad_wrench_in_rotated_site_frame(phi: float) -> None:
    """Site frame turned by φ about its x: the same push reads (0, W sin φ, W cos φ)."""
    c, s = np.cos(np.pi + phi), np.sin(np.pi + phi)
    model = _press_model(site_quat=_quat([[1, 0, 0], [0, c, -s], [0, s, c]]))
    data = _press(model, 5.0)
    pads = _pads(model)
    w = fingertip_wrench(model, data, pads)[0]
    weight = PAD_MASS * G + 5.0
    np.testing.assert_allclose(
        w[:3], [0.0, weight * np.sin(phi), weight * np.cos(phi)], rtol=0.02, atol=1e-3
    )


@pytest.mark.parametrize("surface", ["box", "plane"])
def test_pad_torque_is_lever_times_force(surface: str) -> None:
    """A site 4 mm toward the tip from the contact centroid: τ_y = +d·Fz, τ_x = τ_z = 0."""
    d = 0.004
    model = _press_model(surface, site_pos=(d, 0.0, 0.0))
    data = _press(model, 10.0)
    pads = _pads(model)
    w = fingertip_wrench(model, data, pads)[0]
    fz = PAD_MASS * G + 10.0
    assert w[2] == pytest.approx(fz, rel=0.05)
    # arm = contact − site = (−d, 0, a_z) in the pad frame; τ = arm × (0, 0, Fz) = (0, d Fz, 0).
    assert w[4] == pytest.approx(d * fz, rel=0.02)
    assert abs(w[3]) < 1e-3 * d * fz and abs(w[5]) < 1e-3 * d * fz


# -------------------------------------------------------------------- deformation maps
RES = 16


def _maps(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    return deformation_maps(data, _pads(model), RES)


def _single_contact(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, float]:
    """(position in the pad frame (3,), penetration depth m) of the one pad contact."""
    assert data.ncon == 1, f"expected one contact of the tilted pad, got {data.ncon}"
    site = model.site("pad_site").id
    rot = data.site_xmat[site].reshape(3, 3)
    local = rot.T @ (data.contact.pos[0] - data.site_xpos[site])
    return local, -float(data.contact.dist[0])


def test_deformation_zero_without_contact() -> None:
    model = _press_model(tilt=0.15)
    data = mujoco.MjData(model)
    data.qpos[0] = 0.05  # lifted 5 cm
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    maps = _maps(model, data)
    assert maps.shape == (2, RES, RES)
    np.testing.assert_array_equal(maps, 0.0)


def test_deformation_peak_at_contact_cell() -> None:
    """A generic site offset: the argmax cell is the one nearest the projected contact."""
    model = _press_model(
        tilt=0.15, site_pos=(0.0031, 0.0017, 0.0), site_quat=_tilted_pad_frame(0.15)
    )
    data = _press(model, 5.0)
    local, depth = _single_contact(model, data)
    assert depth > 0
    u, v = pad_grid(H_PAD + R_PAD, R_PAD, RES)
    assert u[0] < local[0] < u[-1] and v[0] < local[1] < v[-1]
    nearest = (int(np.argmin(np.abs(u - local[0]))), int(np.argmin(np.abs(v - local[1]))))
    maps = _maps(model, data)
    assert np.unravel_index(np.argmax(maps[0]), maps[0].shape) == nearest
    assert 0.0 < maps[0].max() <= depth * 1e3 * (1 + 1e-9)
    np.testing.assert_array_equal(maps[1], 0.0)


def _centred_on_cell(push_n: float, cell: tuple[int, int]) -> tuple[np.ndarray, float]:
    """Press, then move the (physics-free) site so the contact projects on a cell centre."""
    model = _press_model(tilt=0.15, site_quat=_tilted_pad_frame(0.15))
    data = _press(model, push_n)
    local, depth = _single_contact(model, data)
    u, v = pad_grid(H_PAD + R_PAD, R_PAD, RES)
    site = model.site("pad_site").id
    rot = data.site_xmat[site].reshape(3, 3)
    target_world = data.contact.pos[0] - rot @ np.array([u[cell[0]], v[cell[1]], local[2]])
    model.site_pos[site] += target_world - data.site_xpos[site]  # body frame = world frame
    mujoco.mj_kinematics(model, data)  # sites only; contacts stay those of the settled state
    local, _ = _single_contact(model, data)
    np.testing.assert_allclose(local[:2], [u[cell[0]], v[cell[1]]], atol=1e-12)
    return _maps(model, data)[0], depth


def test_deformation_peak_equals_penetration_and_grows_with_force() -> None:
    cell = (11, 5)
    soft_map, soft_depth = _centred_on_cell(2.0, cell)
    hard_map, hard_depth = _centred_on_cell(30.0, cell)
    for m, depth in ((soft_map, soft_depth), (hard_map, hard_depth)):
        assert np.unravel_index(np.argmax(m), m.shape) == cell
        assert m[cell] == pytest.approx(depth * 1e3, rel=1e-6)  # mm
    assert hard_depth > soft_depth > 0
    assert hard_map.max() > soft_map.max()
    assert np.count_nonzero(hard_map) >= np.count_nonzero(soft_map)  # wider contact patch


def test_deformation_map_synthetic_point() -> None:
    half_len, radius, res = 0.012, 0.008, 16
    u, v = pad_grid(half_len, radius, res)
    np.testing.assert_allclose(u, np.linspace(-half_len, half_len, res + 1)[:-1] + half_len / res)
    np.testing.assert_allclose(v, np.linspace(-radius, radius, res + 1)[:-1] + radius / res)
    i, j, depth = 4, 9, 0.5e-3
    m = deformation_map(np.array([[u[i], v[j]]]), np.array([depth]), radius, u, v)
    assert m.shape == (res, res)
    assert np.unravel_index(np.argmax(m), m.shape) == (i, j)
    assert m[i, j] == pytest.approx(0.5, rel=1e-12)  # mm
    # Hertz-like patch of radius a = sqrt(r δ): δ (1 − ρ²/a²) at distance ρ, 0 beyond a.
    a = np.sqrt(radius * depth)
    rho = u[i + 1] - u[i]
    assert m[i + 1, j] == pytest.approx(0.5 * (1 - rho**2 / a**2), rel=1e-9)
    assert m[i - 1, j] == pytest.approx(m[i + 1, j], rel=1e-9)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    assert np.all(m[(uu - u[i]) ** 2 + (vv - v[j]) ** 2 >= a**2] == 0.0)
    assert np.all(m >= 0.0)
    # No indentation for non-positive depths; overlapping patches take the maximum.
    none = deformation_map(
        np.array([[0.0, 0.0], [u[i], v[j]]]), np.array([0.0, -1e-3]), radius, u, v
    )
    np.testing.assert_array_equal(none, 0.0)
    both = deformation_map(
        np.array([[u[i], v[j]], [u[i], v[j]]]), np.array([depth, 0.2e-3]), radius, u, v
    )
    np.testing.assert_array_equal(both, m)


# -------------------------------------------------------------------- joint torques
FINGERS = ("index", "middle", "ring", "pinky")
BOX_MASS = 0.08
BOX_POS = (0.15, -0.01, 0.518)  # over index..ring (world y −0.03..0.01), past the palm


def _palm_up_quat() -> np.ndarray:
    """Palm +X = world +z (palm up), fingers (+Z) along world +x, palm +Y = world −y."""
    rot = np.column_stack([(0, 0, 1), (0, -1, 0), (1, 0, 0)]).astype(float)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rot.ravel())
    return q


def _hand_model(with_box: bool) -> mujoco.MjModel:
    spec = _new_spec()
    mount = spec.worldbody.add_body(name="mount", pos=(0, 0, 0.5), quat=_palm_up_quat())
    add_hand(mount, "right")
    add_hand_actuators(spec, "right")
    if with_box:
        box = spec.worldbody.add_body(name="box", pos=BOX_POS)
        box.add_freejoint()
        box.add_geom(
            name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=(0.035, 0.025, 0.004),
            mass=BOX_MASS, contype=C.CONTYPE["object"], conaffinity=C.CONAFFINITY["object"],
        )  # fmt: skip
    return spec.compile()


def _settled_torques(
    model: mujoco.MjModel, settle_s: float = 2.0
) -> tuple[np.ndarray, mujoco.MjData]:
    data = mujoco.MjData(model)
    data.ctrl[:] = 0.0  # servo targets: open, flat hand
    mujoco.mj_step(model, data, round(settle_s / model.opt.timestep))
    act = np.array([model.actuator(f"right_{j}_servo").id for j in C.HAND_JOINTS])
    return hand_joint_torques(data, act), data


def test_flexion_is_positive_q_toward_palm_normal() -> None:
    model = _hand_model(with_box=False)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    palm_x = data.xmat[model.body("right_palm").id].reshape(3, 3)[:, 0]
    np.testing.assert_allclose(palm_x, [0, 0, 1], atol=1e-6)
    for f in FINGERS:
        tip = model.site(f"right_{f}_tip").id
        before = data.site_xpos[tip].copy()
        data.qpos[model.joint(f"right_{f}_MCP_FE").qposadr[0]] = 0.3
        mujoco.mj_forward(model, data)
        assert (data.site_xpos[tip] - before) @ palm_x > 0.01, f  # tip moves toward palm +X
        data.qpos[:] = 0.0
        mujoco.mj_forward(model, data)


def test_held_object_shows_in_mcp_torques() -> None:
    """A box lying on the flat fingers of a palm-up hand loads the MCP servos in flexion
    by about its weight times its lever arm about the MCP axes."""
    bare, _ = _settled_torques(_hand_model(with_box=False))
    model = _hand_model(with_box=True)
    loaded, data = _settled_torques(model)
    box_body = model.body("box").id
    box_geom = model.geom("box").id
    assert np.linalg.norm(data.qvel[-6:]) < 1e-3, "the box has not come to rest"
    # The box rests on the fingers: every contact is box-on-finger, none on palm or thumb.
    pairs = [tuple(data.contact.geom[i]) for i in range(data.ncon)]
    others = [
        model.geom(g1 if g2 == box_geom else g2).name for g1, g2 in pairs if box_geom in (g1, g2)
    ]
    assert len(others) >= 2, others
    assert all(n.split("_")[1] in FINGERS[:3] for n in others), others
    touched = {n.split("_")[1] for n in others}

    mcp = [C.HAND_JOINTS.index(f"{f}_MCP_FE") for f in FINGERS]
    delta = loaded[mcp] - bare[mcp]  # (4,) N·m, + = flexion (resisting the pushed-open finger)
    anchors = np.array([data.xanchor[model.joint(f"right_{f}_MCP_FE").id] for f in FINGERS[:3]])
    lever = data.xpos[box_body, 0] - anchors[:, 0].mean()  # horizontal, along the fingers
    assert lever > 0.03
    expected = BOX_MASS * G * lever
    assert delta.sum() > 0
    assert 0.3 * expected < delta.sum() < 3.0 * expected, (delta, expected)
    for f, dtau in zip(
        FINGERS, delta, strict=False
    ):  # digits the box does not touch carry none of it
        if f not in touched:
            assert abs(dtau) < 0.05 * expected, (f, dtau)
        else:
            assert dtau > 0.1 * expected, (f, dtau)


# --------------------------------------------------------------------------- history
def test_history_fill_and_push_oldest_first() -> None:
    h = History(3, (2,))
    assert h.array().shape == (3, 2) and h.array().dtype == np.float32
    h.fill(np.array([7.0, 8.0]))
    np.testing.assert_array_equal(h.array(), [[7, 8], [7, 8], [7, 8]])
    for k in range(1, 5):
        h.push(np.array([k, -k]))
    np.testing.assert_array_equal(h.array(), [[2, -2], [3, -3], [4, -4]])  # oldest first
    snapshot = h.array()
    snapshot[:] = 0  # a copy: the buffer is unchanged
    np.testing.assert_array_equal(h.array()[-1], [4, -4])
    h.fill(np.array([0.5, 0.5]))
    np.testing.assert_array_equal(h.array(), np.full((3, 2), 0.5))


# ------------------------------------------------------------ on a live task, per contact
def _wrench_per_contact(model, data, pads: Pads) -> np.ndarray:
    """fingertip_wrench written out one contact at a time with mj_contactForce."""
    out = np.zeros((len(pads.sites), 6))
    for cid in range(data.ncon):
        g1, g2 = data.contact.geom[cid]
        pad, sign = (pads.of_geom[g1], 1.0) if pads.of_geom[g1] >= 0 else (pads.of_geom[g2], -1.0)
        if pad < 0:
            continue
        f6 = np.zeros(6)
        mujoco.mj_contactForce(model, data, cid, f6)
        frame = data.contact.frame[cid].reshape(3, 3)
        force, torque = sign * frame.T @ f6[:3], sign * frame.T @ f6[3:]
        site = pads.sites[pad]
        torque = torque + np.cross(data.contact.pos[cid] - data.site_xpos[site], force)
        rot = data.site_xmat[site].reshape(3, 3)
        out[pad] += np.concatenate([rot.T @ force, rot.T @ torque])
    return out


def test_suite_wrench_equals_a_per_contact_reading_on_a_live_task() -> None:
    env = HACoEnv(task="draw_balloon", cameras=())
    env.reset(seed=0)
    plan = scripted_plan("draw_balloon")(env)
    loaded = 0
    for _ in range(120):
        env.step(next(plan))
        ref = _wrench_per_contact(env.model, env.data, env.haptics.pads)
        np.testing.assert_allclose(env.haptics.wrench, ref, rtol=1e-9, atol=1e-12)
        loaded += int(np.count_nonzero(np.abs(ref[:, 2]) > 0.01))
    assert loaded > 0  # some pads carried load
    env.close()
