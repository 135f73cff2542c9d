"""Whole-body torque mapping: MPC forces on stance legs, swing tracking on swing legs.

Stance leg ``j``: ``tau = -J_j^T f_j + bias_j - kd_stance * dq_j``, where ``J_j`` is the foot's
translational Jacobian in world axes with respect to the leg's joints, ``f_j`` the MPC ground
reaction force and ``bias_j`` the leg's part of the generalized bias forces (gravity, Coriolis:
MuJoCo's ``qfrc_bias``; the legs are ~55 % of the mass, so the stance legs need it).

Stance legs also get the inertial feed-forward ``(M qacc*)_legs``: ``M`` is the joint-space
inertia matrix and ``qacc*`` the generalized acceleration in which the base accelerates as the
MPC plans (its wrench over the model's mass and inertia) while the stance feet stay put. Without
it the legs' own inertia eats ~20 % of the commanded push-off force of the jump.

Swing leg ``j``: task-space PD in world axes, ``tau = J_j^T (kp (p* - p) + kd (v* - v)) +
bias_j``, where ``p, v`` are the foot centre's world position and velocity (base motion
included) and ``p*, v*`` the swing trajectory.

Every torque is clipped to the motor limits. Shape legend: ``4`` legs, ``3`` xyz / joints.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjxplan import robot as robot_lib


@struct.dataclass
class RobotState:
    """What the controller reads from a simulator or a robot, every physics step.

    Attributes:
      pos: [3] base (trunk frame origin) position, world.
      quat: [4] base orientation, quaternion w, x, y, z.
      linvel: [3] base origin linear velocity, world axes.
      angvel: [3] base angular velocity, world axes.
      q: [4, 3] leg joint angles.
      dq: [4, 3] leg joint velocities.
      com: [3] whole-robot centre of mass, world.
      leg_bias: [4, 3] the leg joints' generalized bias forces (gravity + Coriolis), e.g.
        MuJoCo's ``qfrc_bias`` at the leg dofs.
      foot_contact: [4] bool, True where the foot touches the ground.
      mass_matrix: [18, 18] joint-space inertia matrix, dofs ordered base linear (world axes),
        base angular (base axes), then the legs' joints (FL hip, thigh, calf, FR ..., RR calf).
    """

    pos: jax.Array
    quat: jax.Array
    linvel: jax.Array
    angvel: jax.Array
    q: jax.Array
    dq: jax.Array
    com: jax.Array
    leg_bias: jax.Array
    foot_contact: jax.Array
    mass_matrix: jax.Array


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """[4] unit quaternion (w, x, y, z) -> [3, 3] rotation matrix."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_to_euler(quat: jax.Array) -> jax.Array:
    """[4] quaternion -> [3] roll, pitch, yaw (Z-Y-X convention)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


@struct.dataclass
class FeetKinematics:
    """World-frame kinematics of the four foot centres at one instant.

    Attributes:
      pos: [4, 3] foot centres, world.
      vel: [4, 3] foot-centre velocities, world (base motion included).
      jac: [4, 3, 3] d pos / d q per leg, world axes.
    """

    pos: jax.Array
    vel: jax.Array
    jac: jax.Array


def feet_kinematics(kin: robot_lib.LegKinematics, rs: RobotState) -> FeetKinematics:
    """Foot centres, velocities and Jacobians in world axes from the analytic leg model."""
    rot = quat_to_mat(rs.quat)
    feet_b = robot_lib.forward_kinematics(kin, rs.q)                   # [4, 3]
    jac_w = jnp.einsum("ab,lbj->laj", rot, robot_lib.foot_jacobians(kin, rs.q))
    rel_w = feet_b @ rot.T
    vel = rs.linvel + jnp.cross(rs.angvel, rel_w) + jnp.einsum("laj,lj->la", jac_w, rs.dq)
    return FeetKinematics(pos=rs.pos + rel_w, vel=vel, jac=jac_w)


@struct.dataclass
class WBCGains:
    """Gains of the torque layer (a pytree, batchable).

    Attributes:
      swing_kp: task-space stiffness of swing feet (N/m).
      swing_kd: task-space damping of swing feet (N s/m).
      stance_kd: joint damping on stance legs (N m s/rad).
    """

    swing_kp: jax.Array
    swing_kd: jax.Array
    stance_kd: jax.Array


def stance_feedforward(feet: FeetKinematics, rs: RobotState, stance: jax.Array,
                       base_acc: jax.Array, base_ang_acc: jax.Array) -> jax.Array:
    """Leg torques [4, 3] that give the base the accelerations ``base_acc`` (linear, world) and
    ``base_ang_acc`` (angular, world) while the stance feet stay fixed on the ground.

    Returns ``(M qacc)`` at the leg joints, with ``qacc`` = base acceleration, stance-leg joint
    accelerations that cancel the base motion at the feet, zero swing-leg accelerations.
    """
    rot = quat_to_mat(rs.quat)
    rel = feet.pos - rs.pos                                              # [4, 3]
    foot_acc = base_acc + jnp.cross(base_ang_acc, rel)                   # feet carried by base
    jt = jnp.swapaxes(feet.jac, -1, -2)
    normal = jt @ feet.jac + 1e-4 * jnp.eye(3)
    qacc_legs = -jnp.linalg.solve(normal, jnp.einsum("ljx,lx->lj", jt, foot_acc)[..., None])[..., 0]
    qacc_legs = jnp.where(stance[:, None], qacc_legs, 0.0)
    qacc = jnp.concatenate([base_acc, rot.T @ base_ang_acc, qacc_legs.reshape(12)])
    tau = (rs.mass_matrix[6:] @ qacc).reshape(4, 3)
    return jnp.where(stance[:, None], tau, 0.0)


def leg_torques(feet: FeetKinematics, rs: RobotState, stance: jax.Array, forces: jax.Array,
                swing_pos: jax.Array, swing_vel: jax.Array, gains: WBCGains,
                torque_limit: jax.Array, feedforward: jax.Array | None = None) -> jax.Array:
    """Joint torques of the four legs.

    Args:
      feet: world kinematics of the feet.
      rs: robot state.
      stance: [4] bool, True for legs that push with the MPC force.
      forces: [4, 3] ground-reaction forces for the stance legs (world).
      swing_pos, swing_vel: [4, 3] swing-foot targets (world) for the other legs.
      gains: torque-layer gains.
      torque_limit: [4, 3] motor limits.
      feedforward: [4, 3] extra torques of the stance legs (``stance_feedforward``).

    Returns:
      [4, 3] torques, clipped.
    """
    jt = jnp.swapaxes(feet.jac, -1, -2)                                  # [4, joint, xyz]
    tau_stance = -jnp.einsum("ljx,lx->lj", jt, forces) - gains.stance_kd * rs.dq
    f_swing = gains.swing_kp * (swing_pos - feet.pos) + gains.swing_kd * (swing_vel - feet.vel)
    tau_swing = jnp.einsum("ljx,lx->lj", jt, f_swing)
    if feedforward is not None:
        tau_stance = tau_stance + feedforward
    tau = jnp.where(stance[:, None], tau_stance, tau_swing) + rs.leg_bias
    return jnp.clip(tau, -torque_limit, torque_limit)
