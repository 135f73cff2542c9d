"""Closed-loop simulation of contact plans in MJX.

``rollout`` simulates a whole contact plan (world footholds ``[T, 4, 3]``) under the controller
as one ``lax.scan`` (cycles, then MPC re-plans, then physics steps) and returns per-transition
records (``Transitions``). It is written for one robot: ``jax.vmap`` it over plans and initial
states. ``mujoco_c.rollout_mujoco`` runs the same controller, plant and records in MuJoCo C. Also
here: MJX state helpers and the physics-only baseline (a joint PD holding the
robot up) that benchmarks compare the controller against.

Definitions (DESIGN.md §5; the failure rules follow the paper's simulator, §3b):
- collision (``body_collision``, every physics step): a penetrating contact between a non-foot
  robot geom (``robot.ids.body_collision_geoms``: trunk, head, hips, thighs, shanks/knees) and
  the ground or a stone;
- fall (``is_fallen``, every physics step): the base is lower than ``min_base_height`` above the
  mean height of its current footholds, or its up axis tilts more than ``max_tilt`` (0.5 rad)
  from vertical;
- achieved contact: the foot's contact point ``record_lag`` after its scheduled touch-down;
- contact error: horizontal distance between the plan's target and the achieved contact;
- slip: horizontal distance the foot moved on its foothold between that instant and its next
  lift-off (for the last transition: the end of the settle period); it counts against the
  transition that put the foot there;
- transition success (``transition_outcome``, shared with ``mujoco_c.rollout_mujoco``): no
  collision, no fall and no NaN during the cycle, every achieved contact within ``e_max``
  (3-D) of its target, and no foot slipping more than ``max_slip`` (2 cm). A fall or a NaN
  fails every later transition too (without ``reset_on_failure``); a collision, fall or NaN
  in the settle cycles after the plan fails its last transition.
- settle records: the true contact points at the end of each settle cycle
  (``Transitions.settle_feet``) and whether that cycle was clean (``settle_ok``), one gait
  period apart: ``verify`` holds the plan to its goal with them.

Shape legend: ``T`` transitions, ``N`` physics steps, ``4`` legs, ``3`` xyz / joints of a leg.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import controller as ctrl
from mjxplan import gait as gait_lib
from mjxplan import geometry
from mjxplan import measurement
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan.robot import Robot, RobotState, mjx

from mjxplan.robot import HOLD_KD, HOLD_KP, settle_qpos  # noqa: E402  (used and re-exported)


def init_data(robot: Robot, qpos: jax.Array | None = None, qvel: jax.Array | None = None,
              model: mjx.Model | None = None) -> mjx.Data:
    """An MJX data at ``qpos``/``qvel`` (default: the home keyframe at rest), kinematics done.

    Args:
      qpos: [nq] or None.
      qvel: [nv] or None.
      model: the MJX model to use (default ``robot.mjx_model``; a stone world from
        ``terrain.world_model``).
    """
    m = robot.mjx_model if model is None else model
    d = mjx.make_data(m)
    qpos = jnp.asarray(robot.home_qpos if qpos is None else qpos, dtype=d.qpos.dtype)
    qvel = jnp.zeros(m.nv, d.qvel.dtype) if qvel is None else jnp.asarray(qvel, d.qvel.dtype)
    d = d.replace(qpos=qpos, qvel=qvel)
    return mjx.forward(m, d)


def step_with_torques(robot: Robot, d: mjx.Data, tau: jax.Array,
                      model: mjx.Model | None = None) -> mjx.Data:
    """One physics step with leg torques ``tau`` [4, 3] held over the step (in ``model``,
    default ``robot.mjx_model``)."""
    m = robot.mjx_model if model is None else model
    return mjx.step(m, d.replace(ctrl=robot.ctrl_from_leg_torques(tau)))


def hold_torques(robot: Robot, d: mjx.Data, kp: float = HOLD_KP, kd: float = HOLD_KD,
                 q_ref: jax.Array | None = None) -> jax.Array:
    """Joint PD torques [4, 3] towards ``q_ref`` (default: the home pose)."""
    q_ref = jnp.asarray(robot.home_qpos)[robot.ids.joint_qpos] if q_ref is None else q_ref
    return robot_lib.joint_pd_torques(robot.joint_angles(d.qpos), robot.joint_velocities(d.qvel),
                                      q_ref, kp, kd, jnp.asarray(robot.torque_limit))


def pd_hold(robot: Robot, d: mjx.Data, n_steps: int, kp: float = HOLD_KP,
            kd: float = HOLD_KD, q_ref: jax.Array | None = None,
            model: mjx.Model | None = None) -> tuple[mjx.Data, jax.Array]:
    """Physics-only baseline: ``n_steps`` MJX steps under a joint PD to ``q_ref`` [4, 3]
    (default: the home pose).

    Args:
      d: initial MJX data (one robot; ``vmap`` for a batch).
      n_steps: static number of physics steps.
      model: the MJX model (default ``robot.mjx_model``).

    Returns:
      The final data and the base position after every step, [N, 3].
    """
    base = robot.ids.qpos_base

    def body(d, _):
        d = step_with_torques(robot, d, hold_torques(robot, d, kp, kd, q_ref), model)
        return d, d.qpos[base:base + 3]

    return jax.lax.scan(body, d, None, length=n_steps)


# --------------------------------------------------------------------------------------------
# Contact-plan rollouts.


def robot_state(robot: Robot, d: mjx.Data) -> RobotState:
    """The controller's view of an MJX data (one robot), measured exactly: its position and
    velocity, its feet's contacts, the controller model's terms there."""
    return measurement.exact_state(robot, d.qpos, d.qvel,
                                   geom_touching(robot, d, robot.ids.foot_geom))


def geom_touching(robot: Robot, d: mjx.Data, geoms: np.ndarray) -> jax.Array:
    """[len(geoms)] bool: each geom has an active contact (penetration) with the world."""
    contact = d._impl.contact
    active = contact.dist < 0.0                                          # [C]
    hit = (contact.geom[:, 0][None, :] == geoms[:, None]) | \
          (contact.geom[:, 1][None, :] == geoms[:, None])                # [G, C]
    return jnp.any(hit & active[None, :], axis=-1)


def body_collision(robot: Robot, d: mjx.Data) -> jax.Array:
    """[] bool the collision test of one instant: a non-foot robot geom
    (``robot.ids.body_collision_geoms``) has a penetrating contact with the ground or a stone."""
    return jnp.any(geom_touching(robot, d, robot.ids.body_collision_geoms))


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static rollout settings.

    Attributes:
      controller: the controller settings (gait, MPC, re-plan rate).
      settle_cycles: extra gait periods of standing on the last footholds after the plan
        (verification uses 3: ``verify.VerifyConfig.goal_checks``).
      e_max: largest distance (m) between target and achieved contact of a successful
        transition.
      min_base_height: the robot has fallen when the base is lower than this above the mean
        height of its current footholds (m).
      max_tilt: ... or when its up axis tilts more than this from vertical (rad; the paper's
        0.5).
      max_slip: largest horizontal foot motion on a foothold from the achieved contact to the
        next lift-off of a successful transition (m; the paper's 2 cm).
      reset_on_failure: when a cycle ends with a collision, fall or NaN, the robot is put
        back standing at the initial state and the rest of the plan is shifted (per foot) so
        that its next stance is the initial feet; the plan goes on from there. Data
        collection uses this so that no simulated cycle is wasted after a failure.
      record_qpos: also return ``Transitions.qpos_trace`` (for animations).
    """

    controller: ctrl.ControllerConfig
    settle_cycles: int = 1
    e_max: float = 0.08
    min_base_height: float = 0.12
    max_tilt: float = 0.5
    max_slip: float = 0.02
    reset_on_failure: bool = False
    record_qpos: bool = False


def default_rollout_config(gait: str, **overrides) -> RolloutConfig:
    """The rollout settings of ``gait``; keyword overrides replace ``RolloutConfig`` fields or,
    when not one of them, controller fields."""
    own = {f.name for f in dataclasses.fields(RolloutConfig)}
    mine = {k: v for k, v in overrides.items() if k in own}
    rest = {k: v for k, v in overrides.items() if k not in own}
    return RolloutConfig(controller=ctrl.default_config(gait, **rest), **mine)


#: Target-adjustment hook: (robot state before the cycle, current feet [4, 3], targets [4, 3],
#: all world) -> residual [4, 3] added to the targets. ``None`` means no adjustment.
ResidualFn = Callable[[RobotState, jax.Array, jax.Array], jax.Array]


@struct.dataclass
class Transitions:
    """Per-transition records of one rollout (arrays ``[T, ...]``).

    Attributes:
      state_before: the robot state at the start of each cycle (``robot.RobotState`` [T]).
      state_after: the robot state at the end of each cycle.
      feet_before: [T, 4, 3] contact points at the start of each cycle (world).
      targets: [T, 4, 3] the plan's footholds.
      commanded: [T, 4, 3] the footholds given to the controller (targets + residual).
      achieved: [T, 4, 3] achieved contact points.
      contact_error: [T, 4] horizontal target-to-achieved distance (m).
      slip: [T, 4] horizontal foot motion from touch-down to the next lift-off (m).
      collision, fallen, nonfinite: [T] bool, during the cycle.
      success: [T] bool transition success.
      reset: [T] bool the transition started from the initial state after a reset
        (``reset_on_failure``); its ``targets`` are the shifted ones.
      peak_torque_ratio: [T, 4, 3] largest |torque| / limit during the cycle.
      active: [T] bool the transition was executed (``rollout``'s ``num_transitions``).
      qpos_trace: [T + settle, R, nq] qpos at the end of every re-plan interval (R per
        cycle) with ``RolloutConfig.record_qpos`` (for animations), else None.
      settle_feet: [S, 4, 3] the feet's true contact points at the end of each of the
        ``settle_cycles`` S after the last executed transition (one gait period apart).
        None in records that do not carry them (``mujoco_c``).
      settle_ok: [S] bool no collision, fall or NaN during that settle cycle (None there too).
    """

    state_before: RobotState
    state_after: RobotState
    feet_before: jax.Array
    targets: jax.Array
    commanded: jax.Array
    achieved: jax.Array
    contact_error: jax.Array
    slip: jax.Array
    collision: jax.Array
    fallen: jax.Array
    nonfinite: jax.Array
    success: jax.Array
    peak_torque_ratio: jax.Array
    reset: jax.Array
    active: jax.Array
    qpos_trace: jax.Array | None = None
    settle_feet: jax.Array | None = None
    settle_ok: jax.Array | None = None


@struct.dataclass
class _Carry:
    d: mjx.Data                  # the plant's true state
    sensed: RobotState           # what the controller reads (measured, model terms)
    terms: measurement.ModelTerms   # the model at the latest measurement (used next step)
    torques: jax.Array           # [MAX_DELAY_STEPS + 1, 4, 3] commanded, newest first
    key: jax.Array               # sensing noise
    cs: ctrl.ControllerState
    achieved: jax.Array          # [T + 1, 4, 3]
    lifted: jax.Array            # [T + 1, 4, 3]
    failed: jax.Array            # [] once NaN: physics frozen
    targets: jax.Array           # [T, 4, 3] the plan (shifted after resets)
    last_bad: jax.Array          # [] the last cycle had a collision, fall or NaN


@struct.dataclass
class _StepFlags:
    collision: jax.Array
    fallen: jax.Array
    nonfinite: jax.Array
    torque_ratio: jax.Array      # [4, 3]


def sanitize(x: jax.Array) -> jax.Array:
    """Non-finite values to finite ones (NaN -> 0, +-inf -> +-1 km)."""
    return jnp.clip(jnp.nan_to_num(x, nan=0.0, posinf=1e3, neginf=-1e3), -1e3, 1e3)


def data_finite(d: mjx.Data) -> jax.Array:
    """[] bool: every position and velocity of ``d`` is finite."""
    return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))


def is_fallen(config: RolloutConfig, pos: jax.Array, quat: jax.Array,
              stand_z: jax.Array) -> jax.Array:
    """The fall test of one instant: the base (position ``pos`` [3], orientation ``quat`` [4]
    w, x, y, z) is lower than ``config.min_base_height`` above ``stand_z`` (the mean height of
    the current footholds), or its up axis tilts more than ``config.max_tilt`` from vertical.
    Returns a [] bool (batch with ``vmap``)."""
    up_z = geometry.quat_to_mat(quat)[2, 2]
    return (pos[2] - stand_z < config.min_base_height) | (up_z < np.cos(config.max_tilt))


def _measure(robot: Robot, plant: plant_lib.Plant, d: mjx.Data, key: jax.Array,
             terms: measurement.ModelTerms | None
             ) -> tuple[RobotState, measurement.ModelTerms]:
    """The controller's view of the plant's ``d`` and the model terms at this measurement.

    The view uses ``terms``, the previous measurement's (see ``measurement``); None: this
    measurement's own (the first one). The ideal plant is the controller's model measured
    exactly: the simulator's data already holds the model's terms at the previous state.
    """
    contact = geom_touching(robot, d, robot.ids.foot_geom)
    if plant.exact:
        held = measurement.data_terms(robot, d)
        return measurement.robot_state(robot, d.qpos, d.qvel, contact, held), held
    qpos, qvel = plant_lib.sense(plant, key, d.qpos, d.qvel, robot)
    new = measurement.model_terms(robot, qpos, qvel)
    view = new if terms is None else measurement.lagged(terms, new)
    return measurement.robot_state(robot, qpos, qvel, contact, view), new


def rollout(robot: Robot, config: RolloutConfig, params: ctrl.ControllerParams,
            plan: jax.Array, qpos: jax.Array | None = None, qvel: jax.Array | None = None,
            residual_fn: ResidualFn | None = None,
            model: mjx.Model | None = None,
            num_transitions: int | jax.Array | None = None,
            plant: plant_lib.Plant | None = None,
            key: jax.Array | None = None) -> Transitions:
    """Simulates ``plan`` [T, 4, 3] (world contact points) from ``qpos``/``qvel`` in MJX.

    The controller reads only the measured state (``plant.sense``) and its own model's terms
    there (``measurement``); its torques reach the plant through the plant's motors
    (``plant.actuate``). Success tests judge the plant's true state.

    Args:
      robot: the robot (its MJX model is the scene).
      config: static settings.
      params: controller parameters (batchable).
      plan: [T, 4, 3] targets; transition ``i`` moves every foot to ``plan[i]``.
      qpos, qvel: initial state (default: standing at rest, ``settle_qpos``).
      residual_fn: target-adjustment hook, called before each cycle (default: none).
      model: the scene to simulate in, built on ``plant.base_model`` (default: flat ground; a
        stepping-stone world from ``terrain.world_model``); the plant's fields are written
        into it.
      num_transitions: execute only the first n <= T transitions (may be traced), then the
        settle phase; the cycles after it are skipped, not simulated, which saves their cost
        when n is the same for the whole batch (an argument ``vmap`` does not map). Default T.
      plant: the simulated robot (default ``plant.ideal``: the controller's own model).
      key: PRNG key of the sensing noise (default ``jax.random.key(0)``).

    Returns:
      ``Transitions`` with arrays ``[T, ...]``; every value is finite; ``active`` marks the
      executed transitions (the others keep their initial records and fail).
    """
    # Full float32 matrix products: on GPUs XLA's default (TF32 on NVIDIA Ampere and later)
    # degrades the MPC's Riccati solves and the contact dynamics enough to fail most trot
    # transitions (measured on an H100: 2 % success vs 71 % on the CPU, same plans).
    with jax.default_matmul_precision("highest"):
        return _rollout(robot, config, params, plan, qpos, qvel, residual_fn, model,
                        num_transitions, plant, key)


def _rollout(robot, config, params, plan, qpos, qvel, residual_fn, model,
             num_transitions, plant, key) -> Transitions:
    plant = plant_lib.ideal(robot) if plant is None else plant
    model = plant_lib.base_model(robot, plant) if model is None else model
    if not plant.exact:
        model = plant_lib.scene_model(robot, plant, model)
    key = jax.random.key(0) if key is None else key
    cc = config.controller
    n_tr = plan.shape[0]
    n_act = jnp.asarray(n_tr if num_transitions is None else num_transitions, jnp.int32)
    plan = jnp.asarray(plan, jnp.float32)
    bad_plan = ~jnp.all(jnp.isfinite(plan), axis=(-1, -2))              # [T]
    targets = sanitize(plan)
    d0 = init_data(robot, settle_qpos(robot) if qpos is None else qpos, qvel, model)
    key0, key = jax.random.split(key)
    sensed0, terms0 = _measure(robot, plant, d0, key0, None)
    cs0 = ctrl.init(cc, params, sensed0, targets, n_act)
    feet0 = cs0.footholds[0]
    limit = jnp.asarray(robot.torque_limit)
    lag_steps = int(round(cc.record_lag / cc.physics_dt))
    td_steps = np.round(cc.gait.touchdown * cc.period_steps).astype(np.int32)   # [4]
    legs = jnp.arange(4)

    def physics_step(carry: _Carry, _):
        rs = carry.sensed
        true = measurement.robot_state(robot, carry.d.qpos, carry.d.qvel, rs.foot_contact,
                                       carry.terms)             # records and judging only
        phase = gait_lib.foot_phase(cc.gait, carry.cs.step * cc.physics_dt, n_act)
        cs, tau = ctrl.torques(cc, params, carry.cs, rs)
        tau = jnp.nan_to_num(tau)
        applied, torques = plant_lib.actuate(plant, tau, true.dq, carry.torques)
        d_next = step_with_torques(robot, carry.d, applied, model)
        ok = data_finite(d_next) & ~carry.failed
        d_next = jax.tree.map(lambda a, b: jnp.where(ok, a, b), d_next, carry.d)
        sensed, terms = _measure(robot, plant, d_next, jax.random.fold_in(carry.key, carry.cs.step),
                                 carry.terms)
        cs, sensed = ctrl.estimate(cc, params, cs, sensed)
        # Contact records: foothold n of foot j is "achieved" lag steps after touch-down, and
        # "lifted" at the last step it is stood on.
        step_idx = carry.cs.step
        pts = ctrl.contact_points(params, true)
        n = phase.foothold
        td_step = (n - 1) * cc.period_steps + td_steps
        record = phase.in_stance & (n >= 1) & (step_idx == td_step + lag_steps)
        achieved = carry.achieved.at[n, legs].set(
            jnp.where(record[:, None], pts, carry.achieved[n, legs]))
        lifted = carry.lifted.at[n, legs].set(
            jnp.where(phase.in_stance[:, None], pts, carry.lifted[n, legs]))
        # Failure flags.
        stand_z = carry.cs.footholds[n, legs, 2].mean()
        fallen = is_fallen(config, true.pos, true.quat, stand_z)
        flags = _StepFlags(collision=body_collision(robot, d_next),
                           fallen=fallen, nonfinite=~ok,
                           torque_ratio=jnp.abs(applied) / limit)
        return carry.replace(d=d_next, sensed=sensed, terms=terms, torques=torques, cs=cs,
                             achieved=achieved, lifted=lifted, failed=carry.failed | ~ok), flags

    def replan_interval(carry: _Carry, _):
        cs = ctrl.replan(cc, params, carry.cs, carry.sensed)
        cs = cs.replace(forces=jnp.nan_to_num(cs.forces))
        carry, flags = jax.lax.scan(physics_step, carry.replace(cs=cs), None,
                                    length=cc.replan_steps)
        return carry, (flags, carry.d.qpos if config.record_qpos else None)

    def reset(carry: _Carry, c):
        """Back to the initial state; the plan from foothold c on is shifted per foot so that
        foothold c is the initial feet."""
        shift = feet0 - carry.cs.footholds[c]                            # [4, 3]
        n = jnp.arange(n_tr + 1)[:, None, None]
        fh = jnp.where(n >= c, carry.cs.footholds + shift, carry.cs.footholds)
        tg = jnp.where(n[:-1] >= c, carry.targets + shift, carry.targets)   # transitions >= c
        # The same robot stands up again: the controller keeps what it has learnt of its joints.
        learnt = cs0.observer.replace(gram=carry.cs.observer.gram, moment=carry.cs.observer.moment)
        cs = cs0.replace(step=carry.cs.step, footholds=fh, observer=learnt)
        return carry.replace(d=d0, sensed=sensed0, terms=terms0, torques=jnp.zeros_like(
            carry.torques), cs=cs, targets=tg, failed=jnp.zeros((), bool))

    def run_cycle(carry: _Carry, c):
        was_reset = jnp.zeros((), bool)
        if config.reset_on_failure:
            was_reset = carry.last_bad & (c < n_tr)
            carry = jax.lax.cond(was_reset, reset, lambda carry, c: carry, carry, c)
        rs = carry.sensed
        feet = ctrl.contact_points(params, rs)
        if residual_fn is not None:
            nxt = jnp.minimum(c + 1, n_tr)
            res = residual_fn(rs, feet, carry.cs.footholds[nxt])
            res = jnp.where(c < n_tr, jnp.nan_to_num(res), 0.0)
            fh = carry.cs.footholds.at[nxt].add(res)
            carry = carry.replace(cs=carry.cs.replace(footholds=fh))
        carry, (flags, qpos) = jax.lax.scan(replan_interval, carry, None,
                                            length=cc.replans_per_cycle)
        flags = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), flags)
        summary = _StepFlags(collision=flags.collision.any(), fallen=flags.fallen.any(),
                             nonfinite=flags.nonfinite.any(),
                             torque_ratio=flags.torque_ratio.max(axis=0))
        carry = carry.replace(last_bad=summary.collision | summary.fallen | summary.nonfinite)
        true = measurement.robot_state(robot, carry.d.qpos, carry.d.qvel,
                                       carry.sensed.foot_contact, carry.terms)
        end_feet = ctrl.contact_points(params, true)                     # judging only
        return carry, (rs, feet, summary, was_reset, qpos, end_feet)

    def skip_cycle(carry: _Carry, c):
        rs = carry.sensed
        none = jnp.zeros((), bool)
        qpos = (jnp.broadcast_to(carry.d.qpos, (cc.replans_per_cycle,) + carry.d.qpos.shape)
                if config.record_qpos else None)
        return carry, (rs, ctrl.contact_points(params, rs),
                       _StepFlags(collision=none, fallen=none, nonfinite=none,
                                  torque_ratio=jnp.zeros((4, 3))), none, qpos,
                       jnp.zeros((4, 3), jnp.float32))

    def cycle(carry: _Carry, c):
        if num_transitions is None:
            return run_cycle(carry, c)
        return jax.lax.cond(c < n_act + config.settle_cycles, run_cycle, skip_cycle, carry, c)

    t_total = n_tr + config.settle_cycles
    carry0 = _Carry(d=d0, sensed=sensed0, terms=terms0,
                    torques=jnp.zeros((plant_lib.MAX_DELAY_STEPS + 1, 4, 3), jnp.float32),
                    key=key, cs=cs0, achieved=jnp.broadcast_to(feet0, (n_tr + 1, 4, 3)),
                    lifted=jnp.broadcast_to(feet0, (n_tr + 1, 4, 3)),
                    failed=jnp.zeros((), bool), targets=targets, last_bad=jnp.zeros((), bool))
    carry, (states, feet, flags, was_reset, qpos_trace, end_feet) = jax.lax.scan(
        cycle, carry0, jnp.arange(t_total))
    targets = carry.targets
    final_state = carry.sensed
    states_all = jax.tree.map(lambda s, f: jnp.concatenate([s, f[None]], axis=0),
                              states, final_state)
    achieved = carry.achieved[1:]
    out = transition_outcome(config, targets, achieved, carry.lifted[1:], flags.collision,
                             flags.fallen, flags.nonfinite, bad_plan,
                             persist=not config.reset_on_failure, num_active=n_act)
    err_h, slip, collision, fallen, nonfinite, success = out
    clean = sanitize
    n_settle = config.settle_cycles
    settle_feet = jax.lax.dynamic_slice_in_dim(end_feet, n_act, n_settle)
    clean_cycle = ~(flags.collision | flags.fallen | flags.nonfinite)
    settle_ok = jax.lax.dynamic_slice_in_dim(clean_cycle, n_act, n_settle)
    return Transitions(
        state_before=jax.tree.map(lambda s: clean(s[:n_tr]), states_all),
        state_after=jax.tree.map(lambda s: clean(s[1:n_tr + 1]), states_all),
        feet_before=clean(feet[:n_tr]),
        targets=targets,
        commanded=clean(carry.cs.footholds[1:]),
        achieved=clean(achieved),
        contact_error=clean(err_h),
        slip=clean(slip),
        collision=collision,
        fallen=fallen,
        nonfinite=nonfinite,
        success=success,
        peak_torque_ratio=clean(flags.torque_ratio[:n_tr]),
        reset=was_reset[:n_tr],
        active=jnp.arange(n_tr) < n_act,
        qpos_trace=qpos_trace,
        settle_feet=clean(settle_feet),
        settle_ok=settle_ok,
    )


def transition_outcome(config: RolloutConfig, targets: jax.Array, achieved: jax.Array,
                       lifted: jax.Array, cycle_collision: jax.Array, cycle_fallen: jax.Array,
                       cycle_nonfinite: jax.Array, bad_plan: jax.Array, persist: bool = True,
                       num_active: int | jax.Array | None = None):
    """Per-transition errors and success flags from a rollout's records (the rules of the
    module docstring; ``mujoco_c.rollout_mujoco`` calls it too).

    Args:
      targets, achieved, lifted: [T, 4, 3] plan targets, contact points after touch-down and
        at the next lift-off (or the end of the settle phase).
      cycle_collision, cycle_fallen, cycle_nonfinite: [T + settle] flags per simulated cycle.
      bad_plan: [T] True where the plan's targets were not finite.
      persist: a fall or NaN fails every later transition too (False with resets).
      num_active: transitions executed (default T); the settle phase follows them and the
        later transitions fail.

    Returns:
      contact error [T, 4], slip [T, 4], collision [T], fallen [T], nonfinite [T], success [T].
      A fall or a NaN persists (later transitions fail too); failures during the settle phase
      count against the last transition. A transition with a foot's slip over
      ``config.max_slip`` fails.
    """
    n_tr = targets.shape[0]
    err_h = jnp.linalg.norm((achieved - targets)[..., :2], axis=-1)
    err_3d = jnp.linalg.norm(achieved - targets, axis=-1)
    slip = jnp.linalg.norm((lifted - achieved)[..., :2], axis=-1)
    collision = jnp.asarray(cycle_collision[:n_tr])
    fallen = jnp.asarray(cycle_fallen[:n_tr])
    nonfinite = jnp.asarray(cycle_nonfinite[:n_tr])
    if persist:
        fallen, nonfinite = jnp.cumsum(fallen) > 0, jnp.cumsum(nonfinite) > 0
    n_act = n_tr if num_active is None else num_active
    cyc = jnp.arange(len(cycle_collision))
    settle = (cyc >= n_act) & (cyc < n_act + config.settle_cycles)
    settle_fail = jnp.any(settle & (jnp.asarray(cycle_collision) | jnp.asarray(cycle_fallen)
                                    | jnp.asarray(cycle_nonfinite)))
    active = jnp.arange(n_tr) < n_act
    slipped = jnp.any(slip > config.max_slip, axis=-1)
    success = (~collision & ~fallen & ~nonfinite & jnp.all(err_3d <= config.e_max, axis=-1)
               & ~slipped & ~bad_plan & active)
    success = success & ~(settle_fail & (jnp.arange(n_tr) == n_act - 1))
    return err_h, slip, collision, fallen, nonfinite, success


def random_plans(key: jax.Array, start_feet: jax.Array, batch: int, num_transitions: int,
                 forward: tuple[float, float] = (0.10, 0.20), lateral: float = 0.05,
                 perturbation: float = 0.03, height: float = 0.02) -> jax.Array:
    """Random flat-ground contact plans: the stance moves by a random step per transition and
    each target gets an independent per-foot perturbation.

    Args:
      key: PRNG key.
      start_feet: [4, 3] contact points the plans start from.
      batch: B plans.
      num_transitions: T transitions per plan.
      forward: range of the forward step per transition (m).
      lateral: largest lateral step per transition (m, either side).
      perturbation: largest per-foot horizontal perturbation of a target (m, each axis).
      height: largest per-foot target height offset (m, either sign).

    Returns:
      [B, T, 4, 3] targets (world contact points).
    """
    k_fwd, k_lat, k_xy, k_z = jax.random.split(key, 4)
    shape = (batch, num_transitions)
    fwd = jax.random.uniform(k_fwd, shape, minval=forward[0], maxval=forward[1])
    lat = jax.random.uniform(k_lat, shape, minval=-lateral, maxval=lateral)
    steps = jnp.stack([fwd, lat, jnp.zeros_like(fwd)], axis=-1)
    base = jnp.cumsum(steps, axis=1)                                     # [B, T, 3]
    xy = jax.random.uniform(k_xy, shape + (4, 2), minval=-perturbation, maxval=perturbation)
    z = jax.random.uniform(k_z, shape + (4, 1), minval=-height, maxval=height)
    return start_feet + base[:, :, None, :] + jnp.concatenate([xy, z], axis=-1)


def start_feet(robot: Robot, params: ctrl.ControllerParams,
               qpos: np.ndarray | None = None) -> jax.Array:
    """[4, 3] contact points of the feet at ``qpos`` (default: standing at rest)."""
    qpos = settle_qpos(robot) if qpos is None else qpos
    # Jitted: MJX's forward pass run op by op takes tens of seconds on a CPU.
    return jax.jit(lambda prm, q: ctrl.contact_points(prm, robot_state(robot, init_data(
        robot, q))))(params, jnp.asarray(qpos))
