"""What the controller reads: the measured state, and its own model's dynamics there.

Only measured quantities cross from the plant to the controller, as on a robot: the base pose
and velocity, the joint angles and speeds (``plant.sense`` adds the plant's noise) and the feet's
contact flags. The mass matrix, the bias forces, the centre of mass and the base's rotation come
from **the controller's model** (``robot.mjx_model``, today's ``assets/go2`` figures) evaluated
at a measured state (``model_terms``), never from the plant's data: a plant with other masses or
losses leaves them untouched.

Timing: in the closed loop the model terms of a step are those of the previous measurement, one
physics step (2 ms) old, while positions and velocities are the newest: a controller that
evaluates its model while the next sample arrives. It is also what the controller read from the
simulator before the plant was separate (MuJoCo's data after a step holds the terms of the state
before it), so the ideal plant reproduces those runs exactly (``tests/test_controller.py``);
evaluating them at the newest measurement instead moved the base 1.3 mm over three jumps.

Shape legend: ``4`` legs, ``3`` joints of a leg / xyz, ``18`` the controller's dofs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjxplan.robot import Robot, RobotState, mjx


@struct.dataclass
class ModelTerms:
    """The controller's model evaluated at one measured state.

    Attributes:
      base_rot: [3, 3] base orientation (body to world).
      com: [3] whole-robot centre of mass, world.
      mass_matrix: [18, 18] joint-space inertia (``RobotState`` dof order).
      bias: [18] gravity, Coriolis and the model's own passive forces (``qfrc_bias -
        qfrc_passive``).
    """

    base_rot: jax.Array
    com: jax.Array
    mass_matrix: jax.Array
    bias: jax.Array


def lagged(held: ModelTerms, new: ModelTerms) -> ModelTerms:
    """The terms a step reads (see the timing note above): the dynamics (mass matrix, bias)
    ``held`` from the previous measurement, the kinematics (centre of mass, base rotation)
    ``new`` of this one. Kinematics from the previous measurement would put that
    measurement's noise beside this one's: the COM 5 mm off the base at random on a
    randomized plant (measured: 40 % of jump transitions fail with position noise alone, 94 %
    succeed with no noise)."""
    return held.replace(com=new.com, base_rot=new.base_rot)


def controller_dofs(robot: Robot) -> np.ndarray:
    """[18] dof indices in the order ``RobotState`` documents (base linear, angular, legs)."""
    base = np.arange(robot.ids.qvel_base, robot.ids.qvel_base + 6)
    return np.concatenate([base, robot.ids.joint_dof.ravel()])


def data_terms(robot: Robot, d: mjx.Data) -> ModelTerms:
    """The terms held by an MJX data of the controller's own model: at its state after
    ``mjx.forward``, at the state before the step after ``mjx.step``. The ideal plant is that
    model measured exactly, so its rollouts read them here (the same values ``model_terms``
    computes, without computing them twice)."""
    dofs = controller_dofs(robot)
    return ModelTerms(base_rot=d.xmat[robot.ids.base_body],
                      com=d.subtree_com[robot.ids.base_body],
                      mass_matrix=mjx.full_m(robot.mjx_model, d)[dofs][:, dofs],
                      bias=(d.qfrc_bias - d.qfrc_passive)[dofs])


def model_terms(robot: Robot, qpos: jax.Array, qvel: jax.Array) -> ModelTerms:
    """The controller's model (``robot.mjx_model``) at ``qpos`` [nq], ``qvel`` [nv]: the
    smooth dynamics only (no collision, no constraints)."""
    m = robot.mjx_model
    d = mjx.make_data(m).replace(qpos=qpos, qvel=qvel)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.crb(m, d)
    d = mjx.com_vel(m, d)
    d = mjx.passive(m, d)
    d = mjx.rne(m, d)
    return data_terms(robot, d)


def robot_state(robot: Robot, qpos: jax.Array, qvel: jax.Array, foot_contact: jax.Array,
                terms: ModelTerms) -> RobotState:
    """The controller's view: measured ``qpos`` [nq], ``qvel`` [nv] and ``foot_contact`` [4],
    with the model ``terms`` (the base's angular velocity is rotated to world axes by
    ``terms.base_rot``)."""
    ids = robot.ids
    b, v = ids.qpos_base, ids.qvel_base
    return RobotState(pos=qpos[b:b + 3], quat=qpos[b + 3:b + 7], linvel=qvel[v:v + 3],
                      angvel=terms.base_rot @ qvel[v + 3:v + 6], q=qpos[ids.joint_qpos],
                      dq=qvel[ids.joint_dof], com=terms.com, foot_contact=foot_contact,
                      mass_matrix=terms.mass_matrix, bias=terms.bias)


def exact_state(robot: Robot, qpos: jax.Array, qvel: jax.Array,
                foot_contact: jax.Array) -> RobotState:
    """The controller's view of an exact, instant measurement (model terms at it)."""
    return robot_state(robot, qpos, qvel, foot_contact, model_terms(robot, qpos, qvel))


# --------------------------------------------------------------------------------------------
# MuJoCo C.


def data_terms_mujoco(robot: Robot, d: mujoco.MjData) -> ModelTerms:
    """``data_terms`` of a MuJoCo C data of the controller's own model (after ``mj_forward``:
    at its state; after ``mj_step``: at the state before the step)."""
    m = robot.mj_model
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    dofs = controller_dofs(robot)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return ModelTerms(base_rot=f32(d.xmat[robot.ids.base_body].reshape(3, 3)),
                      com=f32(d.subtree_com[robot.ids.base_body]),
                      mass_matrix=f32(full[dofs][:, dofs]),
                      bias=f32((d.qfrc_bias - d.qfrc_passive)[dofs]))


def model_terms_mujoco(robot: Robot, qpos: np.ndarray, qvel: np.ndarray,
                       scratch: mujoco.MjData) -> ModelTerms:
    """``model_terms`` in MuJoCo C, in ``scratch`` (an ``MjData`` of ``robot.mj_model``)."""
    scratch.qpos[:], scratch.qvel[:] = qpos, qvel
    mujoco.mj_forward(robot.mj_model, scratch)
    return data_terms_mujoco(robot, scratch)


def foot_contact_mujoco(robot: Robot, d: mujoco.MjData) -> np.ndarray:
    """[4] bool: each foot touches the world (a contact with penetration) in ``d``."""
    touching = np.zeros(4, bool)
    for c in d.contact[:d.ncon]:
        if c.dist < 0:
            touching |= (robot.ids.foot_geom == c.geom1) | (robot.ids.foot_geom == c.geom2)
    return touching


def state_from_mujoco(robot: Robot, d: mujoco.MjData) -> RobotState:
    """The controller's view of a MuJoCo C data of the controller's model (exact; the model
    terms at its state)."""
    scratch = mujoco.MjData(robot.mj_model)
    terms = model_terms_mujoco(robot, d.qpos, d.qvel, scratch)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return robot_state(robot, f32(d.qpos), f32(d.qvel),
                       jnp.asarray(foot_contact_mujoco(robot, d)), terms)
