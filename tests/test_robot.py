"""The Go2 model and its analytic kinematics."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxplan import robot as robot_lib
from mjxplan import stand


def test_total_mass(go2):
    assert go2.mass == pytest.approx(15.206, abs=0.01)
    assert go2.mj_model.body_mass.sum() == pytest.approx(15.206, abs=0.01)


def test_ids_follow_leg_order(go2):
    m = go2.mj_model
    for leg_i, leg in enumerate(robot_lib.LEGS):
        for j_i, joint in enumerate(robot_lib.JOINTS_PER_LEG):
            act = go2.ids.actuator[leg_i, j_i]
            assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, act) == f"{leg}_{joint}"
            jnt = m.actuator_trnid[act, 0]
            assert m.jnt_qposadr[jnt] == go2.ids.joint_qpos[leg_i, j_i]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, go2.ids.foot_geom[leg_i]) == f"{leg}_foot"
    np.testing.assert_allclose(go2.torque_limit[:, :2], 23.7)
    np.testing.assert_allclose(go2.torque_limit[:, 2], 45.43)


def test_collision_pairs_only_robot_against_world(go2):
    m = go2.mj_model
    pairs = stand.collision_pairs(m)
    print(f"\nMJX collision pairs ({len(pairs)}): {pairs}")
    robot_geoms = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in go2.ids.collision_geoms}
    assert robot_geoms == {"trunk", "head"} | {f"{leg}_{part}" for leg in robot_lib.LEGS
                                               for part in ("foot", "shank", "thigh", "hip")}
    assert len(pairs) == 18                         # one per robot collision geom
    for a, b in pairs:
        assert "floor" in (a, b), f"self-collision pair {a}-{b}"
        assert ({a, b} - {"floor"}) <= robot_geoms


def test_stand_rejects_unknown_scene(capsys):
    """``python -m mjxplan.stand --scene x``: a one-line usage error, before any loading."""
    with pytest.raises(SystemExit) as exc:
        stand.main(["--scene", "moon"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("python -m mjxplan.stand: error: unknown scene 'moon'; expected one of "
                       + ", ".join(robot_lib.SCENES))


def test_home_keyframe_stands(go2):
    """From the keyframe, under a joint PD, the robot stands on its four feet only."""
    m = go2.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    assert np.all(d.geom_xpos[go2.ids.foot_geom][:, 2] < go2.foot_radius + 1e-3)
    from mjxplan import rollout
    qpos = rollout.settle_qpos(go2, seconds=1.0)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    touching = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
    assert touching - {go2.ids.floor_geom} == set(go2.ids.foot_geom.tolist())
    assert 0.25 < qpos[2] < 0.30
    assert abs(qpos[3]) > 0.999                     # upright


@pytest.fixture(scope="module")
def random_configs(go2):
    rng = np.random.default_rng(0)
    q_min, q_max = np.asarray(go2.kin.q_min), np.asarray(go2.kin.q_max)
    return rng.uniform(q_min, q_max, size=(1000, 4, 3))


@pytest.fixture(scope="module")
def fk_batch(go2):
    return jax.jit(jax.vmap(lambda q: robot_lib.forward_kinematics(go2.kin, q)))


@pytest.fixture(scope="module")
def ik_batch(go2):
    return jax.jit(jax.vmap(lambda p: robot_lib.inverse_kinematics(go2.kin, p)))


def test_forward_kinematics_matches_mujoco(go2, random_configs, fk_batch):
    m = go2.mj_model
    d = mujoco.MjData(m)
    expected = np.empty_like(random_configs)
    for i, q in enumerate(random_configs):
        d.qpos[:] = 0.0
        d.qpos[3] = 1.0                             # base at the origin, identity orientation
        d.qpos[go2.ids.joint_qpos] = q
        mujoco.mj_kinematics(m, d)
        expected[i] = d.geom_xpos[go2.ids.foot_geom]
    got = np.asarray(fk_batch(jnp.asarray(random_configs, jnp.float32)))
    err = np.abs(got - expected).max()
    print(f"\nmax |FK - MuJoCo| over 1000 configurations: {err:.2e} m")
    assert err < 1e-6


def test_inverse_kinematics_round_trip(random_configs, fk_batch, ik_batch):
    targets = fk_batch(jnp.asarray(random_configs, jnp.float32))
    q, reachable = ik_batch(targets)
    assert np.all(np.asarray(reachable))
    err = np.abs(np.asarray(fk_batch(q) - targets)).max()
    print(f"\nmax IK round-trip error over 1000 configurations: {err:.2e} m")
    assert err < 1e-6


def test_inverse_kinematics_reports_unreachable(go2, fk_batch, ik_batch):
    home = jnp.asarray(go2.nominal_feet, jnp.float32)
    far = home.at[:, 2].add(-1.0)                   # 1 m below the stance: past full extension
    hip = jnp.asarray(go2.kin.hip)                  # inside the abduction axis offset
    nan = home.at[1].set(jnp.nan)
    q, reachable = ik_batch(jnp.stack([far, hip, nan, home]))
    reachable = np.asarray(reachable)
    assert not reachable[0].any()
    assert not reachable[1].any()
    np.testing.assert_array_equal(reachable[2], [True, False, True, True])
    assert reachable[3].all()
    q = np.asarray(q)
    assert np.isfinite(q).all()
    q_min, q_max = np.asarray(go2.kin.q_min), np.asarray(go2.kin.q_max)
    assert np.all((q >= q_min - 1e-6) & (q <= q_max + 1e-6))
    np.testing.assert_allclose(q[3], np.tile(robot_lib.HOME_LEG_ANGLES, (4, 1)), atol=1e-5)


def test_foot_jacobian_matches_finite_differences(go2):
    q = jnp.tile(jnp.asarray(robot_lib.HOME_LEG_ANGLES), (4, 1))
    jac = np.asarray(robot_lib.foot_jacobians(go2.kin, q))
    eps = 1e-3
    for j in range(3):
        dq = jnp.zeros((4, 3)).at[:, j].set(eps)
        fd = (robot_lib.forward_kinematics(go2.kin, q + dq)
              - robot_lib.forward_kinematics(go2.kin, q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], np.asarray(fd), atol=1e-4)
