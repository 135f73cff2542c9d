"""The joint-loss estimator recovers damping and friction loss it was never told.

Hand-made samples: a leg swinging free with the controller's own mass matrix and bias, and a
plant torque that loses ``b dq + c sign(dq)``; the estimate must find ``(b, c)``. Also: with
no samples, or disabled, it compensates nothing.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import observer
from mjxplan.robot import RobotState

DT = 0.002


def _state(dq):
    n = 18
    m = jnp.eye(n) * 0.05
    return RobotState(pos=jnp.zeros(3), quat=jnp.array([1.0, 0, 0, 0]), linvel=jnp.zeros(3),
                      angvel=jnp.zeros(3), q=jnp.zeros((4, 3)), dq=dq, com=jnp.zeros(3),
                      foot_contact=jnp.zeros(4, bool), mass_matrix=m, bias=jnp.zeros(n))


@pytest.mark.parametrize("b_true,c_true", [(1.8, 0.2), (0.1, 0.3)])
def test_swing_samples_recover_damping_and_friction_loss(b_true, c_true):
    cfg = observer.ObserverConfig()
    rng = np.random.default_rng(0)
    freq = rng.uniform(2.0, 5.0, (4, 3))
    phase = rng.uniform(0, 2 * np.pi, (4, 3))
    inertia = 0.05
    free = jnp.ones(4, bool)
    dq = np.zeros((4, 3))
    obs = observer.init(_state(jnp.zeros((4, 3)))).replace(free=free)
    update = jax.jit(lambda o, rs: observer.update(cfg, o, rs, free, DT))
    for k in range(1500):
        tau = 8.0 * np.sin(2 * np.pi * freq * k * DT + phase)
        obs = observer.record_torque(obs, jnp.asarray(tau, jnp.float32))
        # The plant: I dq' = I dq + dt (tau - c sign(dq) - b dq') (damping implicit).
        dq = (inertia * dq + DT * (tau - c_true * np.sign(dq))) / (inertia + DT * b_true)
        obs = update(obs, _state(jnp.asarray(dq, jnp.float32)))
    est = np.asarray(observer.estimate(cfg, obs))
    print(f"\nestimated damping {est[..., 0].mean():.3f} (true {b_true}), "
          f"friction loss {est[..., 1].mean():.3f} (true {c_true})")
    np.testing.assert_allclose(est[..., 0], b_true, atol=0.1)
    np.testing.assert_allclose(est[..., 1], c_true, atol=0.08)


def test_no_samples_or_disabled_compensates_nothing():
    dq = jnp.full((4, 3), 3.0)
    obs = observer.init(_state(dq))
    assert float(jnp.abs(observer.compensation(observer.ObserverConfig(), obs, dq)).max()) == 0.0
    loaded = obs.replace(gram=jnp.broadcast_to(jnp.eye(2), (4, 3, 2, 2)),
                         moment=jnp.full((4, 3, 2), -1.0))        # would be negative: clipped
    assert float(jnp.abs(observer.compensation(observer.ObserverConfig(), loaded, dq)).max()) == 0.0
    off = observer.ObserverConfig(enabled=False)
    real = obs.replace(gram=jnp.broadcast_to(jnp.eye(2), (4, 3, 2, 2)),
                       moment=jnp.full((4, 3, 2), 1.0))
    assert float(jnp.abs(observer.compensation(off, real, dq)).max()) == 0.0
    assert float(observer.compensation(observer.ObserverConfig(), real, dq).min()) > 0.0
