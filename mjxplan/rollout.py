"""Closed-loop simulation in MJX.

For now: the MJX state helpers and the physics-only baseline (a joint PD holding the robot up),
which the tests and benchmarks compare the controller against.

Shape legend: ``B`` batch, ``N`` physics steps, ``4`` legs, ``3`` xyz / joints of a leg.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import robot as robot_lib
from mjxplan.robot import Robot, mjx

#: Joint PD gains of the physics-only baseline (N m / rad, N m s / rad).
HOLD_KP = 80.0
HOLD_KD = 2.0


def init_data(robot: Robot, qpos: jax.Array | None = None,
              qvel: jax.Array | None = None) -> mjx.Data:
    """An MJX data at ``qpos``/``qvel`` (default: the home keyframe at rest), kinematics done.

    Args:
      qpos: [nq] or None.
      qvel: [nv] or None.
    """
    m = robot.mjx_model
    d = mjx.make_data(m)
    qpos = jnp.asarray(robot.home_qpos if qpos is None else qpos, dtype=d.qpos.dtype)
    qvel = jnp.zeros(m.nv, d.qvel.dtype) if qvel is None else jnp.asarray(qvel, d.qvel.dtype)
    d = d.replace(qpos=qpos, qvel=qvel)
    return mjx.forward(m, d)


def step_with_torques(robot: Robot, d: mjx.Data, tau: jax.Array) -> mjx.Data:
    """One physics step with leg torques ``tau`` [4, 3] held over the step."""
    return mjx.step(robot.mjx_model, d.replace(ctrl=robot.ctrl_from_leg_torques(tau)))


def hold_torques(robot: Robot, d: mjx.Data, kp: float = HOLD_KP, kd: float = HOLD_KD,
                 q_ref: jax.Array | None = None) -> jax.Array:
    """Joint PD torques [4, 3] towards ``q_ref`` (default: the home pose)."""
    q_ref = jnp.asarray(robot.home_qpos)[robot.ids.joint_qpos] if q_ref is None else q_ref
    return robot_lib.joint_pd_torques(robot.joint_angles(d.qpos), robot.joint_velocities(d.qvel),
                                      q_ref, kp, kd, jnp.asarray(robot.torque_limit))


def pd_hold(robot: Robot, d: mjx.Data, n_steps: int, kp: float = HOLD_KP,
            kd: float = HOLD_KD) -> tuple[mjx.Data, jax.Array]:
    """Physics-only baseline: ``n_steps`` MJX steps under a joint PD to the home pose.

    Args:
      d: initial MJX data (one robot; ``vmap`` for a batch).
      n_steps: static number of physics steps.

    Returns:
      The final data and the base position after every step, [N, 3].
    """
    base = robot.ids.qpos_base

    def body(d, _):
        d = step_with_torques(robot, d, hold_torques(robot, d, kp, kd))
        return d, d.qpos[base:base + 3]

    return jax.lax.scan(body, d, None, length=n_steps)


def settle_qpos(robot: Robot, seconds: float = 1.0) -> np.ndarray:
    """The home pose after ``seconds`` of PD hold in MuJoCo C (feet loaded, at rest)."""
    import mujoco
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.home_qpos
    for _ in range(int(round(seconds / m.opt.timestep))):
        tau = robot_lib.joint_pd_torques(
            d.qpos[robot.ids.joint_qpos], d.qvel[robot.ids.joint_dof],
            robot.home_qpos[robot.ids.joint_qpos], HOLD_KP, HOLD_KD, robot.torque_limit)
        d.ctrl[:] = robot.ctrl_from_leg_torques(np.asarray(tau))
        mujoco.mj_step(m, d)
    return d.qpos.copy()
