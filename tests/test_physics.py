"""The model in MJX: standing under a joint PD, and agreement with MuJoCo C."""

import jax
import mujoco
import numpy as np
import pytest

from mjxplan import robot as robot_lib
from mjxplan import rollout

SECOND = 500                                        # physics steps per second at 2 ms


@pytest.fixture(scope="module")
def hold_one_second(go2):
    """PD hold for 1 s in MJX, compiled once for the module."""
    assert go2.mj_model.opt.timestep == pytest.approx(0.002)
    return jax.jit(lambda d: rollout.pd_hold(go2, d, SECOND))


def test_pd_stand_five_seconds(go2, hold_one_second):
    d = rollout.init_data(go2)
    path = []
    for _ in range(5):
        d, base = hold_one_second(d)
        path.append(np.asarray(base))
    path = np.concatenate(path)                     # [2500, 3]
    assert np.isfinite(path).all()
    settled = path[SECOND // 2:SECOND, 2].mean()
    height_dev = np.abs(path[SECOND:, 2] - settled).max()
    drift = np.linalg.norm(path[-1, :2] - path[SECOND, :2])
    print(f"\nsettled height {settled:.4f} m, max deviation {height_dev * 100:.2f} cm, "
          f"xy drift over 4 s {drift * 100:.2f} cm")
    assert 0.25 < settled < 0.30
    assert height_dev < 0.02
    assert drift < 0.01


def test_mjx_matches_mujoco_c(go2, hold_one_second):
    """The same PD loop from the same perturbed state: base paths within 5 mm over 1 s."""
    rng = np.random.default_rng(1)
    qpos = rollout.settle_qpos(go2, seconds=0.5)
    qpos[go2.ids.joint_qpos] += rng.uniform(-0.1, 0.1, (4, 3))
    qpos[2] += 0.02
    qvel = np.zeros(go2.mj_model.nv)
    qvel[:6] = rng.uniform(-0.3, 0.3, 6)

    m = go2.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    c_path = np.empty((SECOND, 3))
    q_ref = go2.home_qpos[go2.ids.joint_qpos]
    for i in range(SECOND):
        tau = robot_lib.joint_pd_torques(d.qpos[go2.ids.joint_qpos], d.qvel[go2.ids.joint_dof],
                                         q_ref, rollout.HOLD_KP, rollout.HOLD_KD, go2.torque_limit)
        d.ctrl[:] = go2.ctrl_from_leg_torques(np.asarray(tau))
        mujoco.mj_step(m, d)
        c_path[i] = d.qpos[:3]

    _, mjx_path = hold_one_second(rollout.init_data(go2, qpos, qvel))
    err = np.abs(np.asarray(mjx_path) - c_path).max()
    print(f"\nmax |MJX - MuJoCo C| base position over 1 s: {err * 1000:.3f} mm")
    assert err < 0.005
