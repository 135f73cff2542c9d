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
    """

    enabled: bool = True
    position_noise: float = 0.005
    orientation_noise: float = 0.01
    linvel_noise: float = 0.03
    angvel_noise: float = 0.03
    linacc_uncertainty: float = 10.0
    angacc_uncertainty: float = 30.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "enabled" and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"EstimatorConfig.{f.name} must be a finite number >= 0, got {v}")


@functools.lru_cache(maxsize=None)
def steady_gain(measure_noise: tuple[float, float], acc_uncertainty: float,
                dt: float) -> np.ndarray:
    """[2, 2] steady-state Kalman gain of a double integrator (value, rate) with both states
    measured (noise sigmas ``measure_noise``) and the acceleration known up to white noise of
    sigma ``acc_uncertainty``, at sample time ``dt``. The identity where the sensors are exact."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([[0.5 * dt * dt], [dt]])
    q = acc_uncertainty ** 2 * (g @ g.T)
    r = np.diag(np.square(measure_noise))
    p = r + q
    gain = np.eye(2)
    for _ in range(100_000):
        p_prior = f @ p @ f.T + q
        gain_new = p_prior @ np.linalg.pinv(p_prior + r)
        p = (np.eye(2) - gain_new) @ p_prior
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
    """

    pos: jax.Array
    quat: jax.Array
    linvel: jax.Array
    angvel: jax.Array


def init(rs: RobotState) -> BaseEstimate:
    """The first estimate: the first measurement."""
    return BaseEstimate(pos=rs.pos, quat=rs.quat, linvel=rs.linvel, angvel=rs.angvel)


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
    ang = rot @ jnp.linalg.solve(inertia, rot.T @ torque)
    return lin, ang


def update(config: EstimatorConfig, est: BaseEstimate, rs: RobotState, lin_acc: jax.Array,
           ang_acc: jax.Array, dt: float) -> tuple[BaseEstimate, RobotState]:
    """One filter step: predict ``est`` over ``dt`` with accelerations ``lin_acc``, ``ang_acc``
    [3] (world), correct with the measurement ``rs``.

    Returns:
      (the new estimate, ``rs`` with its base pose and velocities replaced by it; its centre of
      mass moved with the base, the model terms kept).
    """
    if not config.enabled:
        return init(rs), rs
    k_lin = steady_gain((config.position_noise, config.linvel_noise),
                        config.linacc_uncertainty, dt)
    k_ang = steady_gain((config.orientation_noise, config.angvel_noise),
                        config.angacc_uncertainty, dt)
    # Predict.
    pos = est.pos + est.linvel * dt + 0.5 * lin_acc * dt * dt
    linvel = est.linvel + lin_acc * dt
    turn = est.angvel * dt + 0.5 * ang_acc * dt * dt
    quat = geometry.quat_mul(geometry.rotvec_to_quat(turn), est.quat)
    angvel = est.angvel + ang_acc * dt
    # Correct.
    e_pos, e_vel = rs.pos - pos, rs.linvel - linvel
    e_rot = geometry.quat_to_rotvec(geometry.quat_mul(rs.quat, geometry.quat_conj(quat)))
    e_rate = rs.angvel - angvel
    pos = pos + k_lin[0, 0] * e_pos + k_lin[0, 1] * e_vel
    linvel = linvel + k_lin[1, 0] * e_pos + k_lin[1, 1] * e_vel
    quat = geometry.quat_mul(geometry.rotvec_to_quat(k_ang[0, 0] * e_rot + k_ang[0, 1] * e_rate),
                             quat)
    quat = quat / jnp.linalg.norm(quat)
    angvel = angvel + k_ang[1, 0] * e_rot + k_ang[1, 1] * e_rate
    new = BaseEstimate(pos=pos, quat=quat, linvel=linvel, angvel=angvel)
    # The COM sits where it sat relative to the base (it depends on the joints only).
    rot_meas, rot = geometry.quat_to_mat(rs.quat), geometry.quat_to_mat(quat)
    com = pos + rot @ (rot_meas.T @ (rs.com - rs.pos))
    return new, rs.replace(pos=pos, quat=quat, linvel=linvel, angvel=angvel, com=com)
