"""The MuJoCo C driver: the step-at-a-time controller, the same plant and the same records and
success tests as ``rollout.rollout``, with MuJoCo's C engine (float64) as the physics.

For checks against MJX and single runs (a Python loop: slow). ``plant_model`` realises a
``plant.Plant`` in a copy of the C model (the fields ``plant.scene_model`` writes in MJX, copied
from it, so the two cannot drift apart); actuation delay, motor envelope and sensing noise are
the same functions as in MJX.

Stepping stones: ``terrain_mj_model`` compiles a C model of one terrain from an ``MjSpec`` (the
scene file, the collision settings of ``robot.mj_model``, the stones where
``terrain.world_model`` puts them in MJX, the floor at the terrain's ground), then writes the
plant in as on flat ground. Writing the stones' ``geom_pos`` / ``geom_size`` into a copy of the
compiled model instead does not work in C (tried, issue 19): world geoms sit in a bounding-volume
tree and get ``geom_sameframe`` at compile time, so the robot standing on moved stones touches
none of them and the floor still acts at z = 0. ``rollout_mujoco(..., terrain=...)`` runs on
that model, with the settle records ``verify.plan_outcome`` reads; ``verify_mujoco`` is
``verify.verify_one`` in C (the start hold, the rollout, ``verify.plan_outcome``).

Shape legend: ``T`` transitions, ``4`` legs, ``3`` xyz / joints of a leg.
"""

from __future__ import annotations

import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxplan import controller as ctrl
from mjxplan import gait as gait_lib
from mjxplan import measurement
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import rollout as rollout_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.robot import Robot, mjx, settle_qpos
from mjxplan.rollout import RolloutConfig, Transitions, sanitize, transition_outcome
from mjxplan.terrain import Terrain

#: The model fields a plant writes (``plant.scene_model``).
PLANT_FIELDS = ("dof_damping", "dof_frictionloss", "body_mass", "body_inertia", "body_ipos",
                "geom_friction")
#: The per-geom contact settings ``terrain_mj_model`` takes from ``robot.mj_model``.
CONTACT_FIELDS = ("contype", "conaffinity", "condim", "priority", "friction", "solref", "solimp",
                  "solmix", "margin", "gap")


def _write_plant(robot: Robot, plant: plant_lib.Plant, m: mujoco.MjModel,
                 mx: mjx.Model) -> mujoco.MjModel:
    """``m`` with ``PLANT_FIELDS`` taken from ``plant.scene_model`` of the MJX scene ``mx``
    (which has ``m``'s geoms; built on ``plant.base_model``). In place; returns ``m``."""
    mx = plant_lib.scene_model(robot, plant, mx)
    for name in PLANT_FIELDS:
        getattr(m, name)[:] = np.asarray(getattr(mx, name), np.float64)
    return m


def plant_model(robot: Robot, plant: plant_lib.Plant) -> mujoco.MjModel:
    """A copy of ``robot.mj_model`` with ``plant``'s fields (the model itself for an exact
    plant)."""
    if plant.exact:
        return robot.mj_model
    return _write_plant(robot, plant, copy.deepcopy(robot.mj_model), robot.plant_mjx_model)


def terrain_mj_model(robot: Robot, terrain: Terrain,
                     plant: plant_lib.Plant | None = None) -> mujoco.MjModel:
    """A MuJoCo C model of ``terrain`` with ``plant`` (default ``plant.ideal``), compiled anew.

    The same scene as the MJX stone world ``terrain.world_model(robot, terrain,
    plant.base_model(robot, plant))`` with ``plant.scene_model``: built from the scene file with
    ``MjSpec``; every named geom gets ``robot.mj_model``'s contact settings (``CONTACT_FIELDS``:
    the stone contype bit of feet and shanks included); the stones are added as world boxes with
    the positions and sizes ``terrain.world_model`` gives them (absent ones parked far below the
    ground, as there) and the contact settings of ``robot.mj_model``'s stones; the floor is
    moved to the terrain's ground. Then the plant's fields are written in as for flat ground.
    Geom ids are those of ``robot.mj_model`` (``robot.ids`` holds for it); a scene that
    differs from it in geoms or contact filters raises ``ValueError``.

    Args:
      robot: loaded with the terrain's stone count (``robot.load(num_stones=S)``).
      terrain: one terrain (no batch axis).
    """
    m0 = robot.mj_model
    stones = robot.ids.stone_geoms
    if np.ndim(terrain.sides) != 1:
        raise ValueError(f"terrain_mj_model takes one terrain, got a batch of shape "
                         f"{np.shape(terrain.sides)[:-1]}")
    if len(stones) != terrain.num_stones:
        raise ValueError(f"the robot's scene has {len(stones)} stones, the terrain "
                         f"{terrain.num_stones}; load it with robot.load(num_stones="
                         f"{terrain.num_stones})")
    plant = plant_lib.ideal(robot) if plant is None else plant
    world = terrain_lib.world_model(robot, terrain, plant_lib.base_model(robot, plant))
    pos, size = np.asarray(world.geom_pos, np.float64), np.asarray(world.geom_size, np.float64)
    G = mujoco.mjtObj.mjOBJ_GEOM
    spec = mujoco.MjSpec.from_file(str(robot_lib.assets_dir() / "go2" / "scene_flat.xml"))

    def settings(g, gid):
        for f in CONTACT_FIELDS:
            value = getattr(m0, f"geom_{f}")[gid]
            setattr(g, f, value.tolist() if np.ndim(value) else value.item())

    for g in spec.geoms:
        gid = mujoco.mj_name2id(m0, G, g.name) if g.name else -1
        if gid >= 0:
            settings(g, gid)
        if gid == robot.ids.floor_geom >= 0:
            g.pos = [g.pos[0], g.pos[1], pos[gid, 2]]
    for gid in stones:
        g = spec.worldbody.add_geom()
        g.name = mujoco.mj_id2name(m0, G, int(gid))
        g.type = mujoco.mjtGeom(int(m0.geom_type[gid]))
        g.pos, g.size, g.rgba = pos[gid], size[gid], m0.geom_rgba[gid]
        settings(g, gid)
    for i in range(m0.nnumeric):
        name = mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_NUMERIC, i)
        if spec.numeric(name) is None:
            adr, n = m0.numeric_adr[i], m0.numeric_size[i]
            spec.add_numeric(name=name, data=m0.numeric_data[adr:adr + n].tolist())
    m = spec.compile()
    names = lambda mm: [mujoco.mj_id2name(mm, G, i) for i in range(mm.ngeom)]  # noqa: E731
    same = (m.ngeom == m0.ngeom and names(m) == names(m0)
            and all(np.array_equal(getattr(m, f"geom_{f}"), getattr(m0, f"geom_{f}"))
                    for f in ("bodyid", "type", "contype", "conaffinity")))
    if not same:
        raise ValueError("terrain_mj_model: the scene built from the scene file differs from "
                         "robot.mj_model in its geoms or contact filters")
    return m if plant.exact else _write_plant(robot, plant, m, world)


class Driver:
    """The JAX side of ``rollout_mujoco`` for one robot and rollout config, jitted: build one
    and pass it to every ``rollout_mujoco`` / ``verify_mujoco`` call of that config to compile
    once (controller parameters and plants are arguments, not compiled in).

    ``control`` is one physics step of the controller (re-planning when due, as
    ``rollout.rollout`` does at the start of each re-plan interval) and the plant's motors, with
    what the records and the fall test (``rollout.is_fallen``) read of the true state;
    ``estimate`` the controller's filter of each new measurement; ``view``
    the controller's view of a measurement; ``sense`` the plant's noise; ``contact_points`` the
    feet's contact points.
    """

    def __init__(self, robot: Robot, config: RolloutConfig):
        self.robot, self.config = robot, config
        cc = config.controller
        legs = np.arange(4)

        def replan(params, cs, rs):
            cs = ctrl.replan(cc, params, cs, rs)
            return cs.replace(forces=jnp.nan_to_num(cs.forces))

        def control(params, plant, cs, rs, qpos, qvel, terms, buffer, n_tr):
            true = measurement.robot_state(robot, qpos, qvel, rs.foot_contact,
                                           terms)             # records and judging only
            phase = gait_lib.foot_phase(cc.gait, cs.step * cc.physics_dt, n_tr)
            pts = ctrl.contact_points(params, true)
            stand_z = cs.footholds[phase.foothold, legs, 2].mean()
            fallen = rollout_lib.is_fallen(config, true.pos, true.quat, stand_z)
            k = cs.step
            cs = jax.lax.cond(k % cc.replan_steps == 0, lambda c: replan(params, c, rs),
                              lambda c: c, cs)
            cs, tau = ctrl.torques(cc, params, cs, rs)
            applied, buffer = plant_lib.actuate(plant, jnp.nan_to_num(tau), true.dq, buffer)
            return cs, buffer, (k, phase.foothold, phase.in_stance, pts, fallen, applied)

        self.control = jax.jit(control)
        self.estimate = jax.jit(functools.partial(ctrl.estimate, cc))
        self.view = jax.jit(functools.partial(measurement.robot_state, robot))
        self.sense = jax.jit(lambda plant, k, q, v: plant_lib.sense(plant, k, q, v, robot))
        self.contact_points = jax.jit(ctrl.contact_points)


def rollout_mujoco(robot: Robot, config: RolloutConfig, params: ctrl.ControllerParams,
                   plan: np.ndarray, qpos: np.ndarray | None = None,
                   qvel: np.ndarray | None = None, plant: plant_lib.Plant | None = None,
                   key: jax.Array | None = None, terrain: Terrain | None = None,
                   model: mujoco.MjModel | None = None,
                   driver: Driver | None = None) -> Transitions:
    """``rollout.rollout`` in MuJoCo C, on flat ground or on a terrain.

    Args:
      plan: [T, 4, 3] targets (world contact points).
      qpos, qvel: initial state (default: at rest, standing on flat ground (``settle_qpos``)
        or on the terrain's start stones (``terrain.start_qpos``, no hold: ``verify_mujoco``
        holds first, as ``verify``)).
      plant: the simulated robot (default ``plant.ideal``); key: its sensing noise.
      terrain: simulate on this terrain (``terrain_mj_model``; the robot loaded with its
        stone count) instead of flat ground.
      model: the C scene with the plant already in (``plant_model`` or ``terrain_mj_model``
        of the same ``plant`` and ``terrain``), to reuse one; default: built here.
      driver: ``Driver(robot, config)`` to reuse its compilation; default: a new one.

    Returns:
      ``Transitions`` with arrays ``[T, ...]``.
    """
    if config.reset_on_failure:
        raise ValueError("rollout_mujoco does not support reset_on_failure")
    if driver is None:
        driver = Driver(robot, config)
    elif driver.robot is not robot or driver.config != config:
        raise ValueError("rollout_mujoco: the driver was built for another robot or config")
    plant = plant_lib.ideal(robot) if plant is None else plant
    key = jax.random.key(0) if key is None else key
    cc = config.controller
    if model is not None:
        m = model
    else:
        m = plant_model(robot, plant) if terrain is None else terrain_mj_model(robot, terrain,
                                                                               plant)
    d = mujoco.MjData(m)
    scratch = mujoco.MjData(robot.mj_model)
    if qpos is None:
        qpos = settle_qpos(robot) if terrain is None else terrain_lib.start_qpos(robot,
                                                                                 terrain)[0]
    d.qpos[:] = qpos
    if qvel is not None:
        d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731

    def measure(k, terms):
        """(the controller's view of ``d``, the model terms of this measurement)."""
        contact = measurement.foot_contact_mujoco(robot, d)
        if plant.exact:
            held = measurement.data_terms_mujoco(robot, d)
            return driver.view(f32(d.qpos), f32(d.qvel), contact, held), held
        q, v = (np.asarray(x, np.float64) for x in driver.sense(plant, k, f32(d.qpos),
                                                                f32(d.qvel)))
        new = measurement.model_terms_mujoco(robot, q, v, scratch)
        view = new if terms is None else measurement.lagged(terms, new)
        return driver.view(f32(q), f32(v), contact, view), new

    plan = np.asarray(plan, np.float32)
    n_tr = plan.shape[0]
    n_act = jnp.asarray(n_tr, jnp.int32)
    bad_plan = ~np.all(np.isfinite(plan), axis=(-1, -2))
    targets = np.asarray(sanitize(jnp.asarray(plan)))
    key0, key = jax.random.split(key)
    rs, terms = measure(key0, None)
    cs = ctrl.init(cc, params, rs, jnp.asarray(targets))
    feet0 = np.asarray(driver.contact_points(params, rs))
    achieved = np.broadcast_to(feet0, (n_tr + 1, 4, 3)).copy()
    lifted = achieved.copy()
    td_steps = np.round(cc.gait.touchdown * cc.period_steps).astype(int)
    lag = int(round(cc.record_lag / cc.physics_dt))
    n_cycles = n_tr + config.settle_cycles
    flags = np.zeros((3, n_cycles), bool)                              # collision, fall, nan
    peak = np.zeros((n_cycles, 4, 3))
    states, feet_before, end_feet = [], [], []
    body = set(robot.ids.body_collision_geoms.tolist())
    limit = robot.torque_limit
    buffer = jnp.zeros((plant_lib.MAX_DELAY_STEPS + 1, 4, 3), jnp.float32)
    for c in range(n_cycles):
        states.append(rs)
        feet_before.append(np.asarray(driver.contact_points(params, rs)))
        for _ in range(cc.period_steps):
            cs, buffer, out = driver.control(params, plant, cs, rs, f32(d.qpos), f32(d.qvel),
                                             terms, buffer, n_act)
            k, n, stance, pts, fallen, applied = jax.device_get(out)
            k = int(k)
            record = stance & (n >= 1) & (k == (n - 1) * cc.period_steps + td_steps + lag)
            achieved[n[record], np.where(record)[0]] = pts[record]
            lifted[n[stance], np.where(stance)[0]] = pts[stance]
            flags[1, c] |= bool(fallen)
            peak[c] = np.maximum(peak[c], np.abs(applied) / limit)
            d.ctrl[:] = robot.ctrl_from_leg_torques(applied)
            mujoco.mj_step(m, d)
            if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                flags[2, c:] = True
                break
            flags[0, c] |= any(con.dist < 0 and (con.geom1 in body or con.geom2 in body)
                               for con in d.contact[:d.ncon])
            rs, terms = measure(jax.random.fold_in(key, k), terms)
            cs, rs = driver.estimate(params, cs, rs)
        if flags[2, c]:
            break
        true = driver.view(f32(d.qpos), f32(d.qvel), rs.foot_contact, terms)
        end_feet.append(np.asarray(driver.contact_points(params, true)))   # judging only
    while len(states) < n_cycles:                                        # after a NaN
        states.append(states[-1])
        feet_before.append(feet_before[-1])
    while len(end_feet) < n_cycles:
        end_feet.append(end_feet[-1] if end_feet else feet0)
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
        settle_feet=sanitize(jnp.asarray(np.stack(end_feet[n_tr:]), jnp.float32)),
        settle_ok=jnp.asarray(~flags[:, n_tr:].any(axis=0)),
    )


# --------------------------------------------------------------------------------------------
# Plans on stepping stones: ``verify.verify_one`` in MuJoCo C.


def hold_mujoco(robot: Robot, m: mujoco.MjModel, d: mujoco.MjData, q_ref: np.ndarray,
                seconds: float) -> None:
    """``rollout.pd_hold`` in C: ``seconds`` of the joint PD hold (``robot.HOLD_KP``,
    ``HOLD_KD``) towards ``q_ref`` [4, 3], the torques straight to the actuators, as there.
    Steps ``d`` in place."""
    ids = robot.ids
    for _ in range(int(round(seconds / m.opt.timestep))):
        tau = robot_lib.joint_pd_torques(d.qpos[ids.joint_qpos], d.qvel[ids.joint_dof],
                                         q_ref, robot_lib.HOLD_KP, robot_lib.HOLD_KD,
                                         robot.torque_limit)
        d.ctrl[:] = robot.ctrl_from_leg_torques(np.asarray(tau, np.float64))
        mujoco.mj_step(m, d)


def verify_mujoco(robot: Robot, config: verify_lib.VerifyConfig,
                  params: ctrl.ControllerParams, terrain: Terrain, plan: np.ndarray,
                  plant: plant_lib.Plant | None = None, key: jax.Array | None = None,
                  driver: Driver | None = None) -> verify_lib.Verification:
    """``verify.verify_one`` in MuJoCo C: one plan [T, 4, 3] on one terrain, from the robot
    standing on the start stones after ``config.hold_seconds`` of joint-PD hold on the plant,
    judged by ``verify.plan_outcome`` (the same test as MJX's).

    Args:
      robot: loaded with the terrain's stone count.
      plant: the simulated robot (default ``plant.ideal``); key: its sensing noise (default
        ``jax.random.key(0)``).
      driver: ``Driver(robot, config.rollout)`` to reuse its compilation.
    """
    plant = plant_lib.ideal(robot) if plant is None else plant
    m = terrain_mj_model(robot, terrain, plant)
    qpos, q_hold = terrain_lib.start_qpos(robot, terrain)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, np.float64)
    mujoco.mj_forward(m, d)
    hold_mujoco(robot, m, d, np.asarray(q_hold, np.float64), config.hold_seconds)
    tr = rollout_mujoco(robot, config.rollout, params, plan, qpos=d.qpos.copy(),
                        qvel=d.qvel.copy(), plant=plant, key=key, terrain=terrain, model=m,
                        driver=driver)
    return verify_lib.plan_outcome(config, terrain, tr)
