"""The contact-plan controller: gait schedule + MPC + whole-body torques, one step at a time.

The controller follows a sequence of footholds ``F`` [T + 1, 4, 3] (world contact points on
the ground surface; ``F[0]`` is where the feet stand when the plan starts, ``F[i + 1]`` the
targets of transition ``i``). It is simulator-agnostic: it reads a ``robot.RobotState`` and
returns leg torques, so the same code drives MJX (``rollout``), MuJoCo C or a robot::

    cfg = controller.default_config("jump")
    params = controller.default_params(go2)
    cs = controller.init(cfg, params, robot_state, plan)          # plan: [T, 4, 3]
    for _ in range(n):
        cs, tau = controller.step(cfg, params, cs, robot_state)    # tau: [4, 3]
        ... apply tau for one physics step, measure robot_state ...

``step`` re-solves the MPC every ``replan_steps`` physics steps (``lax.cond``); batched code
(``rollout``) calls ``replan`` and ``torques`` directly on a fixed schedule instead, so that a
``vmap`` does not evaluate the solve at every step.

COM reference: the COM sits ``com_height`` above the mean of the footholds it stands on, over
their centroid, at the middle of each cycle's first all-feet-down window ("anchors"); between
anchors it moves at constant velocity. For the jump, the height follows a ballistic arc in
flight (take-off and touch-down ``jump_lift`` above the stance height) and a constant-force
(parabolic) dip in stance joining landing to take-off. Roll, pitch and yaw follow the tilt and
heading of the footholds. Knots that contain a touch-down get ``touchdown_weight``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import gait as gait_lib
from mjxplan import estimator as estimator_lib
from mjxplan import geometry
from mjxplan import measurement
from mjxplan import mpc
from mjxplan import observer as observer_lib
from mjxplan import robot as robot_lib
from mjxplan import wbc
from mjxplan.gait import Gait
from mjxplan.robot import RobotState


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static controller settings (hashable).

    Attributes:
      gait: the gait.
      mpc: MPC solver settings (its ``dt`` is the knot length).
      physics_dt: simulator step (s).
      replan_steps: physics steps between MPC solves; must divide the gait period.
      jump_lift: flight-phase reference raised by this much above the stance height (m).
      touchdown_weight: state-cost multiplier on knots that contain a touch-down.
      record_lag: achieved contacts are read this long after the scheduled touch-down (s).
      flight_retraction: in a flight gait, how far the feet are pulled towards the base at
        mid-flight (m). The base's own rise gives ground clearance; retracting the legs
        swaps angular momentum with the trunk and pitches it.
      flight_leg_floor: in flight, the swing never ends a foot closer than this below the
        base (m); 0: no floor. See ``flight_swing``.
      flight_follow_tilt: in flight, the feet's heights turn with the trunk's deviation from
        its reference orientation. See ``flight_swing``.
      observer: the online estimate of unmodelled joint losses (``observer``).
      estimator: the base-state filter between measurement and control (``estimator``).
    """

    gait: Gait
    mpc: mpc.MPCConfig
    physics_dt: float = 0.002
    replan_steps: int = 10
    jump_lift: float = 0.03
    touchdown_weight: float = 3.0
    record_lag: float = 0.03
    flight_retraction: float = 0.0
    flight_leg_floor: float = 0.22
    flight_follow_tilt: bool = True
    observer: observer_lib.ObserverConfig = observer_lib.ObserverConfig()
    estimator: estimator_lib.EstimatorConfig = estimator_lib.EstimatorConfig()

    def __post_init__(self):
        period_steps = self.gait.period / self.physics_dt
        if abs(period_steps - round(period_steps)) > 1e-6:
            raise ValueError("the gait period must be a whole number of physics steps")
        if round(period_steps) % self.replan_steps:
            raise ValueError(f"replan_steps={self.replan_steps} must divide the "
                             f"{round(period_steps)} physics steps of a {self.gait.name} period")

    @property
    def period_steps(self) -> int:
        return int(round(self.gait.period / self.physics_dt))

    @property
    def replans_per_cycle(self) -> int:
        return self.period_steps // self.replan_steps


def default_config(gait: str | Gait, **overrides) -> ControllerConfig:
    """The tuned settings for ``gait`` ("jump" or "trot"); keyword overrides replace fields."""
    g = gait_lib.get(gait) if isinstance(gait, str) else gait
    # Measured (benchmarks/controller.py, 64 random plans each): jump with 3, 5 or 10 ADMM
    # iterations gives the same success and error (warm start), but re-planning every 50 ms
    # instead of 20 ms fails 90 % of jump transitions; trot re-planning every 50 ms keeps
    # 100 % and 0.45 cm.
    if g.has_flight:
        base = dict(mpc=mpc.MPCConfig(horizon=25, dt=0.02, iterations=5), replan_steps=10)
    else:
        base = dict(mpc=mpc.MPCConfig(horizon=20, dt=0.03, iterations=5), replan_steps=25)
    base.update(overrides)
    return ControllerConfig(gait=g, **base)


@struct.dataclass
class ControllerParams:
    """Numeric controller parameters (a pytree: batch it to vary them across robots).

    Attributes:
      mpc: MPC model and cost.
      gains: torque-layer gains.
      kin: analytic leg geometry.
      torque_limit: [4, 3] motor limits.
      foot_radius: foot sphere radius (m): foot centre = contact point + radius * z.
      com_height: nominal COM height above the footholds (m).
    """

    mpc: mpc.MPCParams
    gains: wbc.WBCGains
    kin: robot_lib.LegKinematics
    torque_limit: jax.Array
    foot_radius: jax.Array
    com_height: jax.Array


def default_params(robot: robot_lib.Robot, mass_scale: float = 1.0,
                   inertia_scale: float = 1.0) -> ControllerParams:
    """Controller parameters for ``robot``; the scales perturb the MPC's model of it."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    inertia = _stance_inertia(robot)
    w_state = [100.0, 100.0, 30.0,  300.0, 300.0, 500.0,  2.0, 2.0, 2.0,  10.0, 10.0, 10.0]
    mpc_params = mpc.MPCParams(
        mass=f32(robot.mass * mass_scale),
        inertia=f32(inertia * inertia_scale),
        mu=f32(0.5),
        f_max=f32(250.0),
        w_state=f32(w_state),
        w_force=f32(1e-3),
    )
    gains = wbc.WBCGains(swing_kp=f32(2000.0), swing_kd=f32(40.0), stance_kd=f32(0.0))
    com_height = robot.nominal_height + robot.com_offset[2] - 0.005
    return ControllerParams(mpc=mpc_params, gains=gains, kin=robot.kin,
                            torque_limit=f32(robot.torque_limit),
                            foot_radius=f32(robot.foot_radius), com_height=f32(com_height))


def _stance_inertia(robot: robot_lib.Robot) -> np.ndarray:
    """The trunk's rotational inertia with four feet on the ground, at the standing pose."""
    import mujoco
    d = mujoco.MjData(robot.mj_model)
    d.qpos[:] = robot_lib.settle_qpos(robot)
    mujoco.mj_forward(robot.mj_model, d)
    rs = measurement.state_from_mujoco(robot, d)
    feet = wbc.feet_kinematics(robot.kin, rs, robot.foot_radius)
    return np.asarray(wbc.stance_inertia(feet, rs))


@struct.dataclass
class ControllerState:
    """The controller's memory between steps.

    Attributes:
      step: physics steps since the plan started.
      footholds: [T + 1, 4, 3] footholds in use (contact points, world); the target-adjustment
        hook may change ``footholds[c + 1]`` before cycle ``c``.
      liftoff: [4, 3] contact point where each foot left (or stands on) its last foothold.
      liftoff_base: [4, 3] base position at that instant.
      liftoff_basevel: [4, 3] base velocity at that instant.
      forces: [N, 4, 3] the latest MPC solution (its knot 0 is applied).
      info: diagnostics of the latest solve.
      num_transitions: [] int, the transitions of the plan that are executed (<= T); the
        settle phase starts after them and later footholds are ignored.
      observer: the joint-loss estimator's state.
      estimate: the base-state filter's estimate after the latest measurement.
    """

    step: jax.Array
    footholds: jax.Array
    liftoff: jax.Array
    liftoff_base: jax.Array
    liftoff_basevel: jax.Array
    forces: jax.Array
    info: mpc.SolveInfo
    num_transitions: jax.Array
    observer: observer_lib.LossObserver
    estimate: estimator_lib.BaseEstimate


def contact_points(params: ControllerParams, rs: RobotState) -> jax.Array:
    """[4, 3] the feet's ground contact points (foot centres minus the radius in z)."""
    return wbc.feet_kinematics(params.kin, rs, params.foot_radius).contact_pos


def init(config: ControllerConfig, params: ControllerParams, rs: RobotState,
         plan: jax.Array, num_transitions: int | jax.Array | None = None) -> ControllerState:
    """A controller state at the start of ``plan`` [T, 4, 3] with the robot in state ``rs``;
    only its first ``num_transitions`` (default T, may be traced) are executed."""
    feet = contact_points(params, rs)
    footholds = jnp.concatenate([feet[None], jnp.asarray(plan, feet.dtype)], axis=0)
    n = config.mpc.horizon
    contact = jnp.ones((n, 4))
    zero_info = mpc.SolveInfo(cost=jnp.zeros(()), initial_cost=jnp.zeros(()),
                              residual=jnp.zeros(()), cone_violation=jnp.zeros(()))
    return ControllerState(step=jnp.zeros((), jnp.int32), footholds=footholds, liftoff=feet,
                           liftoff_base=jnp.broadcast_to(rs.pos, (4, 3)),
                           liftoff_basevel=jnp.broadcast_to(rs.linvel, (4, 3)),
                           forces=mpc.gravity_sharing_forces(contact, params.mpc.mass),
                           info=zero_info, num_transitions=jnp.asarray(
                               plan.shape[0] if num_transitions is None else num_transitions,
                               jnp.int32),
                           observer=observer_lib.init(rs), estimate=estimator_lib.init(rs))


def _pose_of(footholds: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Centroid [..., 3] and (roll, pitch, yaw) [..., 3] of foothold sets [..., 4, 3]."""
    centroid = footholds.mean(axis=-2)
    front = 0.5 * (footholds[..., 0, :] + footholds[..., 1, :])
    rear = 0.5 * (footholds[..., 2, :] + footholds[..., 3, :])
    left = 0.5 * (footholds[..., 0, :] + footholds[..., 2, :])
    right = 0.5 * (footholds[..., 1, :] + footholds[..., 3, :])
    fwd = front - rear
    side = left - right
    yaw = jnp.arctan2(fwd[..., 1], fwd[..., 0])
    pitch = -jnp.arctan2(fwd[..., 2], jnp.linalg.norm(fwd[..., :2], axis=-1))
    roll = jnp.arctan2(side[..., 2], jnp.linalg.norm(side[..., :2], axis=-1))
    return centroid, jnp.stack([roll, pitch, yaw], axis=-1)


def reference(config: ControllerConfig, params: ControllerParams, footholds: jax.Array,
              t: jax.Array, yaw_now: jax.Array,
              num_transitions: int | jax.Array | None = None) -> jax.Array:
    """Reference states [K, 12] at times ``t`` [K] (s since the plan started).

    Args:
      footholds: [T + 1, 4, 3].
      t: [K] times.
      yaw_now: measured yaw; the reference yaw is unwrapped next to it.
      num_transitions: executed transitions (default T).
    """
    g = config.gait
    n_tr = footholds.shape[0] - 1 if num_transitions is None else num_transitions
    centroid, angles = _pose_of(footholds)                               # [T + 1, 3] each
    anchors = centroid.at[:, 2].add(params.com_height)
    # Constant-velocity interpolation between anchors at n * period + support_anchor.
    u = (t - g.support_anchor) / g.period
    n0 = jnp.clip(jnp.floor(u), 0, n_tr).astype(jnp.int32)
    n1 = jnp.minimum(n0 + 1, n_tr)
    s = jnp.clip(u - n0, 0.0, 1.0)[:, None]
    moving = ((u >= 0) & (u < n_tr))[:, None]
    pos = anchors[n0] + s * (anchors[n1] - anchors[n0])
    vel = jnp.where(moving, (anchors[n1] - anchors[n0]) / g.period, 0.0)
    d_ang = geometry.wrap_angle(angles[n1] - angles[n0])
    ang = angles[n0] + s * d_ang
    ang_rate = jnp.where(moving, d_ang / g.period, 0.0)
    if g.has_flight:
        z, vz = _jump_height(config, anchors[:, 2], t, n_tr)
        pos = pos.at[:, 2].set(z)
        vel = vel.at[:, 2].set(vz)
    ang = ang.at[:, 2].set(yaw_now + geometry.wrap_angle(ang[:, 2] - yaw_now))
    omega = jnp.zeros_like(ang).at[:, 2].set(ang_rate[:, 2])
    return jnp.concatenate([ang, pos, omega, vel], axis=-1)


def _jump_height(config: ControllerConfig, stance_z: jax.Array, t: jax.Array,
                 n_tr: int | jax.Array) -> tuple[jax.Array, jax.Array]:
    """COM height and vertical velocity [K] of the jump reference.

    Cycle ``c`` starts on the ground at ``stance_z[c]`` (+ lift, landing velocity) and pushes
    off at ``liftoff`` with the velocity of the ballistic arc that lands on
    ``stance_z[c + 1] + lift`` one period later. Before cycle 0 the robot is at rest; in the
    settle phase (after ``n_tr`` transitions) it comes to rest at ``stance_z[n_tr]``.
    """
    g = config.gait
    t_st = float(g.liftoff[0]) * g.period                                # stance duration
    t_fl = g.period - t_st                                               # flight duration
    lift = config.jump_lift
    c = jnp.clip(jnp.floor(t / g.period), 0, n_tr).astype(jnp.int32)
    tau = jnp.clip(t - c * g.period, 0.0, None)
    z_to = stance_z[c] + lift
    z_td = stance_z[jnp.minimum(c + 1, n_tr)] + lift
    vz_to = (z_td - z_to) / t_fl + 0.5 * mpc.GRAVITY * t_fl
    # Landing into cycle c (from cycle c - 1's arc); at rest before cycle 0.
    c_prev = jnp.maximum(c - 1, 0)
    z_land = jnp.where(c > 0, stance_z[c] + lift, stance_z[0])
    vz_land_prev = ((stance_z[c] - stance_z[c_prev]) / t_fl + 0.5 * mpc.GRAVITY * t_fl
                    - mpc.GRAVITY * t_fl)
    vz_land = jnp.where(c > 0, vz_land_prev, 0.0)
    # Settle phase (c == T): land, then come to rest at stance height.
    settling = c >= n_tr
    z_end = jnp.where(settling, stance_z[n_tr], z_to)
    v_end = jnp.where(settling, 0.0, vz_to)
    # Stance: cubic Hermite from (z_land, vz_land) to (z_end, v_end) over t_st.
    s = jnp.clip(tau / t_st, 0.0, 1.0)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    z_st = h00 * z_land + h10 * t_st * vz_land + h01 * z_end + h11 * t_st * v_end
    dh00, dh10 = (6 * s**2 - 6 * s) / t_st, 3 * s**2 - 4 * s + 1
    dh01, dh11 = (-6 * s**2 + 6 * s) / t_st, 3 * s**2 - 2 * s
    vz_st = dh00 * z_land + dh10 * vz_land + dh01 * z_end + dh11 * v_end
    # Flight: ballistic.
    tf = jnp.clip(tau - t_st, 0.0, t_fl)
    z_fl = z_to + vz_to * tf - 0.5 * mpc.GRAVITY * tf**2
    vz_fl = vz_to - mpc.GRAVITY * tf
    in_stance = (tau < t_st) | settling
    z = jnp.where(in_stance, z_st, z_fl)
    vz = jnp.where(in_stance, vz_st, vz_fl)
    before = t < 0
    return jnp.where(before, stance_z[0], z), jnp.where(before, 0.0, vz)


def _touchdown_weight(config: ControllerConfig, t: jax.Array, n_tr: int | jax.Array) -> jax.Array:
    """[K] state-cost multipliers: ``touchdown_weight`` on the first knot at or after a
    scheduled touch-down (knot times ``t`` [K])."""
    g = config.gait
    dt = config.mpc.dt
    td = jnp.asarray(np.unique(g.touchdown) * g.period)                  # touch-downs in a cycle
    c = jnp.floor(t / g.period)[:, None]
    hit = jnp.zeros(t.shape, bool)
    for cycle in (c, c - 1):                                             # this and last cycle's
        td_time = cycle * g.period + td[None, :]
        rel = t[:, None] - td_time
        valid = (cycle >= 0) & (cycle < n_tr)
        hit = hit | jnp.any((rel >= 0.0) & (rel < dt) & valid, axis=-1)
    return jnp.where(hit, config.touchdown_weight, 1.0)


def mpc_problem(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
                rs: RobotState) -> mpc.MPCProblem:
    """The MPC data at the controller's current time."""
    g = config.gait
    n_tr = cs.num_transitions
    n, dt = config.mpc.horizon, config.mpc.dt
    t_now = cs.step * config.physics_dt
    t_knots = t_now + dt * jnp.arange(n + 1)
    euler = geometry.quat_to_euler(rs.quat)
    com_vel = rs.linvel + jnp.cross(rs.angvel, rs.com - rs.pos)
    x0 = jnp.concatenate([euler, rs.com, rs.angvel, com_vel])
    contact = gait_lib.stance_fraction_in(g, t_knots[:-1], dt, n_tr)     # [N, 4]
    # Lever arms: the measured foot while it stays on its current foothold, else the plan.
    now = gait_lib.foot_phase(g, t_now, n_tr)
    later = gait_lib.foot_phase(g, t_knots[:-1] + 0.5 * dt, n_tr)      # [N, 4]
    planned = cs.footholds[later.foothold, jnp.arange(4)]                # [N, 4, 3]
    measured = contact_points(params, rs)
    same = now.in_stance[None, :] & (later.foothold == now.foothold[None, :])
    feet = jnp.where(same[..., None], measured[None], planned)
    x_ref = reference(config, params, cs.footholds, t_knots, euler[2], n_tr)
    weight = _touchdown_weight(config, t_knots[1:], n_tr)
    # What the forces missed while feet pushed, expected again on the knots in contact. Not
    # estimated: a constant zero (XLA then compiles the solve as before the offset existed,
    # which the ideal plant's stored run checks to 1e-4 m).
    est = config.estimator
    if est.enabled and (est.angular_drift > 0 or est.disturbance_drift > 0):
        offset = contact.max(axis=-1)[:, None] * jnp.concatenate(
            [cs.estimate.angular_disturbance, cs.estimate.disturbance])
    else:
        offset = jnp.zeros((n, 6))
    return mpc.MPCProblem(x0=x0, contact=contact, feet=feet, x_ref=x_ref, knot_weight=weight,
                          accel_offset=offset)


def replan(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
           rs: RobotState) -> ControllerState:
    """Re-solves the MPC, warm-started from the previous solution shifted by one knot."""
    problem = mpc_problem(config, params, cs, rs)
    warm = jnp.concatenate([cs.forces[1:], cs.forces[-1:]], axis=0)
    forces, _, info = mpc.solve(problem, params.mpc, config.mpc, warm)
    return cs.replace(forces=forces, info=info)


def torques(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
            rs: RobotState) -> tuple[ControllerState, jax.Array]:
    """Leg torques [4, 3] for this physics step; advances the controller clock by one step."""
    g = config.gait
    n_tr = cs.num_transitions
    t = cs.step * config.physics_dt
    phase = gait_lib.foot_phase(g, t, n_tr)
    feet = wbc.feet_kinematics(params.kin, rs, params.foot_radius)
    contact_pts = feet.contact_pos
    liftoff = jnp.where(phase.in_stance[:, None], contact_pts, cs.liftoff)
    liftoff_base = jnp.where(phase.in_stance[:, None], rs.pos, cs.liftoff_base)
    liftoff_basevel = jnp.where(phase.in_stance[:, None], rs.linvel, cs.liftoff_basevel)
    up = jnp.array([0.0, 0.0, 1.0]) * params.foot_radius
    target = cs.footholds[phase.foothold, jnp.arange(4)] + up
    if g.has_flight:
        swing_pos, swing_vel = flight_swing(config, params, cs, rs, phase, target,
                                            liftoff + up - liftoff_base, liftoff_basevel)
    else:
        swing_pos, swing_vel = gait_lib.swing_trajectory(liftoff + up, target,
                                                         phase.swing_progress,
                                                         g.swing_duration, g.step_height)
    # Joint losses: learnt from the legs swinging free of the ground, compensated on all.
    free = ~phase.in_stance & ~rs.foot_contact
    obs = observer_lib.update(config.observer, cs.observer, rs, free, config.physics_dt)
    tau = wbc.leg_torques(feet, rs, phase.in_stance, cs.forces[0], swing_pos, swing_vel,
                          params.gains, params.torque_limit,
                          observer_lib.compensation(config.observer, obs, rs.dq))
    return cs.replace(step=cs.step + 1, liftoff=liftoff, liftoff_base=liftoff_base,
                      liftoff_basevel=liftoff_basevel,
                      observer=observer_lib.record_torque(obs, tau)), tau


#: Largest trunk deviation (rad) the flight swing aims the feet's heights for.
MAX_AIMED_TILT = 0.3


def flight_swing(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
                 rs: RobotState, phase: gait_lib.FootPhase, target: jax.Array,
                 start_rel: jax.Array, liftoff_basevel: jax.Array
                 ) -> tuple[jax.Array, jax.Array]:
    """Swing-foot position and velocity targets [4, 3] (world) of a flight gait.

    The feet move relative to the (ballistic) base, from where they left it (``start_rel``
    [4, 3], foot centre minus base at lift-off, with the base velocity ``liftoff_basevel``
    then) to where the target (``target`` [4, 3], foot centres) will be relative to the base at
    touch-down: the legs barely move, so they exchange little angular momentum with the trunk.
    Two guards, measured on the CPU (128 random 10-transition jump plans, transition success,
    nominal / randomized plants: 97.0 / 93.3 % without either):

    - Leg floor (``flight_leg_floor``): the end point is at least that far below the base. A
      push-off that missed force (the first of a plan on a lossy plant, before the joint-loss
      estimator has seen a swing) falls short of its arc; aiming the feet at the ground at the
      scheduled time then draws them up as the trunk falls, and it lands in a crouch with the
      base 0.13-0.15 m high and the hips on the ground. With the floor it lands a little early
      on extended legs (99.2 / 93.0 % with the floor alone).
    - Tilt (``flight_follow_tilt``): the feet's heights relative to the base turn with the
      trunk's deviation from its reference orientation. Held in world axes instead, a rolled
      trunk extends the legs on one side and retracts them on the other, and the reaction
      rolls it further: on a failing plan the roll grew ~1.5x every 20 ms of flight, to the
      0.5 rad fall. The swing's end point is aimed back by the present deviation (at most
      ``MAX_AIMED_TILT``), so that a foot that reaches it under a trunk still that far off
      meets the ground at the planned height and time. Horizontal positions stay in world
      axes, where the targets are. Measured (same plans): 100 / 97.6 % with both guards,
      contact error 0.45 / 0.41 cm mean; heights turned without the aim 100 / 100 % but
      1.0 cm (feet early on one side, late on the other); horizontal positions turned too
      1.9 cm; aiming for the deviation extrapolated to touch-down 100 / 97.1 %.
    """
    g = config.gait
    z = jnp.array([0.0, 0.0, 1.0])
    t_left = (1.0 - phase.swing_progress) * g.swing_duration                  # [4]
    base_td = rs.pos + rs.linvel * t_left[:, None] - 0.5 * mpc.GRAVITY * t_left[:, None] ** 2 * z
    end_rel = target - base_td
    if config.flight_follow_tilt:
        t = cs.step * config.physics_dt
        ref = reference(config, params, cs.footholds, t[None],
                        geometry.quat_to_euler(rs.quat)[2], cs.num_transitions)[0]
        q_ref = geometry.euler_to_quat(ref[:3])
        tilt = geometry.quat_to_rotvec(geometry.quat_mul(rs.quat, geometry.quat_conj(q_ref)))
        tilt_rate = rs.angvel - ref[6:9]                                      # world axes
        aimed = tilt * jnp.minimum(1.0, MAX_AIMED_TILT / jnp.maximum(jnp.linalg.norm(tilt), 1e-9))
        end_rel = end_rel.at[:, 2].add(-jnp.cross(aimed, end_rel)[:, 2])
    if config.flight_leg_floor > 0:
        end_rel = end_rel.at[:, 2].set(jnp.minimum(end_rel[:, 2], -config.flight_leg_floor))
    rel_pos, rel_vel = gait_lib.swing_trajectory(start_rel, end_rel, phase.swing_progress,
                                                 g.swing_duration, config.flight_retraction,
                                                 -liftoff_basevel)
    if config.flight_follow_tilt:
        turn = geometry.quat_to_mat(geometry.rotvec_to_quat(tilt))
        turned = rel_pos @ turn.T
        turned_vel = rel_vel @ turn.T + jnp.cross(tilt_rate, turned)
        rel_pos = rel_pos.at[:, 2].set(turned[:, 2])
        rel_vel = rel_vel.at[:, 2].set(turned_vel[:, 2])
    return rs.pos + rel_pos, rs.linvel + rel_vel


def estimate(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
             rs: RobotState) -> tuple[ControllerState, RobotState]:
    """Filters the measurement ``rs`` taken after the physics step ``torques`` just commanded
    (``estimator``): predicts the base over that step from the MPC forces on the legs that
    stood and touch, corrects with ``rs``. Returns the controller state with the new estimate
    and the view the controller acts on (``rs`` with the estimated base). Call it once per
    measurement, between ``torques`` and the next ``replan`` / ``torques``; ``init`` takes the
    first measurement as it is."""
    phase = gait_lib.foot_phase(config.gait, (cs.step - 1) * config.physics_dt,
                                cs.num_transitions)
    pushing = phase.in_stance & rs.foot_contact
    lin_acc, ang_acc = estimator_lib.expected_acceleration(
        rs, cs.forces[0], pushing, contact_points(params, rs), params.mpc.mass,
        params.mpc.inertia)
    est, view = estimator_lib.update(config.estimator, cs.estimate, rs, lin_acc, ang_acc,
                                     config.physics_dt, pushing.any())
    return cs.replace(estimate=est), view


def step(config: ControllerConfig, params: ControllerParams, cs: ControllerState,
         rs: RobotState) -> tuple[ControllerState, jax.Array]:
    """One physics step of control on the measurement ``rs``: filter it (not the first, which
    ``init`` took), re-plan when due, then torques [4, 3]."""
    cs, rs = jax.lax.cond(cs.step > 0, lambda c: estimate(config, params, c, rs),
                          lambda c: (c, rs), cs)
    due = cs.step % config.replan_steps == 0
    cs = jax.lax.cond(due, lambda c: replan(config, params, c, rs), lambda c: c, cs)
    return torques(config, params, cs, rs)
