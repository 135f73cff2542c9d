"""Whole-body torque mapping: MPC forces on stance legs, swing tracking on swing legs.

Stance legs: floating-base inverse dynamics with the contact forces prescribed. Given the MPC's
ground-reaction forces ``f`` on the stance feet, the generalized acceleration ``qacc`` is the
one in which (1) the base obeys its own rows of ``M qacc + bias = J_c^T f`` and (2) the stance
feet do not move; the stance-leg torques are then ``(M qacc + bias - J_c^T f)`` at those legs'
joints. With massless legs this reduces to ``-J^T f + gravity``; the full version accounts for
the legs' inertia (55 % of the mass), which otherwise absorbs ~30 % of the push-off force of
the jump and makes the realised forces lopsided.

Swing legs: task-space PD in world axes, ``tau = J^T (kp (p* - p) + kd (v* - v)) + bias``,
where ``p, v`` are the foot centre's world position and velocity (base motion included) and
``p*, v*`` the swing trajectory.

Every torque is clipped to the motor limits. Shape legend: ``4`` legs, ``3`` xyz / joints.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjxplan import robot as robot_lib
from mjxplan.geometry import quat_to_mat, skew, solve
from mjxplan.robot import RobotState


@struct.dataclass
class FeetKinematics:
    """World-frame kinematics of the four foot centres at one instant.

    Attributes:
      pos: [4, 3] foot centres, world.
      vel: [4, 3] foot-centre velocities, world (base motion included).
      jac: [4, 3, 3] d pos / d q per leg, world axes.
      contact_pos: [4, 3] lowest points of the foot spheres (where ground forces act), world.
      contact_jac: [4, 3, 3] Jacobian of the calf's material point at ``contact_pos``: the
        sphere rolls, so this (not the centre's) is what a ground contact holds still.
    """

    pos: jax.Array
    vel: jax.Array
    jac: jax.Array
    contact_pos: jax.Array
    contact_jac: jax.Array


def feet_kinematics(kin: robot_lib.LegKinematics, rs: RobotState,
                    foot_radius: jax.Array) -> FeetKinematics:
    """Foot kinematics in world axes from the analytic leg model."""
    rot = quat_to_mat(rs.quat)
    feet_b = robot_lib.forward_kinematics(kin, rs.q)                   # [4, 3]
    jac_w = jnp.einsum("ab,lbj->laj", rot, robot_lib.foot_jacobians(kin, rs.q))
    rel_w = feet_b @ rot.T
    vel = rs.linvel + jnp.cross(rs.angvel, rel_w) + jnp.einsum("laj,lj->la", jac_w, rs.dq)
    ang_w = jnp.einsum("ab,lbj->laj", rot, robot_lib.calf_angular_jacobians(rs.q))
    down = jnp.array([0.0, 0.0, -1.0]) * foot_radius
    # v(contact) = v(centre) + w_calf x down = v(centre) - [down]x w_calf.
    contact_jac = jac_w - skew(down) @ ang_w
    pos = rs.pos + rel_w
    return FeetKinematics(pos=pos, vel=vel, jac=jac_w, contact_pos=pos + down,
                          contact_jac=contact_jac)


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


def _stance_dynamics(feet: FeetKinematics, rs: RobotState, stance: jax.Array,
                     forces: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Base acceleration [6] under ``forces`` with the stance feet held still, with ``M S``
    [18, 6] and the generalized contact force [18] (see ``stance_torques``)."""
    rot = quat_to_mat(rs.quat)
    rel = feet.contact_pos - rs.pos                                      # [4, 3] world
    f = jnp.where(stance[:, None], forces, 0.0)
    # Foot acceleration from base acceleration: a_lin - [rel]x R alpha_local  -> [4, 3, 6].
    foot_from_base = jnp.concatenate(
        [jnp.broadcast_to(jnp.eye(3), (4, 3, 3)), -skew(rel) @ rot], axis=-1)
    jt = jnp.swapaxes(feet.contact_jac, -1, -2)
    normal = jt @ feet.contact_jac + 1e-6 * jnp.eye(3)
    legs_from_base = -solve(normal, jt @ foot_from_base)                # [4, 3, 6]
    legs_from_base = jnp.where(stance[:, None, None], legs_from_base, 0.0)
    s_map = jnp.concatenate([jnp.eye(6), legs_from_base.reshape(12, 6)], axis=0)   # [18, 6]
    # Generalized contact force: base linear f, base angular R^T (rel x f), legs J^T f.
    gen_f = jnp.concatenate([f.sum(axis=0), rot.T @ jnp.cross(rel, f).sum(axis=0),
                             jnp.einsum("ljx,lx->lj", jt, f).reshape(12)])
    ms = rs.mass_matrix @ s_map                                          # [18, 6]
    base_acc = solve(ms[:6], gen_f[:6] - rs.bias[:6])
    return base_acc, ms, gen_f


def stance_torques(feet: FeetKinematics, rs: RobotState, stance: jax.Array,
                   forces: jax.Array) -> jax.Array:
    """Floating-base inverse dynamics: leg torques [4, 3] that realise ``forces`` [4, 3] (world,
    on the stance feet) with the stance feet held still.

    Solves the base rows for the base acceleration ``a`` (6: linear world, angular base axes)
    with ``qacc = S a``, where ``S`` maps the base acceleration to the stance-leg joint
    accelerations that keep those feet fixed (swing legs: zero), then returns
    ``(M qacc + bias - J_c^T f)`` at the legs (swing legs' entries are not meaningful).
    """
    base_acc, ms, gen_f = _stance_dynamics(feet, rs, stance, forces)
    return (ms[6:] @ base_acc + rs.bias[6:] - gen_f[6:]).reshape(4, 3)


def stance_inertia(feet: FeetKinematics, rs: RobotState) -> jax.Array:
    """[3, 3] the rotational inertia the trunk shows, about the COM and in world axes, when all
    four feet stand still: forces with zero sum and a unit moment about each axis give the
    base angular accelerations ``A``; the inertia is ``T A^-1``.

    It is much smaller than the whole robot's composite inertia in roll (the legs do not roll
    with the trunk), and it is the one an MPC that commands stance forces must use.
    """
    stance = jnp.ones(4, bool)
    lever = feet.contact_pos - rs.com                                    # [4, 3]
    rot = quat_to_mat(rs.quat)
    no_bias = rs.replace(bias=jnp.zeros_like(rs.bias))

    def response(torque):
        # Least-norm forces with zero sum and moment ``torque`` about the COM.
        a = jnp.concatenate([jnp.tile(jnp.eye(3), (1, 4)),
                             jnp.concatenate([skew(lever[j]) for j in range(4)], axis=1)])
        f = jnp.linalg.pinv(a) @ jnp.concatenate([jnp.zeros(3), torque])
        base_acc, _, _ = _stance_dynamics(feet, no_bias, stance, f.reshape(4, 3))
        return rot @ base_acc[3:]

    acc = jax.vmap(response)(jnp.eye(3)).T                               # columns per torque
    inertia = jnp.linalg.inv(acc)
    return 0.5 * (inertia + inertia.T)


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
      feedforward: [4, 3] torques added to every leg before clipping (the estimated joint
        losses' compensation, ``observer``), or None.

    Returns:
      [4, 3] torques, clipped.
    """
    jt = jnp.swapaxes(feet.jac, -1, -2)                                  # [4, joint, xyz]
    tau_stance = stance_torques(feet, rs, stance, forces) - gains.stance_kd * rs.dq
    f_swing = gains.swing_kp * (swing_pos - feet.pos) + gains.swing_kd * (swing_vel - feet.vel)
    tau_swing = jnp.einsum("ljx,lx->lj", jt, f_swing) + rs.leg_bias
    tau = jnp.where(stance[:, None], tau_stance, tau_swing)
    if feedforward is not None:
        tau = tau + feedforward
    return jnp.clip(tau, -torque_limit, torque_limit)
