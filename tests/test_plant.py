"""The plant (``mjxplan.plant``): samples, ranges, the model fields it writes, its motors and
sensors, and that the controller's model never sees it (``mjxplan.measurement``)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import measurement, plant as plant_lib, rollout
from mjxplan.robot import mjx


def test_a_sample_is_deterministic_in_its_key_and_inside_its_ranges(go2):
    a = plant_lib.sample(jax.random.key(3), go2)
    b = plant_lib.sample(jax.random.key(3), go2)
    c = plant_lib.sample(jax.random.key(4), go2)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a.damping, c.damping)
    r = plant_lib.PlantRanges()
    many = jax.vmap(lambda k: plant_lib.sample(k, go2))(jax.random.split(jax.random.key(0), 256))
    for name, arr in (("damping", many.damping), ("frictionloss", many.frictionloss),
                      ("mass_scale", many.mass_scale), ("payload", many.payload),
                      ("com_offset", many.com_offset), ("friction", many.friction)):
        lo, hi = getattr(r, name)
        assert lo <= float(arr.min()) and float(arr.max()) <= hi, name
    scale = np.asarray(many.torque_limit) / go2.torque_limit
    assert 0.9 <= scale.min() and scale.max() <= 1.1
    assert set(np.unique(many.delay_steps).tolist()) == {0, 1, 2}
    assert not many.exact and plant_lib.ideal(go2).exact


def test_plants_by_name(go2):
    """``batch``: randomized plants are the vmapped samples of the split key; the others are
    one plant repeated; an unknown name is a one-line error."""
    key = jax.random.key(5)
    many = plant_lib.batch("randomized", go2, key, 3)
    one = plant_lib.sample(jax.random.split(key, 3)[1], go2)
    np.testing.assert_array_equal(many.damping[1], one.damping)
    nom = plant_lib.batch("nominal", go2, key, 3)
    np.testing.assert_array_equal(nom.damping[2], plant_lib.nominal(go2).damping)
    assert plant_lib.batch("ideal", go2, key, 2).exact and not nom.exact
    with pytest.raises(plant_lib.PlantError, match="unknown plant 'perfect'; expected one of"):
        plant_lib.batch("perfect", go2, key, 2)


@pytest.mark.parametrize("changes,expect", [
    ({"damping": (-0.1, 2.0)}, "damping must not be negative"),
    ({"payload": (1.0, 0.5)}, "payload: min 1.0 > max 0.5"),
    ({"friction": (0.5, float("nan"))}, "two finite numbers"),
    ({"delay_steps": (0, 5)}, "delay_steps must be integers in 0..2"),
    ({"noise": {"joint_pos": -1.0, "joint_vel": 0, "orientation": 0, "linvel": 0, "angvel": 0,
                "position": 0}}, "joint_pos must be a finite number >= 0"),
])
def test_bad_ranges_are_one_line_errors(changes, expect):
    with pytest.raises(plant_lib.PlantError) as err:
        dataclasses.replace(plant_lib.PlantRanges(), **changes)
    assert expect in str(err.value) and "\n" not in str(err.value)


def test_scene_model_writes_the_plant_and_is_idempotent(go2):
    p = plant_lib.sample(jax.random.key(1), go2)
    m = plant_lib.scene_model(go2, p, go2.plant_mjx_model)
    again = plant_lib.scene_model(go2, p, m)
    for name in ("body_mass", "body_inertia", "body_ipos", "dof_damping", "geom_friction"):
        np.testing.assert_array_equal(getattr(m, name), getattr(again, name))
    bodies = plant_lib.robot_bodies(go2)
    base = go2.mj_model.body_mass[bodies] * np.asarray(p.mass_scale)
    base[0] += float(p.payload)
    np.testing.assert_allclose(np.asarray(m.body_mass)[bodies], base, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.dof_damping)[go2.ids.joint_dof], p.damping)
    np.testing.assert_allclose(np.asarray(m.dof_frictionloss)[go2.ids.joint_dof],
                               p.frictionloss)
    assert float(m.geom_friction[go2.ids.foot_geom[0], 0]) == pytest.approx(float(p.friction))
    # The controller's model is untouched.
    np.testing.assert_allclose(go2.mjx_model.body_mass, go2.mj_model.body_mass, rtol=1e-6)


def test_motors_delay_and_speed_envelope(go2):
    p = plant_lib.nominal(go2)
    buf = jnp.zeros((plant_lib.MAX_DELAY_STEPS + 1, 4, 3))
    still = jnp.zeros((4, 3))
    out1, buf = plant_lib.actuate(p, jnp.full((4, 3), 1.0), still, buf)
    out2, buf = plant_lib.actuate(p, jnp.full((4, 3), 2.0), still, buf)
    assert float(out1.max()) == 0.0 and float(out2.min()) == 1.0          # one step late
    limit = jnp.asarray(go2.torque_limit)
    slow, fast = jnp.full((4, 3), 1.0), p.max_speed
    half = 0.5 * (p.knee_speed + p.max_speed)
    np.testing.assert_allclose(plant_lib.torque_envelope(p, slow), limit)
    np.testing.assert_allclose(plant_lib.torque_envelope(p, fast), 0.0, atol=1e-5)
    np.testing.assert_allclose(plant_lib.torque_envelope(p, -half), 0.5 * limit, rtol=1e-5)
    ideal = plant_lib.ideal(go2)
    big = jnp.full((4, 3), 100.0)
    np.testing.assert_allclose(plant_lib.torque_envelope(ideal, big), limit)


def test_sensing_noise_is_exact_at_zero_and_scaled_otherwise(go2):
    qpos = jnp.asarray(rollout.settle_qpos(go2), jnp.float32)
    qvel = jnp.zeros(go2.mj_model.nv, jnp.float32)
    q0, v0 = plant_lib.sense(plant_lib.nominal(go2), jax.random.key(0), qpos, qvel, go2)
    np.testing.assert_array_equal(q0, qpos)
    np.testing.assert_array_equal(v0, qvel)
    noisy = plant_lib.sample(jax.random.key(0), go2)
    qs, vs = jax.vmap(lambda k: plant_lib.sense(noisy, k, qpos, qvel, go2))(
        jax.random.split(jax.random.key(1), 2000))
    joints = np.asarray(qs)[:, go2.ids.joint_qpos] - np.asarray(qpos)[go2.ids.joint_qpos]
    assert np.std(joints) == pytest.approx(0.003, rel=0.1)
    quat = np.asarray(qs)[:, 3:7]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-5)
    assert np.std(np.asarray(vs)[:, go2.ids.joint_dof]) == pytest.approx(0.05, rel=0.1)


def test_the_controller_reads_its_own_model_not_the_plant(go2):
    """On a heavy, lossy plant the controller's mass matrix and bias at the measured state are
    its model's (``measurement.model_terms``), not the plant's."""
    heavy = plant_lib.nominal(go2).replace(mass_scale=jnp.full_like(
        plant_lib.nominal(go2).mass_scale, 1.5), payload=jnp.asarray(2.0))
    m = plant_lib.scene_model(go2, heavy, go2.plant_mjx_model)
    d = rollout.init_data(go2, rollout.settle_qpos(go2), model=m)
    rs, terms = jax.jit(lambda d: rollout._measure(go2, heavy, d, jax.random.key(0), None))(d)
    mine = measurement.model_terms(go2, d.qpos, d.qvel)
    np.testing.assert_allclose(rs.mass_matrix, mine.mass_matrix, atol=1e-6)
    np.testing.assert_allclose(rs.bias, mine.bias, rtol=1e-5, atol=1e-5)
    dofs = measurement.controller_dofs(go2)
    plant_m = np.asarray(mjx.full_m(m, d))[dofs][:, dofs]
    assert plant_m[0, 0] > 1.4 * float(rs.mass_matrix[0, 0])           # the plant is heavier


def test_zero_friction_loss_steps_as_in_mujoco_c(go2):
    """A plant without friction loss: one MJX step of swinging joints matches MuJoCo C (MJX's
    preallocated friction rows set to exactly 0 did not: ``plant.FRICTIONLOSS_FLOOR``)."""
    import mujoco

    from mjxplan import mujoco_c
    p = plant_lib.nominal(go2).replace(frictionloss=jnp.zeros((4, 3)))
    dofs = go2.ids.joint_dof.ravel()
    qpos = rollout.settle_qpos(go2)

    def mjx_step(p):
        m = plant_lib.scene_model(go2, p, go2.plant_mjx_model)
        d = rollout.init_data(go2, qpos, model=m)
        return mjx.step(m, d.replace(qvel=d.qvel.at[dofs].set(3.0))).qvel[dofs]

    m_c = mujoco_c.plant_model(go2, p)
    d_c = mujoco.MjData(m_c)
    d_c.qpos[:] = qpos
    mujoco.mj_forward(m_c, d_c)
    d_c.qvel[dofs] = 3.0
    mujoco.mj_step(m_c, d_c)
    np.testing.assert_allclose(np.asarray(jax.jit(mjx_step)(p)), d_c.qvel[dofs], atol=2e-3)
