"""The MuJoCo C driver: the step-at-a-time controller, the same plant and the same records and
success tests as ``rollout.rollout``, with MuJoCo's C engine (float64) as the physics.

For checks against MJX and single runs (a Python loop: slow). ``plant_model`` realises a
``plant.Plant`` in a copy of the C model (the fields ``plant.scene_model`` writes in MJX, copied
from it, so the two cannot drift apart); actuation delay, motor envelope and sensing noise are
the same functions as in MJX.

Shape legend: ``T`` transitions, ``4`` legs, ``3`` xyz / joints of a leg.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxplan import controller as ctrl
from mjxplan import gait as gait_lib
from mjxplan import geometry
from mjxplan import measurement
from mjxplan import plant as plant_lib
from mjxplan.robot import Robot, settle_qpos
from mjxplan.rollout import RolloutConfig, Transitions, sanitize, transition_outcome

#: The model fields a plant writes (``plant.scene_model``).
PLANT_FIELDS = ("dof_damping", "dof_frictionloss", "body_mass", "body_inertia", "body_ipos",
                "geom_friction")


def plant_model(robot: Robot, plant: plant_lib.Plant) -> mujoco.MjModel:
    """A copy of ``robot.mj_model`` with ``plant``'s fields (the model itself for an exact
    plant)."""
    if plant.exact:
        return robot.mj_model
    mx = plant_lib.scene_model(robot, plant, robot.plant_mjx_model)
    m = copy.deepcopy(robot.mj_model)
    for name in PLANT_FIELDS:
        getattr(m, name)[:] = np.asarray(getattr(mx, name), np.float64)
    return m


def rollout_mujoco(robot: Robot, config: RolloutConfig, params: ctrl.ControllerParams,
                   plan: np.ndarray, qpos: np.ndarray | None = None,
                   qvel: np.ndarray | None = None, plant: plant_lib.Plant | None = None,
                   key: jax.Array | None = None) -> Transitions:
    """``rollout.rollout`` in MuJoCo C, on flat ground.

    Args:
      plan: [T, 4, 3] targets (world contact points).
      plant: the simulated robot (default ``plant.ideal``); key: its sensing noise.

    Returns:
      ``Transitions`` with arrays ``[T, ...]``.
    """
    if config.reset_on_failure:
        raise ValueError("rollout_mujoco does not support reset_on_failure")
    plant = plant_lib.ideal(robot) if plant is None else plant
    key = jax.random.key(0) if key is None else key
    cc = config.controller
    m = plant_model(robot, plant)
    d = mujoco.MjData(m)
    scratch = mujoco.MjData(robot.mj_model)
    d.qpos[:] = settle_qpos(robot) if qpos is None else qpos
    if qvel is not None:
        d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    sense = jax.jit(lambda k, q, v: plant_lib.sense(plant, k, q, v, robot))
    actuate = jax.jit(lambda tau, dq, buf: plant_lib.actuate(plant, tau, dq, buf))
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731

    def measure(k, terms):
        """(the controller's view of ``d``, the model terms of this measurement)."""
        contact = jnp.asarray(measurement.foot_contact_mujoco(robot, d))
        if plant.exact:
            held = measurement.data_terms_mujoco(robot, d)
            return measurement.robot_state(robot, f32(d.qpos), f32(d.qvel), contact, held), held
        q, v = (np.asarray(x, np.float64) for x in sense(k, f32(d.qpos), f32(d.qvel)))
        new = measurement.model_terms_mujoco(robot, q, v, scratch)
        return measurement.robot_state(robot, f32(q), f32(v), contact,
                                       new if terms is None else terms), new

    plan = np.asarray(plan, np.float32)
    n_tr = plan.shape[0]
    bad_plan = ~np.all(np.isfinite(plan), axis=(-1, -2))
    targets = np.asarray(sanitize(jnp.asarray(plan)))
    key0, key = jax.random.split(key)
    rs, terms = measure(key0, None)
    cs = ctrl.init(cc, params, rs, jnp.asarray(targets))
    step = jax.jit(lambda cs, rs: ctrl.step(cc, params, cs, rs))
    contact_points = jax.jit(lambda rs: ctrl.contact_points(params, rs))
    feet0 = np.asarray(contact_points(rs))
    achieved = np.broadcast_to(feet0, (n_tr + 1, 4, 3)).copy()
    lifted = achieved.copy()
    td_steps = np.round(cc.gait.touchdown * cc.period_steps).astype(int)
    lag = int(round(cc.record_lag / cc.physics_dt))
    n_cycles = n_tr + config.settle_cycles
    flags = np.zeros((3, n_cycles), bool)                              # collision, fall, nan
    peak = np.zeros((n_cycles, 4, 3))
    states, feet_before = [], []
    body = set(robot.ids.body_collision_geoms.tolist())
    limit = robot.torque_limit
    buffer = jnp.zeros((plant_lib.MAX_DELAY_STEPS + 1, 4, 3), jnp.float32)
    for c in range(n_cycles):
        states.append(rs)
        feet_before.append(np.asarray(contact_points(rs)))
        for _ in range(cc.period_steps):
            k = int(cs.step)
            true = measurement.robot_state(robot, f32(d.qpos), f32(d.qvel), rs.foot_contact,
                                           terms)                 # records and judging only
            phase = gait_lib.foot_phase(cc.gait, k * cc.physics_dt, n_tr)
            n = np.asarray(phase.foothold)
            stance = np.asarray(phase.in_stance)
            pts = np.asarray(contact_points(true))
            record = stance & (n >= 1) & (k == (n - 1) * cc.period_steps + td_steps + lag)
            achieved[n[record], np.where(record)[0]] = pts[record]
            lifted[n[stance], np.where(stance)[0]] = pts[stance]
            up = geometry.quat_to_mat(true.quat)[2, 2]
            stand_z = np.asarray(cs.footholds)[n, np.arange(4), 2].mean()
            flags[1, c] |= bool(true.pos[2] - stand_z < config.min_base_height
                                or up < np.cos(config.max_tilt))
            cs, tau = step(cs, rs)
            applied, buffer = actuate(jnp.nan_to_num(tau), true.dq, buffer)
            applied = np.asarray(applied)
            peak[c] = np.maximum(peak[c], np.abs(applied) / limit)
            d.ctrl[:] = robot.ctrl_from_leg_torques(applied)
            mujoco.mj_step(m, d)
            if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                flags[2, c:] = True
                break
            flags[0, c] |= any(con.dist < 0 and (con.geom1 in body or con.geom2 in body)
                               for con in d.contact[:d.ncon])
            rs, terms = measure(jax.random.fold_in(key, k), terms)
        if flags[2, c]:
            break
    while len(states) < n_cycles:                                        # after a NaN
        states.append(states[-1])
        feet_before.append(feet_before[-1])
    states.append(rs)
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)       # noqa: E731
    err_h, slip, collision, fallen, nonfinite, success = transition_outcome(
        config, jnp.asarray(targets), jnp.asarray(achieved[1:]), jnp.asarray(lifted[1:]),
        flags[0], flags[1], flags[2], jnp.asarray(bad_plan))
    all_states = stack(states)
    return Transitions(
        state_before=jax.tree.map(lambda s: s[:n_tr], all_states),
        state_after=jax.tree.map(lambda s: s[1:n_tr + 1], all_states),
        feet_before=jnp.asarray(np.stack(feet_before)[:n_tr]),
        targets=jnp.asarray(targets),
        commanded=cs.footholds[1:],
        achieved=jnp.asarray(achieved[1:]),
        contact_error=err_h,
        slip=slip,
        collision=collision,
        fallen=fallen,
        nonfinite=nonfinite,
        success=success,
        peak_torque_ratio=jnp.asarray(peak[:n_tr]),
        reset=jnp.zeros(n_tr, bool),
        active=jnp.ones(n_tr, bool),
    )
