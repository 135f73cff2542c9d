"""The Go2 robot: model loading (MuJoCo and MJX), names to ids, leg order, nominal stance and
analytic leg kinematics.

Leg order everywhere in mjxplan is FL, FR, RL, RR; joint order within a leg is hip (abduction,
axis x), thigh (axis y), calf (knee, axis y). Positions "in the base frame" are expressed in the
trunk body's frame (origin at the trunk body origin, +x forward, +y left, +z up).

Shape legend: ``4`` feet/legs, ``3`` xyz or the three joints of one leg, ``...`` any batch dims.

All kinematics functions are pure JAX, written for one item, and can be ``jit``/``vmap``-ed.
The leg geometry is read from the loaded MJCF (``assets/go2/go2.xml``), so the analytic model
and MuJoCo cannot drift apart.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjxplan import geometry

with contextlib.redirect_stdout(io.StringIO()):
    # mujoco.mjx prints a notice about its optional Warp backend on import; keep stdout clean.
    from mujoco import mjx

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
JOINTS_PER_LEG: tuple[str, ...] = ("hip", "thigh", "calf")
SCENES: tuple[str, ...] = ("flat",)

#: Joint angles of every leg in the home pose (rad).
HOME_LEG_ANGLES = (0.0, 0.9, -1.8)


def assets_dir() -> Path:
    """Directory holding ``go2/`` (the MJCF) and ``checkpoints/``.

    Works from a source checkout (editable install) and from an installed wheel, where
    ``assets/`` is shipped as the package ``mjxplan.assets``.
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "assets", here.parent / "assets"):
        if (candidate / "go2" / "go2.xml").is_file():
            return candidate
    raise FileNotFoundError(f"mjxplan assets not found next to {here}")


#: Stone scenes: stones are world boxes of contype bit 2, which the robot geoms named in
#: ``STONE_GEOMS`` have in their conaffinity: the feet, head, hips, thighs and shanks. The trunk
#: box meets the floor only: box-box is MJX's dearest primitive pair (measured: +45 % per stone
#: world step, assets/go2/README.md), and a trunk low enough to touch a stone has fallen,
#: or meets it with a hip first. MJX's broad phase then keeps, per geom-type group
#: (spheres-stones: feet and head; capsules-stones: hips, thighs, shanks), only the
#: ``STONE_PAIRS`` closest pairs by bounding sphere.
STONE_CONTYPE = 2
STONE_PAIRS = 8
#: Names of the robot geoms that collide with stones.
STONE_GEOMS: tuple[str, ...] = ("head",) + tuple(
    f"{leg}_{part}" for leg in LEGS for part in ("foot", "shank", "thigh", "hip"))


def load_mj_model(scene: str = "flat", num_stones: int = 0) -> mujoco.MjModel:
    """Loads the Go2 scene as a MuJoCo C model.

    Args:
      scene: one of ``SCENES``.
      num_stones: S > 0 adds S box stones (``stone_0`` ... ``stone_{S-1}``), parked far below
        the floor; ``terrain.world_model`` places and sizes them per terrain.
    """
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; expected one of {', '.join(SCENES)}")
    path = str(assets_dir() / "go2" / f"scene_{scene}.xml")
    if num_stones <= 0:
        return mujoco.MjModel.from_xml_path(path)
    spec = mujoco.MjSpec.from_file(path)
    touching = set(STONE_GEOMS)
    floor = None
    for g in spec.geoms:
        if g.name in touching:
            g.conaffinity |= STONE_CONTYPE
        if g.name == "floor":
            floor = g
    for i in range(num_stones):
        g = spec.worldbody.add_geom()
        g.name = f"stone_{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.05, 0.05, 0.1]
        g.pos = [0.0, 0.0, -100.0 - i]
        g.contype, g.conaffinity = STONE_CONTYPE, 0
        if floor is not None:
            g.friction, g.solref = floor.friction, floor.solref
        g.rgba = [0.55, 0.5, 0.45, 1.0]
    spec.add_numeric(name="max_geom_pairs", data=[STONE_PAIRS])
    return spec.compile()


@struct.dataclass
class LegKinematics:
    """Geometry of the four legs, read from the model. A pytree of arrays.

    Attributes:
      hip: [4, 3] hip (abduction) joint position in the base frame.
      thigh: [4, 3] thigh joint position in the hip frame.
      calf: [4, 3] knee position in the thigh frame.
      foot: [4, 3] foot-sphere centre in the calf frame.
      q_min: [4, 3] lower joint limits (rad).
      q_max: [4, 3] upper joint limits (rad).
    """

    hip: jax.Array
    thigh: jax.Array
    calf: jax.Array
    foot: jax.Array
    q_min: jax.Array
    q_max: jax.Array


@dataclasses.dataclass(frozen=True)
class RobotIds:
    """MuJoCo ids and addresses, looked up by name. Leg-indexed arrays are ``[4, ...]``.

    Attributes:
      base_body: id of the trunk body.
      qpos_base: slice start of the free joint in ``qpos`` (7 values: xyz, quaternion wxyz).
      qvel_base: slice start of the free joint in ``qvel`` (6 values: linear, angular).
      joint_qpos: [4, 3] ``qpos`` address of each leg joint.
      joint_dof: [4, 3] ``qvel`` address of each leg joint.
      actuator: [4, 3] actuator id of each leg joint.
      foot_geom: [4] foot sphere geom ids.
      foot_site: [4] foot-centre site ids.
      leg_bodies: [4, 3] hip, thigh and calf body ids.
      collision_geoms: ids of every robot geom that can touch the world.
      body_collision_geoms: those among them that are not feet (trunk, head, hips, thighs,
        shanks): a touch by one is a collision.
      floor_geom: id of the floor plane (-1 when the scene has none).
      stone_geoms: [S] ids of the stone boxes (empty on flat ground).
    """

    base_body: int
    qpos_base: int
    qvel_base: int
    joint_qpos: np.ndarray
    joint_dof: np.ndarray
    actuator: np.ndarray
    foot_geom: np.ndarray
    foot_site: np.ndarray
    leg_bodies: np.ndarray
    collision_geoms: np.ndarray
    body_collision_geoms: np.ndarray
    floor_geom: int
    stone_geoms: np.ndarray

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> "RobotIds":
        def obj(kind, name):
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ValueError(f"model has no {kind.name} named {name!r}")
            return i

        J, B, A, G, S = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY,
                         mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_GEOM,
                         mujoco.mjtObj.mjOBJ_SITE)
        joints = np.array([[obj(J, f"{leg}_{j}_joint") for j in JOINTS_PER_LEG] for leg in LEGS])
        root = obj(J, "root")
        base = obj(B, "base")
        robot_bodies = {base} | {b for b in range(m.nbody) if _is_descendant(m, b, base)}
        robot_collision = [g for g in range(m.ngeom)
                           if m.geom_bodyid[g] in robot_bodies
                           and (m.geom_contype[g] or m.geom_conaffinity[g])]
        feet = np.array([obj(G, f"{leg}_foot") for leg in LEGS])
        floor = mujoco.mj_name2id(m, G, "floor")
        return cls(
            base_body=base,
            qpos_base=int(m.jnt_qposadr[root]),
            qvel_base=int(m.jnt_dofadr[root]),
            joint_qpos=m.jnt_qposadr[joints].astype(np.int32),
            joint_dof=m.jnt_dofadr[joints].astype(np.int32),
            actuator=np.array([[obj(A, f"{leg}_{j}") for j in JOINTS_PER_LEG] for leg in LEGS]),
            foot_geom=feet,
            foot_site=np.array([obj(S, f"{leg}_foot") for leg in LEGS]),
            leg_bodies=np.array([[obj(B, f"{leg}_{j}") for j in JOINTS_PER_LEG] for leg in LEGS]),
            collision_geoms=np.array(robot_collision),
            body_collision_geoms=np.array([g for g in robot_collision if g not in set(feet)]),
            floor_geom=int(floor),
            stone_geoms=np.array([g for g in range(m.ngeom)
                                  if (mujoco.mj_id2name(m, G, g) or "").startswith("stone_")],
                                 dtype=np.int32),
        )


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = m.body_parentid[body]
    return False


def leg_kinematics_from_model(m: mujoco.MjModel, ids: RobotIds) -> LegKinematics:
    """Reads the leg geometry and joint limits from a MuJoCo model."""
    hip, thigh, calf = (ids.leg_bodies[:, k] for k in range(3))
    joints = np.array([[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}_joint")
                        for j in JOINTS_PER_LEG] for leg in LEGS])
    for b in ids.leg_bodies.ravel():
        if not np.allclose(m.body_quat[b], [1, 0, 0, 0]):
            raise ValueError("analytic kinematics assume unrotated leg bodies")
    for name, arr, axis in (("thigh", m.body_pos[thigh], 2), ("calf", m.body_pos[calf], 1),
                            ("foot", m.geom_pos[ids.foot_geom], 1)):
        if not np.allclose(arr[:, axis], 0.0):
            raise ValueError(f"analytic kinematics assume a zero {'xyz'[axis]} {name} offset")
    expected_axes = np.array([[1, 0, 0], [0, 1, 0], [0, 1, 0]], dtype=float)
    if not np.allclose(m.jnt_axis[joints], expected_axes[None]):
        raise ValueError("analytic kinematics assume joint axes x, y, y")
    as_j = lambda a: jnp.asarray(a, dtype=jnp.float32)  # noqa: E731
    return LegKinematics(
        hip=as_j(m.body_pos[hip]),
        thigh=as_j(m.body_pos[thigh]),
        calf=as_j(m.body_pos[calf]),
        foot=as_j(m.geom_pos[ids.foot_geom]),
        q_min=as_j(m.jnt_range[joints][..., 0]),
        q_max=as_j(m.jnt_range[joints][..., 1]),
    )


# --------------------------------------------------------------------------------------------
# Analytic kinematics of one leg and of all four.


def leg_forward_kinematics(q: jax.Array, hip: jax.Array, thigh: jax.Array, calf: jax.Array,
                           foot: jax.Array) -> jax.Array:
    """Foot centre of one leg in the base frame.

    Args:
      q: [3] hip, thigh, calf angles.
      hip, thigh, calf, foot: [3] the leg's offsets (see ``LegKinematics``).

    Returns:
      [3] foot position in the base frame.
    """
    knee_to_foot = geometry.rot_y(q[2]) @ foot
    thigh_to_foot = geometry.rot_y(q[1]) @ (calf + knee_to_foot)
    return hip + geometry.rot_x(q[0]) @ (thigh + thigh_to_foot)


def forward_kinematics(kin: LegKinematics, q: jax.Array) -> jax.Array:
    """Feet positions in the base frame.

    Args:
      kin: leg geometry.
      q: [4, 3] joint angles.

    Returns:
      [4, 3] foot centres in the base frame.
    """
    return jax.vmap(leg_forward_kinematics)(q, kin.hip, kin.thigh, kin.calf, kin.foot)


def foot_jacobians(kin: LegKinematics, q: jax.Array) -> jax.Array:
    """Per-leg translational Jacobians d foot / d q in the base frame.

    Args:
      kin: leg geometry.
      q: [4, 3] joint angles.

    Returns:
      [4, 3, 3]: ``J[leg, xyz, joint]``.
    """
    jac = jax.jacfwd(leg_forward_kinematics)
    return jax.vmap(jac)(q, kin.hip, kin.thigh, kin.calf, kin.foot)


def calf_angular_jacobians(q: jax.Array) -> jax.Array:
    """Per-leg d(calf angular velocity) / dq in the base frame.

    Args:
      q: [4, 3] joint angles.

    Returns:
      [4, 3, 3]: columns are the hip (x), thigh and calf (y after abduction) axes.
    """
    def one(q_leg):
        y_axis = geometry.rot_x(q_leg[0]) @ jnp.array([0.0, 1.0, 0.0])
        return jnp.stack([jnp.array([1.0, 0.0, 0.0]), y_axis, y_axis], axis=-1)
    return jax.vmap(one)(q)


def leg_inverse_kinematics(p: jax.Array, hip: jax.Array, thigh: jax.Array, calf: jax.Array,
                           foot: jax.Array, q_min: jax.Array, q_max: jax.Array,
                           tol: float = 1e-6) -> tuple[jax.Array, jax.Array]:
    """Joint angles that put one leg's foot at ``p``.

    Closed form: the abduction angle from the leg plane, the knee from the law of cosines
    (calf angle < 0, the only knee branch inside the Go2 limits) and the thigh from the remaining
    planar angle. The leg plane gives two abduction candidates (foot below or above the thigh
    axis in that plane); the first inside the joint limits is returned, the "below" one first.
    For an unreachable target the result is a best effort (the distance clamped to the leg's
    reach, angles clipped to the joint limits, zeros for non-finite input) and ``reachable`` is
    False.

    Args:
      p: [3] foot target in the base frame.
      hip, thigh, calf, foot: [3] the leg's offsets.
      q_min, q_max: [3] joint limits.
      tol: slack on the reach tests, for targets exactly on the workspace boundary.

    Returns:
      q: [3] joint angles; reachable: [] bool, True when the target is reached within the
      joint limits.
    """
    v = p - hip
    d = thigh[1]                                    # lateral offset of the leg plane (+ left)
    l1 = -calf[2]                                   # thigh length
    ex, l2 = foot[0], -foot[2]                      # foot offset in the calf frame
    l2e = jnp.sqrt(ex**2 + l2**2)
    r_yz2 = v[1] ** 2 + v[2] ** 2
    plane_ok = r_yz2 >= d**2 - tol
    a = v[0] - thigh[0]

    def candidate(sign):
        # Abduction: (y, z) = R(q0) (d, c), with c the foot's height in the leg plane.
        c = sign * jnp.sqrt(jnp.maximum(r_yz2 - d**2, 0.0))
        q0 = jnp.arctan2(v[2], v[1]) - jnp.arctan2(c, d)
        q0 = geometry.wrap_angle(q0)
        # Knee: a^2 + c^2 = l1^2 + l2e^2 + 2 l1 l2e cos(q2 - psi), psi = atan2(ex, l2).
        cos_k = (a**2 + c**2 - l1**2 - l2e**2) / (2 * l1 * l2e)
        knee_ok = (cos_k <= 1.0 + tol) & (cos_k >= -1.0 - tol)
        q2 = jnp.arctan2(ex, l2) - jnp.arccos(jnp.clip(cos_k, -1.0, 1.0))
        # Thigh: (a, c) is the thigh-frame chain to the foot rotated by -q1 in the (x, z) plane.
        chain = calf + geometry.rot_y(q2) @ foot
        q1 = jnp.arctan2(chain[2], chain[0]) - jnp.arctan2(c, a)
        q1 = geometry.wrap_angle(q1)
        q1 = jnp.where(q1 < q_min[1] - tol, q1 + 2 * jnp.pi, q1)   # thigh ranges reach past pi
        q = jnp.stack([q0, q1, q2])
        in_limits = jnp.all((q >= q_min - tol) & (q <= q_max + tol))
        return q, plane_ok & knee_ok & in_limits

    q_below, ok_below = candidate(-1.0)
    q_above, ok_above = candidate(1.0)
    use_above = ok_above & ~ok_below
    q = jnp.where(use_above, q_above, q_below)
    finite = jnp.all(jnp.isfinite(p))
    reachable = (ok_below | ok_above) & finite
    q = jnp.clip(jnp.where(finite, q, 0.0), q_min, q_max)
    return q, reachable


def inverse_kinematics(kin: LegKinematics, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Joint angles for four foot targets.

    Args:
      kin: leg geometry.
      p: [4, 3] foot targets in the base frame.

    Returns:
      q: [4, 3] joint angles; reachable: [4] bool per leg (see ``leg_inverse_kinematics``).
    """
    return jax.vmap(leg_inverse_kinematics)(p, kin.hip, kin.thigh, kin.calf, kin.foot,
                                             kin.q_min, kin.q_max)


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
      foot_contact: [4] bool, True where the foot touches the ground.
      mass_matrix: [18, 18] joint-space inertia matrix, dofs ordered base linear (world axes),
        base angular (base axes), then the legs' joints (FL hip, thigh, calf, FR ..., RR calf).
      bias: [18] generalized forces other than actuation and contact that the motors must
        overcome: gravity, Coriolis and passive (MuJoCo's ``qfrc_bias - qfrc_passive``), same
        dof order.
    """

    pos: jax.Array
    quat: jax.Array
    linvel: jax.Array
    angvel: jax.Array
    q: jax.Array
    dq: jax.Array
    com: jax.Array
    foot_contact: jax.Array
    mass_matrix: jax.Array
    bias: jax.Array

    @property
    def leg_bias(self) -> jax.Array:
        """[4, 3] the leg joints' bias forces."""
        return self.bias[6:].reshape(4, 3)


# --------------------------------------------------------------------------------------------
# The robot as a whole.


@dataclasses.dataclass(frozen=True)
class Robot:
    """Everything about Go2 that the rest of mjxplan needs, built once by ``load``.

    Attributes:
      mj_model: the MuJoCo C model.
      mjx_model: the same model placed on the default JAX device: the controller's model,
        and the ideal plant's.
      plant_mjx_model: the same with joint friction-loss constraints allocated (a placeholder
        loss, written per world by ``plant.scene_model``): the lossy plants' base model.
      ids: ids looked up by name.
      kin: analytic leg geometry (pytree).
      home_qpos: [nq] the home keyframe.
      torque_limit: [4, 3] motor torque limits (N m).
      mass: total mass (kg).
      nominal_feet: [4, 3] feet in the base frame at the home pose.
      nominal_height: base height above the ground at the home pose with the feet on it (m).
      com_offset: [3] whole-robot centre of mass in the base frame at the home pose.
      inertia: [3, 3] whole-robot (composite) inertia about that COM, base axes, home pose.
    """

    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    plant_mjx_model: mjx.Model
    ids: RobotIds
    kin: LegKinematics
    home_qpos: np.ndarray
    torque_limit: np.ndarray
    mass: float
    nominal_feet: np.ndarray
    nominal_height: float
    com_offset: np.ndarray
    inertia: np.ndarray

    @property
    def foot_radius(self) -> float:
        return float(self.mj_model.geom_size[self.ids.foot_geom[0], 0])

    def joint_angles(self, qpos: jax.Array) -> jax.Array:
        """[..., nq] -> [..., 4, 3] leg joint angles."""
        return qpos[..., self.ids.joint_qpos]

    def joint_velocities(self, qvel: jax.Array) -> jax.Array:
        """[..., nv] -> [..., 4, 3] leg joint velocities."""
        return qvel[..., self.ids.joint_dof]

    def ctrl_from_leg_torques(self, tau: jax.Array) -> jax.Array:
        """[..., 4, 3] leg torques -> [..., nu] actuator controls (ordered by actuator id)."""
        order = np.argsort(self.ids.actuator.ravel())
        return tau.reshape(tau.shape[:-2] + (12,))[..., order]


@functools.lru_cache(maxsize=None)
def load(scene: str = "flat", num_stones: int = 0) -> Robot:
    """Loads Go2 in ``scene`` (with ``num_stones`` stones) for MuJoCo C and MJX (cached)."""
    m = load_mj_model(scene, num_stones)
    ids = RobotIds.from_model(m)
    kin = leg_kinematics_from_model(m, ids)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    home = np.array(m.key_qpos[key])
    limits = np.array(m.actuator_ctrlrange[ids.actuator, 1], dtype=np.float64)   # [4, 3]
    q_home = np.tile(np.array(HOME_LEG_ANGLES), (4, 1))
    feet = np.asarray(forward_kinematics(kin, jnp.asarray(q_home, jnp.float32)))
    radius = float(m.geom_size[ids.foot_geom[0], 0])
    com, inertia = _composite_inertia(m, ids, home)
    lossy = copy.deepcopy(m)
    lossy.dof_frictionloss[ids.joint_dof.ravel()] = 0.2
    with contextlib.redirect_stdout(io.StringIO()):
        # On this process's own device: with jax.distributed, jax.devices()[0] (put_model's
        # default) is process 0's, which the other processes cannot read.
        mx, mx_lossy = (mjx.put_model(x, device=jax.local_devices()[0]) for x in (m, lossy))
    return Robot(
        mj_model=m,
        mjx_model=mx,
        plant_mjx_model=mx_lossy,
        ids=ids,
        kin=kin,
        home_qpos=home,
        torque_limit=limits,
        mass=float(m.body_subtreemass[ids.base_body]),
        nominal_feet=feet,
        nominal_height=float(-feet[:, 2].mean() + radius),
        com_offset=com,
        inertia=inertia,
    )


def _composite_inertia(m: mujoco.MjModel, ids: RobotIds,
                       qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COM (base frame) and composite inertia about it of the robot at ``qpos``."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qpos[ids.qpos_base:ids.qpos_base + 7] = [0, 0, 0, 1, 0, 0, 0]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    com = d.subtree_com[ids.base_body].copy()
    inertia = np.zeros((3, 3))
    for b in range(1, m.nbody):
        if not (b == ids.base_body or _is_descendant(m, b, ids.base_body)):
            continue
        rot = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - com
        inertia += rot @ np.diag(m.body_inertia[b]) @ rot.T
        inertia += m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return com, inertia


def joint_pd_torques(q: jax.Array, dq: jax.Array, q_ref: jax.Array, kp: float, kd: float,
                     torque_limit: jax.Array) -> jax.Array:
    """Joint-space PD towards ``q_ref`` with zero velocity, clipped to the motor limits.

    Args:
      q, dq, q_ref: [4, 3] joint angles, velocities and references.
      kp, kd: gains (N m / rad, N m s / rad).
      torque_limit: [4, 3].

    Returns:
      [4, 3] torques.
    """
    tau = kp * (q_ref - q) - kd * dq
    return jnp.clip(tau, -torque_limit, torque_limit)


# --------------------------------------------------------------------------------------------
# Simulator adapters and the standing pose.

#: Joint PD gains of the physics-only baseline that holds the robot up (N m / rad, N m s / rad).
HOLD_KP = 80.0
HOLD_KD = 2.0


_SETTLED: dict[tuple[int, float], np.ndarray] = {}


def settle_qpos(robot: Robot, seconds: float = 1.0) -> np.ndarray:
    """The home pose after ``seconds`` of PD hold in MuJoCo C (feet loaded, at rest)."""
    key = (id(robot.mj_model), seconds)
    if key not in _SETTLED:
        with jax.ensure_compile_time_eval():          # may be first called inside a trace
            _SETTLED[key] = _settle(robot, seconds)
    return _SETTLED[key].copy()


def _settle(robot: Robot, seconds: float) -> np.ndarray:
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.home_qpos
    for _ in range(int(round(seconds / m.opt.timestep))):
        tau = joint_pd_torques(
            d.qpos[robot.ids.joint_qpos], d.qvel[robot.ids.joint_dof],
            robot.home_qpos[robot.ids.joint_qpos], HOLD_KP, HOLD_KD, robot.torque_limit)
        d.ctrl[:] = robot.ctrl_from_leg_torques(np.asarray(tau))
        mujoco.mj_step(m, d)
    return d.qpos.copy()
