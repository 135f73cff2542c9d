"""Online estimate of the joint losses the controller's model does not have.

The controller's model (``assets/go2``) has joint damping 0.2 N m s/rad and no friction loss; a
plant may have ten times that damping and 0.1-0.3 N m of friction loss (DESIGN.md §3b). The
controller never reads those: it estimates them from what it measures, per joint, while the leg
swings free of the ground, where the joint's equation of motion has no unknown contact force:

    M qacc + bias = tau + tau_loss,        tau_loss = -b dq - c tanh(dq / eps)

``M`` and ``bias`` are the controller's own model at the measured state (``RobotState``),
``qacc`` the finite difference of two measured velocities, ``tau`` the torque it commanded for
that step. ``(b, c)`` (the extra damping and friction loss of each joint) follow from
exponentially weighted least squares over free-swing samples, kept as the sufficient statistics
(a 2 x 2 Gram matrix and a 2-vector per joint), so the estimate is a pure function of a small
state that ``lax.scan`` carries. The estimate is projected onto ``[0, max]`` and its
compensation ``b dq + c tanh(dq / eps)`` is added to every leg's torque, stance legs included
(there the contact force hides the loss from the estimator, but the loss is the same).

The commanded torque stands in for the applied one: the controller knows neither the motors'
delay (0-4 ms) nor their speed envelope. Both make the residual look a little like extra
damping at high joint speed; ``max_damping`` bounds what that can do.

Shape legend: ``4`` legs, ``3`` joints of a leg, ``2`` the parameters (damping, friction loss),
``18`` the controller's dofs (``RobotState``'s order).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from mjxplan.geometry import quat_to_mat, solve
from mjxplan.robot import RobotState


@dataclasses.dataclass(frozen=True)
class ObserverConfig:
    """Static settings of the loss estimator (hashable).

    Attributes:
      enabled: estimate and compensate; False gives the controller of the ideal-plant figures
        (zero compensation, the estimator's state is carried but unused).
      memory: time constant of the exponential forgetting, in seconds of free-swing samples.
      ridge: Tikhonov weight pulling the estimate towards zero extra loss ((rad/s)^2 s: it
        counts as this many seconds of samples at 1 rad/s).
      friction_smoothing: ``eps`` of the friction-loss regressor ``tanh(dq / eps)`` (rad/s).
      max_damping: upper bound of the damping estimate (N m s/rad).
      max_friction: upper bound of the friction-loss estimate (N m).
    """

    enabled: bool = True
    memory: float = 2.0
    ridge: float = 0.05
    friction_smoothing: float = 0.1
    max_damping: float = 4.0
    max_friction: float = 0.5


@struct.dataclass
class LossObserver:
    """The estimator's state.

    Attributes:
      gram: [4, 3, 2, 2] weighted sum of regressor outer products.
      moment: [4, 3, 2] weighted sum of regressor times residual torque.
      velocity: [18] the previous measured generalized velocity (base angular in base axes).
      torque: [4, 3] the torque commanded at the previous step.
      free: [4] the leg swung free of the ground at the previous step.
    """

    gram: jax.Array
    moment: jax.Array
    velocity: jax.Array
    torque: jax.Array
    free: jax.Array


def generalized_velocity(rs: RobotState) -> jax.Array:
    """[18] the measured velocity in the model's dof order (base linear world, base angular in
    base axes, legs)."""
    omega_base = quat_to_mat(rs.quat).T @ rs.angvel
    return jnp.concatenate([rs.linvel, omega_base, rs.dq.reshape(12)])


def init(rs: RobotState) -> LossObserver:
    """No samples yet, at the measured state ``rs``."""
    return LossObserver(gram=jnp.zeros((4, 3, 2, 2)), moment=jnp.zeros((4, 3, 2)),
                        velocity=generalized_velocity(rs), torque=jnp.zeros((4, 3)),
                        free=jnp.zeros(4, bool))


def _regressor(config: ObserverConfig, dq: jax.Array) -> jax.Array:
    """[4, 3, 2] ``d tau_loss / d (b, c)`` at joint speeds ``dq`` [4, 3]."""
    return -jnp.stack([dq, jnp.tanh(dq / config.friction_smoothing)], axis=-1)


def update(config: ObserverConfig, obs: LossObserver, rs: RobotState, free: jax.Array,
           dt: float) -> LossObserver:
    """Adds the step that ended at ``rs`` for the legs that were free of the ground through it
    (``free`` [4] now and ``obs.free`` at its start); stores ``rs``'s velocity. The caller
    stores the new command with ``record_torque``."""
    velocity = generalized_velocity(rs)
    qacc = (velocity - obs.velocity) / dt
    tau_loss = (rs.mass_matrix @ qacc + rs.bias)[6:].reshape(4, 3) - obs.torque
    phi = _regressor(config, rs.dq)
    use = (free & obs.free & jnp.all(jnp.isfinite(tau_loss), axis=-1))[:, None, None]
    forget = jnp.exp(-dt / config.memory)
    gram = jnp.where(use[..., None], forget * obs.gram + dt * phi[..., :, None] * phi[..., None, :],
                     obs.gram)
    moment = jnp.where(use, forget * obs.moment + dt * phi * jnp.nan_to_num(tau_loss)[..., None],
                       obs.moment)
    return obs.replace(gram=gram, moment=moment, velocity=velocity, free=free)


def record_torque(obs: LossObserver, tau: jax.Array) -> LossObserver:
    """Stores the command [4, 3] sent for the coming step."""
    return obs.replace(torque=tau)


def estimate(config: ObserverConfig, obs: LossObserver) -> jax.Array:
    """[4, 3, 2] the extra damping (N m s/rad) and friction loss (N m) of each joint."""
    a = obs.gram + config.ridge * jnp.eye(2)
    theta = solve(a, obs.moment)
    return jnp.clip(theta, 0.0, jnp.array([config.max_damping, config.max_friction]))


def compensation(config: ObserverConfig, obs: LossObserver, dq: jax.Array) -> jax.Array:
    """[4, 3] the torque that cancels the estimated losses at joint speeds ``dq`` [4, 3]
    (zero when the estimator is disabled)."""
    if not config.enabled:
        return jnp.zeros_like(dq)
    theta = estimate(config, obs)
    return -jnp.einsum("ljp,ljp->lj", _regressor(config, dq), theta)
