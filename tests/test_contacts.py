"""`sim.contacts` gives what `mj_contactForce` gives, bit for bit, for every contact."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haco_bench.envs.base import HACoEnv
from haco_bench.expert import scripted_plan
from haco_bench.sim.contacts import contact_forces, normal_forces


def _reference(model, data) -> np.ndarray:
    out = np.zeros((data.ncon, 6))
    for cid in range(data.ncon):
        mujoco.mj_contactForce(model, data, cid, out[cid])
    return out


@pytest.mark.parametrize("task", ["insert_card", "squeeze_toothpaste"])
def test_gathered_forces_equal_mj_contact_force(task: str) -> None:
    env = HACoEnv(task=task, cameras=())
    env.reset(seed=0)
    plan = scripted_plan(task)(env)
    seen = 0
    for _ in range(40):
        env.step(next(plan))
        ids = np.arange(env.data.ncon)
        ref = _reference(env.model, env.data)
        got = contact_forces(env.model, env.data, ids)
        assert np.array_equal(got, ref)
        assert np.array_equal(normal_forces(env.model, env.data, ids), ref[:, 0])
        sub = ids[::3]  # any subset, in any order
        assert np.array_equal(contact_forces(env.model, env.data, sub[::-1]), ref[sub[::-1]])
        seen += int(np.count_nonzero(ref[:, 0]))
    assert seen > 0  # some contacts carried force
    env.close()


def _box_on_plane(cone: str, condim: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
    xml = f"""<mujoco><option cone="{cone}"/><worldbody>
      <geom type="plane" size="1 1 .1" condim="{condim}"/>
      <body pos="0 0 .05"><freejoint/><geom type="box" size=".05 .05 .05" condim="{condim}"/>
      </body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qvel[0] = 0.3  # sliding: tangential forces too
    mujoco.mj_step(model, data, 20)
    return model, data


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
@pytest.mark.parametrize("condim", [1, 3, 4, 6])
def test_every_cone_and_condim(cone: str, condim: int) -> None:
    model, data = _box_on_plane(cone, condim)
    assert data.ncon > 0
    ids = np.arange(data.ncon)
    ref = _reference(model, data)
    assert np.array_equal(contact_forces(model, data, ids), ref)
    assert np.array_equal(normal_forces(model, data, ids), ref[:, 0])
    assert contact_forces(model, data, ids[:0]).shape == (0, 6)
