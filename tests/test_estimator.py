"""The base-state filter: less noise than the sensors on a known motion, the identity on exact
sensors, and the measured view's kinematics taken from the newest measurement."""

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import estimator, geometry, measurement
from mjxplan.robot import RobotState

DT = 0.002


def _state(pos, quat, linvel, angvel, com=None):
    n = 18
    return RobotState(pos=pos, quat=quat, linvel=linvel, angvel=angvel, q=jnp.zeros((4, 3)),
                      dq=jnp.zeros((4, 3)), com=pos if com is None else com,
                      foot_contact=jnp.zeros(4, bool), mass_matrix=jnp.eye(n), bias=jnp.zeros(n))


def _truth(k):
    """A base falling freely while it turns at a constant rate (the filter predicts this)."""
    t = k * DT
    v0 = np.array([0.4, -0.1, 1.0])
    w = np.array([0.5, -0.3, 0.8])
    pos = np.array([0.0, 0.0, 0.3]) + v0 * t + 0.5 * estimator.GRAVITY * t * t
    quat = np.asarray(geometry.rotvec_to_quat(jnp.asarray(w * t)))
    return pos, quat, v0 + estimator.GRAVITY * t, w


def test_filter_has_less_noise_than_its_sensors():
    cfg = estimator.EstimatorConfig()
    rng = np.random.default_rng(0)
    step = jax.jit(lambda est, rs: estimator.update(cfg, est, rs, jnp.asarray(estimator.GRAVITY,
                                                                                jnp.float32),
                                                     jnp.zeros(3), DT))
    errs, raw = [], []
    est = None
    for k in range(600):
        pos, quat, vel, w = _truth(k)
        noisy_q = geometry.quat_mul(jnp.asarray(quat, jnp.float32),
                                    geometry.rotvec_to_quat(jnp.asarray(
                                        rng.normal(0, cfg.orientation_noise, 3), jnp.float32)))
        rs = _state(jnp.asarray(pos + rng.normal(0, cfg.position_noise, 3), jnp.float32), noisy_q,
                    jnp.asarray(vel + rng.normal(0, cfg.linvel_noise, 3), jnp.float32),
                    jnp.asarray(w + rng.normal(0, cfg.angvel_noise, 3), jnp.float32))
        if est is None:
            est = estimator.init(rs)
            continue
        est, view = step(est, rs)
        if k >= 300:                                  # after the start-up transient
            rot_err = geometry.quat_to_rotvec(geometry.quat_mul(
                view.quat, geometry.quat_conj(jnp.asarray(quat, jnp.float32))))
            errs.append([np.linalg.norm(view.pos - pos), float(jnp.linalg.norm(rot_err)),
                         np.linalg.norm(view.linvel - vel), np.linalg.norm(view.angvel - w)])
            raw.append([np.linalg.norm(rs.pos - pos), np.linalg.norm(rs.linvel - vel)])
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    raw_rms = np.sqrt(np.mean(np.square(raw), axis=0))
    print(f"\nfiltered rms: position {rms[0] * 1e3:.2f} mm (raw {raw_rms[0] * 1e3:.2f}), "
          f"orientation {rms[1]:.4f} rad, velocity {rms[2]:.3f} m/s (raw {raw_rms[1]:.3f}), "
          f"angular velocity {rms[3]:.3f} rad/s")
    sensors = np.sqrt(3) * np.array([cfg.position_noise, cfg.orientation_noise,
                                     cfg.linvel_noise, cfg.angvel_noise])
    assert np.all(rms[:2] < sensors[:2] / 4), rms       # poses: integrated velocities
    assert np.all(rms[2:] < sensors[2:]), rms           # velocities: some reduction


def test_disturbance_is_learnt_while_pushing_and_held_in_flight():
    """A base at rest whose forces were expected to lift it at 2 m/s^2: while feet push, the
    filter learns that they miss 2 m/s^2; in flight it keeps that and expects nothing of it."""
    cfg = estimator.EstimatorConfig()
    rng = np.random.default_rng(1)
    step = jax.jit(lambda est, rs, acc, push: estimator.update(cfg, est, rs, acc, jnp.zeros(3),
                                                               DT, push))
    rest = lambda: _state(jnp.asarray(rng.normal(0, cfg.position_noise, 3), jnp.float32),  # noqa
                          jnp.array([1.0, 0, 0, 0]),
                          jnp.asarray(rng.normal(0, cfg.linvel_noise, 3), jnp.float32),
                          jnp.zeros(3))
    est = estimator.init(rest())
    lift = jnp.array([0.0, 0.0, 2.0])
    for _ in range(500):
        est, _ = step(est, rest(), lift, True)
    learnt = np.asarray(est.disturbance)
    print(f"\nlearnt disturbance {learnt.round(2)} m/s^2 (true [0, 0, -2])")
    np.testing.assert_allclose(learnt, [0.0, 0.0, -2.0], atol=0.6)
    for _ in range(50):
        est, _ = step(est, rest(), jnp.zeros(3), False)
    np.testing.assert_array_equal(np.asarray(est.disturbance), learnt)


def test_exact_sensors_or_disabled_pass_the_measurement_through():
    exact = estimator.EstimatorConfig(position_noise=0.0, orientation_noise=0.0,
                                      linvel_noise=0.0, angvel_noise=0.0, disturbance_drift=0.0,
                                      angular_drift=0.0)
    np.testing.assert_allclose(estimator.steady_gain((0.0, 0.0), 10.0, DT), np.eye(2), atol=1e-6)
    pos, quat, vel, w = _truth(10)
    rs = _state(jnp.asarray(pos, jnp.float32), jnp.asarray(quat, jnp.float32),
                jnp.asarray(vel, jnp.float32), jnp.asarray(w, jnp.float32))
    stale = estimator.init(_state(jnp.zeros(3), jnp.array([1.0, 0, 0, 0]), jnp.zeros(3),
                                  jnp.zeros(3)))
    for cfg in (exact, estimator.EstimatorConfig(enabled=False)):
        _, view = estimator.update(cfg, stale, rs, jnp.zeros(3), jnp.zeros(3), DT)
        for f in ("pos", "linvel", "angvel"):
            np.testing.assert_allclose(getattr(view, f), getattr(rs, f), atol=1e-5, err_msg=f)
        np.testing.assert_allclose(np.abs(np.asarray(view.quat) @ np.asarray(rs.quat)), 1.0,
                                   atol=1e-6)


def test_estimated_com_keeps_its_place_on_the_base():
    """The view's COM moves with the estimated base; relative to the base it stays where the
    measurement put it."""
    rs = _state(jnp.array([0.01, 0.0, 0.3]), geometry.rotvec_to_quat(jnp.array([0.0, 0.0, 0.5])),
                jnp.zeros(3), jnp.zeros(3), com=jnp.array([0.03, 0.02, 0.31]))
    est = estimator.init(rs).replace(pos=jnp.array([0.0, 0.0, 0.3]), quat=jnp.array(
        [1.0, 0, 0, 0]))
    _, view = estimator.update(estimator.EstimatorConfig(), est, rs, jnp.zeros(3), jnp.zeros(3),
                               DT)
    rel_meas = geometry.quat_to_mat(rs.quat).T @ (rs.com - rs.pos)
    rel_view = geometry.quat_to_mat(view.quat).T @ (view.com - view.pos)
    np.testing.assert_allclose(rel_view, rel_meas, atol=1e-6)


def test_lagged_terms_take_the_newest_kinematics():
    held = measurement.ModelTerms(base_rot=jnp.eye(3), com=jnp.zeros(3),
                                  mass_matrix=jnp.eye(18), bias=jnp.ones(18))
    new = measurement.ModelTerms(base_rot=-jnp.eye(3), com=jnp.ones(3),
                                 mass_matrix=2 * jnp.eye(18), bias=jnp.zeros(18))
    view = measurement.lagged(held, new)
    np.testing.assert_array_equal(view.com, new.com)
    np.testing.assert_array_equal(view.base_rot, new.base_rot)
    np.testing.assert_array_equal(view.mass_matrix, held.mass_matrix)
    np.testing.assert_array_equal(view.bias, held.bias)
