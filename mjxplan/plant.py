"""The plant: the simulated Go2, which the controller does not know (DESIGN.md §3b).

The controller keeps its own model (``assets/go2``, ``robot.mjx_model``); the plant is what is
simulated. A ``Plant`` is a small pytree of per-world fields (joint damping and friction loss,
body masses, trunk payload and COM, foot friction, motor strength and speed envelope, actuation
delay, sensing noise), so one compiled rollout serves a batch of different plants: ``vmap`` over
a leading axis, as over terrains.

- ``ideal()``: today's robot: the controller's own model, exact and instant state, no motor
  speed limit (the regression reference).
- ``nominal()``: the paper's simulator: joint damping 2 and friction loss 0.2 N m that the
  controller does not model, a motor speed envelope, one physics step of actuation delay.
- ``sample(key, ranges)``: a randomized plant (``PlantRanges``: the documented ranges).
- ``batch(kind, key, n)``: ``n`` plants of one of ``KINDS`` by name (randomized: each its own
  sample), the form the CLIs and benchmarks take.

``scene_model`` writes a plant into an MJX model's per-world fields (flat ground, or a stone
world from ``terrain.world_model``); ``actuate`` applies the plant's motors (delay, strength,
speed envelope) to the controller's torques; ``sense`` adds the plant's sensing noise to the
state the controller reads. MJX allocates joint friction-loss constraints only where the model
has friction loss when it is put on the device, so plants run on ``robot.plant_mjx_model``
(placeholder friction loss, overwritten per world), except the ideal plant (``Plant.exact``),
which is ``robot.mjx_model`` itself: its runs are exactly the controller-model runs.

Shape legend: ``4`` legs, ``3`` joints of a leg, ``B`` the robot's bodies.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import geometry
from mjxplan.robot import Robot, mjx

#: No-load motor speeds (rad/s) of hip, thigh, calf (the URDF's velocity limits).
MAX_SPEED = (30.1, 30.1, 15.7)
#: The motor delivers its full torque below this fraction of its no-load speed and a linearly
#: falling one above it (to zero at the no-load speed). Our choice: Unitree publishes no
#: torque-speed curve for the Go2's motors; a DC motor's falls linearly from stall to no load,
#: and the drivers hold full current up to a speed of this order.
KNEE_FRACTION = 0.6
#: The smallest joint friction loss written into an MJX model (N m). MJX allocates a friction
#: constraint row per joint with friction loss when the model is put on the device; a row whose
#: friction loss is then set to exactly 0 does not act as "no friction" (measured: one step of
#: the nominal plant's joints moved differently from MuJoCo C, and a jump plan collapsed), while
#: 1e-6 N m gives MuJoCo C's step to the rounding.
FRICTIONLOSS_FLOOR = 1e-6
#: The longest actuation delay a plant may have (physics steps): the torque buffer's length.
MAX_DELAY_STEPS = 2


class PlantError(ValueError):
    """A plant range that cannot be used (the message is one line)."""


@struct.dataclass
class SensingNoise:
    """Standard deviations of the noise on what the controller measures (each [] or [B]).

    Attributes:
      joint_pos: joint angles (rad).
      joint_vel: joint velocities (rad/s).
      orientation: base orientation, a random rotation vector (rad).
      linvel: base linear velocity (m/s).
      angvel: base angular velocity (rad/s).
      position: base position (m).
    """

    joint_pos: jax.Array
    joint_vel: jax.Array
    orientation: jax.Array
    linvel: jax.Array
    angvel: jax.Array
    position: jax.Array

    @classmethod
    def zero(cls) -> "SensingNoise":
        z = jnp.zeros((), jnp.float32)
        return cls(z, z, z, z, z, z)


@struct.dataclass
class Plant:
    """One simulated robot (a pytree; leading ``[N]`` for a batch of plants).

    Attributes:
      damping: [4, 3] joint damping (N m s / rad).
      frictionloss: [4, 3] joint friction loss (N m).
      mass_scale: [B] factor on the mass and inertia of each robot body (``robot_bodies``).
      payload: [] extra mass on the trunk, at its centre of mass (kg).
      com_offset: [2] trunk centre-of-mass shift in x and y (m, trunk frame).
      friction: [] sliding friction of the feet on the ground and stones.
      torque_limit: [4, 3] motor torque limits (N m).
      max_speed: [4, 3] joint speed where the motor's torque reaches zero (rad/s; inf: none).
      knee_speed: [4, 3] joint speed up to which the full torque is available (rad/s).
      delay_steps: [] int32 physics steps between the controller's torque and the motor's.
      noise: ``SensingNoise``.
      exact: static; True only for ``ideal()``: the controller's own model measured exactly.
        Such a plant runs on ``robot.mjx_model`` as it is (its model fields and noise are not
        written; its motors still act) and its state reaches the controller as it is. Every
        other plant runs on ``robot.plant_mjx_model`` with its fields written in.
    """

    damping: jax.Array
    frictionloss: jax.Array
    mass_scale: jax.Array
    payload: jax.Array
    com_offset: jax.Array
    friction: jax.Array
    torque_limit: jax.Array
    max_speed: jax.Array
    knee_speed: jax.Array
    delay_steps: jax.Array
    noise: SensingNoise
    exact: bool = struct.field(pytree_node=False, default=False)


def robot_bodies(robot: Robot) -> np.ndarray:
    """[B] the robot's body ids: the trunk, then every leg's hip, thigh and calf."""
    return np.concatenate([[robot.ids.base_body], robot.ids.leg_bodies.ravel()])


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


def ideal(robot: Robot) -> Plant:
    """The controller's own model, exact and instant state, no speed limit: today's robot."""
    m = robot.mj_model
    n = len(robot_bodies(robot))
    return Plant(damping=_f32(m.dof_damping[robot.ids.joint_dof]),
                 frictionloss=_f32(m.dof_frictionloss[robot.ids.joint_dof]),
                 mass_scale=jnp.ones(n, jnp.float32), payload=_f32(0.0),
                 com_offset=jnp.zeros(2, jnp.float32),
                 friction=_f32(m.geom_friction[robot.ids.foot_geom[0], 0]),
                 torque_limit=_f32(robot.torque_limit),
                 max_speed=jnp.full((4, 3), jnp.inf, jnp.float32),
                 knee_speed=jnp.full((4, 3), jnp.inf, jnp.float32),
                 delay_steps=jnp.zeros((), jnp.int32), noise=SensingNoise.zero(), exact=True)


def nominal(robot: Robot) -> Plant:
    """The paper's simulator: joint damping 2.0 and friction loss 0.2 N m (unmodelled by the
    controller), the model's masses and friction, the motor speed envelope, 2 ms (one step) of
    actuation delay, no sensing noise."""
    speed = jnp.tile(_f32(MAX_SPEED), (4, 1))
    return ideal(robot).replace(damping=jnp.full((4, 3), 2.0, jnp.float32),
                                frictionloss=jnp.full((4, 3), 0.2, jnp.float32),
                                max_speed=speed, knee_speed=KNEE_FRACTION * speed,
                                delay_steps=jnp.ones((), jnp.int32), exact=False)


@dataclasses.dataclass(frozen=True)
class PlantRanges:
    """The randomized plant: each value drawn uniformly in its range, independently per world
    (and per joint, body or motor where the field has one). Defaults: DESIGN.md §3b.

    Attributes:
      damping: joint damping (N m s / rad), per joint (esfal's go2.xml: 2; unitree_mujoco: 0.1).
      frictionloss: joint friction loss (N m), per joint (both references: 0.2).
      mass_scale: factor on each body's mass and inertia (URDF 15.02 kg vs MJCF 15.21 kg).
      payload: trunk payload (kg).
      com_offset: trunk centre-of-mass shift, each of x and y (m).
      friction: foot-ground and foot-stone friction (esfal 0.8; unitree_mujoco 0.4).
      torque_scale: factor on each motor's torque limit.
      knee_scale: factor on the motor speed envelope's knee point, per world.
      delay_steps: actuation delays to choose from (physics steps of 2 ms).
      noise: sensing noise (``SensingNoise`` fields as floats).
    """

    damping: tuple[float, float] = (0.1, 2.0)
    frictionloss: tuple[float, float] = (0.1, 0.3)
    mass_scale: tuple[float, float] = (0.9, 1.1)
    payload: tuple[float, float] = (0.0, 1.0)
    com_offset: tuple[float, float] = (-0.02, 0.02)
    friction: tuple[float, float] = (0.5, 1.0)
    torque_scale: tuple[float, float] = (0.9, 1.1)
    knee_scale: tuple[float, float] = (0.9, 1.1)
    delay_steps: tuple[int, ...] = (0, 1, 2)
    noise: dict = dataclasses.field(default_factory=lambda: {
        "joint_pos": 0.003, "joint_vel": 0.05, "orientation": 0.01, "linvel": 0.03,
        "angvel": 0.03, "position": 0.005})

    def __post_init__(self):
        signed = {"com_offset"}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "noise":
                if set(value) != {g.name for g in dataclasses.fields(SensingNoise)}:
                    raise PlantError(f"plant noise needs exactly the fields "
                                     f"{', '.join(g.name for g in dataclasses.fields(SensingNoise))}")
                bad = [k for k, v in value.items() if not (_finite(v) and v >= 0)]
                if bad:
                    raise PlantError(f"plant noise {bad[0]} must be a finite number >= 0, got "
                                     f"{value[bad[0]]!r}")
            elif f.name == "delay_steps":
                if not value or any(not isinstance(v, (int, np.integer)) or isinstance(v, bool)
                                    or not 0 <= v <= MAX_DELAY_STEPS for v in value):
                    raise PlantError(f"plant delay_steps must be integers in 0..{MAX_DELAY_STEPS},"
                                     f" got {value!r}")
            else:
                if len(value) != 2 or not all(_finite(v) for v in value):
                    raise PlantError(f"plant range {f.name} must be two finite numbers (min, "
                                     f"max), got {value!r}")
                lo, hi = value
                if lo > hi:
                    raise PlantError(f"plant range {f.name}: min {lo} > max {hi}")
                if f.name not in signed and lo < 0:
                    raise PlantError(f"plant range {f.name} must not be negative, got {value!r}")


def _finite(v) -> bool:
    return isinstance(v, (int, float, np.number)) and not isinstance(v, bool) and math.isfinite(v)


def sample(key: jax.Array, robot: Robot, ranges: PlantRanges = PlantRanges()) -> Plant:
    """A randomized plant (deterministic in ``key``); ``vmap`` over keys for a batch."""
    k = dict(zip(("damping", "frictionloss", "mass", "payload", "com", "friction", "torque",
                  "knee", "delay"), jax.random.split(key, 9)))

    def u(name, rng, shape=()):
        return jax.random.uniform(k[name], shape, jnp.float32, *rng)

    base = nominal(robot)
    speed = base.max_speed
    return base.replace(
        damping=u("damping", ranges.damping, (4, 3)),
        frictionloss=u("frictionloss", ranges.frictionloss, (4, 3)),
        mass_scale=u("mass", ranges.mass_scale, base.mass_scale.shape),
        payload=u("payload", ranges.payload),
        com_offset=u("com", ranges.com_offset, (2,)),
        friction=u("friction", ranges.friction),
        torque_limit=base.torque_limit * u("torque", ranges.torque_scale, (4, 3)),
        knee_speed=KNEE_FRACTION * speed * u("knee", ranges.knee_scale),
        delay_steps=jax.random.choice(k["delay"], jnp.asarray(ranges.delay_steps, jnp.int32)),
        noise=SensingNoise(**{n: _f32(v) for n, v in ranges.noise.items()}))


#: The plant kinds by name (``batch``; the ``--plant`` options).
KINDS = ("ideal", "nominal", "randomized")


def check_kind(kind: str) -> str:
    """``kind`` if it names a plant kind; else a one-line ``PlantError``."""
    if kind not in KINDS:
        raise PlantError(f"unknown plant {kind!r}; expected one of {', '.join(KINDS)}")
    return kind


def batch(kind: str, robot: Robot, key: jax.Array, n: int,
          ranges: PlantRanges = PlantRanges()) -> Plant:
    """``n`` plants of ``kind`` (a leading ``[n]`` axis): ``ideal`` or ``nominal`` repeated,
    or ``randomized``: each its own ``sample`` (keys split from ``key``; the others ignore
    it)."""
    check_kind(kind)
    if kind == "randomized":
        return jax.vmap(lambda k: sample(k, robot, ranges))(jax.random.split(key, n))
    one = ideal(robot) if kind == "ideal" else nominal(robot)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), one)


def base_model(robot: Robot, plant: Plant | None) -> mjx.Model:
    """The MJX model a plant runs on before its fields are written (see the module docstring):
    ``robot.mjx_model`` for None or an exact (ideal) plant, ``robot.plant_mjx_model``
    otherwise."""
    return robot.mjx_model if plant is None or plant.exact else robot.plant_mjx_model


def scene_model(robot: Robot, plant: Plant, model: mjx.Model) -> mjx.Model:
    """``model`` (flat ground or a stone world, built on ``base_model``) with ``plant``'s
    per-world fields written in: joint damping and friction loss (at least
    ``FRICTIONLOSS_FLOOR``), body masses and inertias,
    the payload, the trunk COM, and the friction of feet, ground and stones (traceable).
    Idempotent: the values are set from the robot's own model, not scaled in place."""
    ids = robot.ids
    dof = ids.joint_dof.ravel()
    bodies = robot_bodies(robot)
    m = robot.mj_model
    scale = plant.mass_scale.astype(model.body_mass.dtype)
    mass = model.body_mass.at[bodies].set(_f32(m.body_mass[bodies]) * scale)
    inertia = model.body_inertia.at[bodies].set(_f32(m.body_inertia[bodies]) * scale[:, None])
    mass = mass.at[ids.base_body].add(plant.payload)
    ipos = model.body_ipos.at[ids.base_body, :2].set(
        _f32(m.body_ipos[ids.base_body, :2]) + plant.com_offset)
    world = np.concatenate([ids.foot_geom, ids.stone_geoms,
                            [ids.floor_geom] if ids.floor_geom >= 0 else []]).astype(int)
    friction = model.geom_friction.at[world, 0].set(plant.friction)
    return model.replace(dof_damping=model.dof_damping.at[dof].set(plant.damping.ravel()),
                         dof_frictionloss=model.dof_frictionloss.at[dof].set(
                             jnp.maximum(plant.frictionloss.ravel(), FRICTIONLOSS_FLOOR)),
                         body_mass=mass, body_inertia=inertia, body_ipos=ipos,
                         geom_friction=friction)


def torque_envelope(plant: Plant, dq: jax.Array) -> jax.Array:
    """[4, 3] the torque each motor can deliver at joint speeds ``dq`` [4, 3] (N m): full up
    to the knee speed, falling linearly to zero at the no-load speed."""
    speed = jnp.abs(dq)
    fall = (plant.max_speed - speed) / jnp.maximum(plant.max_speed - plant.knee_speed, 1e-6)
    return plant.torque_limit * jnp.where(speed <= plant.knee_speed, 1.0,
                                          jnp.clip(fall, 0.0, 1.0))


def actuate(plant: Plant, tau: jax.Array, dq: jax.Array,
            buffer: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The motors' torques from the controller's ``tau`` [4, 3].

    Args:
      dq: [4, 3] the true joint speeds (the envelope acts on what the motor does).
      buffer: [MAX_DELAY_STEPS + 1, 4, 3] the controller's last torques, newest first.

    Returns:
      (applied torques [4, 3]: the torque of ``delay_steps`` steps ago within the envelope,
      the updated buffer).
    """
    buffer = jnp.concatenate([tau[None], buffer[:-1]], axis=0)
    limit = torque_envelope(plant, dq)
    return jnp.clip(buffer[plant.delay_steps], -limit, limit), buffer


def sense(plant: Plant, key: jax.Array, qpos: jax.Array, qvel: jax.Array, robot: Robot
          ) -> tuple[jax.Array, jax.Array]:
    """What the controller measures of the true ``qpos`` [nq], ``qvel`` [nv]: each with the
    plant's Gaussian noise (joints, base orientation as a random rotation, velocities,
    position). Exact where the noise is zero."""
    ids = robot.ids
    n = plant.noise
    kp, kq, kv, kw, kl, kj = jax.random.split(key, 6)
    b, v = ids.qpos_base, ids.qvel_base
    pos = qpos[b:b + 3] + n.position * jax.random.normal(kp, (3,))
    dq_rot = geometry.rotvec_to_quat(n.orientation * jax.random.normal(kq, (3,)))
    quat = geometry.quat_mul(qpos[b + 3:b + 7], dq_rot)
    joints = qpos[ids.joint_qpos] + n.joint_pos * jax.random.normal(kj, (4, 3))
    qpos = qpos.at[b:b + 3].set(pos).at[b + 3:b + 7].set(quat).at[ids.joint_qpos].set(joints)
    qvel = (qvel.at[v:v + 3].add(n.linvel * jax.random.normal(kl, (3,)))
            .at[v + 3:v + 6].add(n.angvel * jax.random.normal(kw, (3,)))
            .at[ids.joint_dof].add(n.joint_vel * jax.random.normal(kv, (4, 3))))
    return qpos, qvel
