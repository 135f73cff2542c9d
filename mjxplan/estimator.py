"""The controller's estimate of the base state: a steady-state Kalman filter on what it measures.

A plant may measure the base with noise (DESIGN.md §3b, randomized plants: position 5 mm,
orientation 0.01 rad, velocities 0.03 m/s and rad/s, independent at every 2 ms sample). Read
raw, that noise reaches the MPC's initial state at every re-plan and the whole-body layer at
every step; measured on the CPU (32 random 10-transition jump plans, randomized plants, one
noise source at a time): position noise alone leaves 42 % of the transitions successful,
orientation alone 82 %, linear velocity 85 %, angular velocity 94 % (no noise: 94 %).

The filter runs every physics step. It predicts the base one step ahead from its last estimate
and what the controller expects to have happened (the MPC's forces on the legs that stand and
touch, on the MPC's rigid body: ``a = sum f / m + g``, ``alpha = I_w^-1 sum (p - c) x f``; in
flight ``a = g``), then corrects with the measurement. Each axis of (position, linear velocity)
and of (orientation, angular velocity) is a double integrator with both states measured; its
gain is the steady-state Kalman gain for the sensor noise it is told to expect and a white
uncertainty of the predicted acceleration (``EstimatorConfig``), computed once per config.
Orientation errors are rotation vectors in world axes.

While feet push, the linear filter also estimates the acceleration the MPC's forces miss (a
third state per axis, a slow random walk): joint losses the controller does not know yet (the
first push-off of a plan comes before the joint-loss estimator has seen a leg swing), a heavier
robot, motors that fall short; the angular filter does the same for the angular acceleration
if asked (``angular_drift``; off by default, see there). The MPC adds them to its model on the
knots in contact (``mpc.MPCProblem.accel_offset``), so its forces make up for them. In flight
they are held. Measured on the CPU (32 random 10-transition jump plans): the nominal plant
91.3 % -> 100 %, randomized plants 94.1 % -> 94.4 % (drift 3 m/s^2 per sqrt(s); 10: 91.6 %,
100: 44 %, the estimate's noise).

The filter is told the sensors' noise as a robot's designer knows it from the data sheet; it
never reads a plant (the plant's noise may differ, or be zero). With zero sensor noise the gain
is the identity and the estimate is the measurement.

Shape legend: ``3`` xyz, ``4`` quaternion (w, x, y, z) / legs.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import geometry
from mjxplan.robot import RobotState

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Static settings of the base-state filter (hashable).

    Attributes:
      enabled: filter; False hands the measurement to the controller as it is (for sensors
        known to be exact: the ideal plant's, as in the regression test of the ideal plant).
      position_noise: sensor noise the filter expects on the base position (m, sigma).
      orientation_noise: ... on the base orientation (rad).
      linvel_noise: ... on the base linear velocity (m/s).
      angvel_noise: ... on the base angular velocity (rad/s).
      linacc_uncertainty: sigma of the predicted linear acceleration's error (m/s^2): larger
        trusts the velocity measurement more (less lag, more noise).
      angacc_uncertainty: the same for the angular acceleration (rad/s^2).
      disturbance_drift: how fast the linear acceleration the forces miss may change (a random
        walk, m/s^2 per sqrt(s)); 0: no such estimate (``BaseEstimate.disturbance`` stays 0).
      max_disturbance: bound of that estimate, per axis (m/s^2).
      angular_drift: the same for the angular acceleration the forces miss (rad/s^2 per
        sqrt(s)); 0: none. Off by default: measured on the CPU (32 random 10-transition jump
        plans), 3 lowers randomized plants from 94.4 % to 91.3 % and the nominal plant from
        100 % to 99.7 %; 30 and 300 do not stop the first-jump roll it was meant for.
      max_angular_disturbance: its bound, per axis (rad/s^2).
    """

    enabled: bool = True
    position_noise: float = 0.005
    orientation_noise: float = 0.01
    linvel_noise: float = 0.03
    angvel_noise: float = 0.03
    linacc_uncertainty: float = 10.0
    angacc_uncertainty: float = 30.0
    disturbance_drift: float = 3.0
    max_disturbance: float = 5.0
    angular_drift: float = 0.0
    max_angular_disturbance: float = 20.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "enabled" and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"EstimatorConfig.{f.name} must be a finite number >= 0, got {v}")


@functools.lru_cache(maxsize=None)
def steady_gain(measure_noise: tuple[float, float], acc_uncertainty: float, dt: float,
                drift: float = 0.0) -> np.ndarray:
    """Steady-state Kalman gain of a double integrator (value, rate) with both states measured
    (noise sigmas ``measure_noise``) and the acceleration known up to white noise of sigma
    ``acc_uncertainty``, at sample time ``dt``: [2, 2]. With ``drift`` > 0 the state also has
    an unknown acceleration offset, a random walk of that rate: [3, 2] (value, rate, offset).
    Exact sensors (both sigmas 0): the identity (the offset row 0)."""
    n = 3 if drift > 0 else 2
    f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])[:n, :n]
    g = np.array([[0.5 * dt * dt], [dt], [0.0]])[:n]
    q = acc_uncertainty ** 2 * (g @ g.T)
    if n == 3:
        q[2, 2] = drift ** 2 * dt
    h = np.eye(n)[:2]
    if max(measure_noise) == 0:
        return np.eye(n)[:, :2]            # exact sensors: the measurement, no offset learnt
    r = np.diag(np.square(measure_noise))
    p = np.eye(n)
    gain = np.zeros((n, 2))
    for _ in range(100_000):
        p_prior = f @ p @ f.T + q
        gain_new = p_prior @ h.T @ np.linalg.pinv(h @ p_prior @ h.T + r)
        p = (np.eye(n) - gain_new @ h) @ p_prior
        if np.max(np.abs(gain_new - gain)) < 1e-12:
            break
        gain = gain_new
    return gain_new


@struct.dataclass
class BaseEstimate:
    """The filter's state: the estimated base after the latest measurement.

    Attributes:
      pos: [3] base position, world.
      quat: [4] base orientation.
      linvel: [3] base linear velocity, world.
      angvel: [3] base angular velocity, world axes.
      disturbance: [3] the linear acceleration the forces miss while feet push (world): what
        the MPC's forces on the MPC's body did not do, learnt while feet push (frozen in
        flight).
      angular_disturbance: [3] the same for the angular acceleration (world).
    """

    pos: jax.Array
    quat: jax.Array
    linvel: jax.Array
    angvel: jax.Array
    disturbance: jax.Array
    angular_disturbance: jax.Array


def init(rs: RobotState) -> BaseEstimate:
    """The first estimate: the first measurement, no disturbance."""
    return BaseEstimate(pos=rs.pos, quat=rs.quat, linvel=rs.linvel, angvel=rs.angvel,
                        disturbance=jnp.zeros(3), angular_disturbance=jnp.zeros(3))


def expected_acceleration(rs: RobotState, forces: jax.Array, pushing: jax.Array,
                          contact_pos: jax.Array, mass: jax.Array, inertia: jax.Array
                          ) -> tuple[jax.Array, jax.Array]:
    """The rigid-body accelerations (linear [3], angular [3], world) the controller expects of
    ``forces`` [4, 3] on the ``pushing`` [4] legs at ``contact_pos`` [4, 3], for a body of
    ``mass`` and body-frame ``inertia`` [3, 3] about the COM ``rs.com``."""
    f = jnp.where(pushing[:, None], forces, 0.0)
    lin = f.sum(axis=0) / mass + GRAVITY
    rot = geometry.quat_to_mat(rs.quat)
    torque = jnp.cross(contact_pos - rs.com, f).sum(axis=0)
    ang = rot @ geometry.solve(inertia, rot.T @ torque)
    return lin, ang


def update(config: EstimatorConfig, est: BaseEstimate, rs: RobotState, lin_acc: jax.Array,
           ang_acc: jax.Array, dt: float, pushing: jax.Array | bool = False
           ) -> tuple[BaseEstimate, RobotState]:
    """One filter step: predict ``est`` over ``dt`` with accelerations ``lin_acc``, ``ang_acc``
    [3] (world), plus the disturbance estimate where ``pushing`` [] (some foot pushes), and
    correct with the measurement ``rs`` (the disturbance too, only while pushing).

    Returns:
      (the new estimate, ``rs`` with its base pose and velocities replaced by it; its centre of
      mass moved with the base, the model terms kept).
    """
    if not config.enabled:
        return init(rs), rs
    pos, linvel, disturbance = _double_integrator(
        est.pos, est.linvel, est.disturbance, lambda p: rs.pos - p, rs.linvel, lin_acc, pushing,
        (config.position_noise, config.linvel_noise), config.linacc_uncertainty,
        config.disturbance_drift, config.max_disturbance, dt)
    # Orientation: the same filter in the tangent space at the prediction (world axes).
    rot_err = lambda q: geometry.quat_to_rotvec(geometry.quat_mul(rs.quat,  # noqa: E731
                                                                  geometry.quat_conj(q)))
    rotation, angvel, angular = _double_integrator(
        est.quat, est.angvel, est.angular_disturbance, rot_err, rs.angvel, ang_acc, pushing,
        (config.orientation_noise, config.angvel_noise), config.angacc_uncertainty,
        config.angular_drift, config.max_angular_disturbance, dt, rotation=True)
    quat = rotation / jnp.linalg.norm(rotation)
    new = BaseEstimate(pos=pos, quat=quat, linvel=linvel, angvel=angvel, disturbance=disturbance,
                       angular_disturbance=angular)
    # The COM sits where it sat relative to the base (it depends on the joints only).
    rot_meas, rot = geometry.quat_to_mat(rs.quat), geometry.quat_to_mat(quat)
    com = pos + rot @ (rot_meas.T @ (rs.com - rs.pos))
    return new, rs.replace(pos=pos, quat=quat, linvel=linvel, angvel=angvel, com=com)


def _double_integrator(value, rate, offset, innovation, rate_meas, acc, pushing, noise,
                       acc_uncertainty, drift, max_offset, dt, rotation=False):
    """One step of the per-axis filter of (value, rate, offset): predict with ``acc`` (+ the
    offset while ``pushing``), correct with ``innovation(predicted value)`` [3] and the
    measured rate ``rate_meas`` [3]. ``value`` is a position [3] or, with ``rotation``, a
    quaternion [4] (its prediction turns by the rate, its correction by a rotation vector)."""
    gain = steady_gain(noise, acc_uncertainty, dt)
    if drift > 0:
        gain = jnp.where(pushing, steady_gain(noise, acc_uncertainty, dt, drift),
                         jnp.concatenate([gain, jnp.zeros((1, 2))]))
        acc = acc + jnp.where(pushing, offset, 0.0)
    move = rate * dt + 0.5 * acc * dt * dt
    value = (geometry.quat_mul(geometry.rotvec_to_quat(move), value) if rotation
             else value + move)
    rate = rate + acc * dt
    e_value, e_rate = innovation(value), rate_meas - rate
    step = gain[0, 0] * e_value + gain[0, 1] * e_rate
    value = geometry.quat_mul(geometry.rotvec_to_quat(step), value) if rotation else value + step
    rate = rate + gain[1, 0] * e_value + gain[1, 1] * e_rate
    if drift > 0:
        offset = jnp.clip(offset + gain[2, 0] * e_value + gain[2, 1] * e_rate, -max_offset,
                          max_offset)
    return value, rate, offset
