"""Single-rigid-body MPC over ground-reaction forces, solved by accelerated projected gradient.

The robot is one rigid body of mass ``m`` and (yaw-rotated) inertia ``I_w`` about its centre of
mass; the decision variables are the four feet's ground-reaction forces at ``N`` knots of
length ``dt``; the footholds (lever arms) and the contact flags are fixed by the plan. With
semi-implicit Euler per knot ``k``

    v[k+1] = v[k] + dt (sum_j c[k,j] f[k,j] / m + g)         p[k+1] = p[k] + dt v[k+1]
    w[k+1] = w[k] + dt I_w^-1 sum_j c[k,j] (r[k,j] - pbar[k]) x f[k,j]
    theta[k+1] = theta[k] + dt Rz(yaw)^T w[k+1]               (small roll and pitch)

where ``pbar`` is the reference path shifted to start at the measured COM (the moment arms are
linearised about the measured COM). The state is then an affine function of the forces made of
cumulative sums, so the quadratic cost

    1/2 sum_k weight[k] |x[k] - x_ref[k]|^2_Q + 1/2 w_force sum_kj |f[k,j] - f_ref[k,j]|^2

(``f_ref``: the forces that produce the reference acceleration, shared among the stance
feet) has an exact gradient from ``jax.grad`` at O(N) cost, with no condensed Hessian to form. FISTA
with step ``1/L`` (``L`` from power iteration on the Hessian-vector product) runs a fixed
number of iterations from a warm start; after every step each force is projected onto its
friction cone (closed-form second-order-cone projection), capped at ``f_max`` and zeroed where
the foot is not in contact. Everything is fixed-shape: ``solve`` jits and vmaps.

State layout ``x`` [12]: roll, pitch, yaw, COM position (3), angular velocity (world, 3), COM
velocity (world, 3). Shape legend: ``N`` knots, ``4`` feet, ``3`` xyz.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

GRAVITY = 9.81


@struct.dataclass
class MPCParams:
    """Model and cost parameters (a pytree: every field can be batched).

    Attributes:
      mass: total mass (kg).
      inertia: [3, 3] body-frame inertia about the COM (kg m^2).
      mu: friction coefficient used for planning.
      f_max: largest normal force of one foot (N).
      w_state: [12] state weights Q (roll, pitch, yaw, p, w, v).
      w_force: weight of the force deviation from the gravity-sharing reference.
    """

    mass: jax.Array
    inertia: jax.Array
    mu: jax.Array
    f_max: jax.Array
    w_state: jax.Array
    w_force: jax.Array


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Static solver settings.

    Attributes:
      horizon: number of knots N.
      dt: knot length (s).
      iterations: FISTA iterations per solve.
      power_iterations: power-iteration steps for the step size.
    """

    horizon: int = 25
    dt: float = 0.02
    iterations: int = 40
    power_iterations: int = 12


@struct.dataclass
class MPCProblem:
    """One solve's data (a pytree).

    Attributes:
      x0: [12] measured state.
      contact: [N, 4] fraction of each knot each foot is in stance (0 = swing).
      feet: [N, 4, 3] world position of each foot's contact point at each knot.
      x_ref: [N + 1, 12] reference state at knots 0..N (knot 0 = now).
      knot_weight: [N] multiplier of the state cost at knots 1..N.
    """

    x0: jax.Array
    contact: jax.Array
    feet: jax.Array
    x_ref: jax.Array
    knot_weight: jax.Array


@struct.dataclass
class SolveInfo:
    """Diagnostics of one solve.

    Attributes:
      cost: cost of the returned forces.
      initial_cost: cost of the (projected) warm start.
      lipschitz: the step-size constant L used.
      cone_violation: largest violation of friction cone / force bounds of the returned forces
        (N; 0 up to rounding: the forces are projected).
    """

    cost: jax.Array
    initial_cost: jax.Array
    lipschitz: jax.Array
    cone_violation: jax.Array


def _skew(v: jax.Array) -> jax.Array:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1),
                      jnp.stack([-y, x, o], -1)], -2)


def _rot_z(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, z = jnp.ones_like(yaw), jnp.zeros_like(yaw)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def predict(problem: MPCProblem, params: MPCParams, config: MPCConfig,
            forces: jax.Array) -> jax.Array:
    """States at knots 1..N under ``forces``.

    Args:
      forces: [N, 4, 3] ground-reaction forces (world).

    Returns:
      [N, 12] predicted states.
    """
    dt = config.dt
    x0 = problem.x0
    rz = _rot_z(x0[2])
    inertia_w = rz @ params.inertia @ rz.T
    inv_inertia = jnp.linalg.inv(inertia_w)
    p_lin = problem.x_ref[:-1, 3:6] - problem.x_ref[0, 3:6] + x0[3:6]       # [N, 3]
    lever = problem.feet - p_lin[:, None, :]                                 # [N, 4, 3]
    f = forces * problem.contact[..., None]
    lin_acc = f.sum(axis=1) / params.mass + jnp.array([0.0, 0.0, -GRAVITY])  # [N, 3]
    torque = jnp.cross(lever, f).sum(axis=1)                                 # [N, 3]
    ang_acc = torque @ inv_inertia.T
    omega = x0[6:9] + dt * jnp.cumsum(ang_acc, axis=0)                        # knots 1..N
    vel = x0[9:12] + dt * jnp.cumsum(lin_acc, axis=0)
    theta = x0[0:3] + dt * jnp.cumsum(omega @ rz, axis=0)                    # Rz^T w per knot
    pos = x0[3:6] + dt * jnp.cumsum(vel, axis=0)
    return jnp.concatenate([theta, pos, omega, vel], axis=-1)


def gravity_sharing_forces(contact: jax.Array, mass: jax.Array,
                           accel: jax.Array | None = None) -> jax.Array:
    """Feed-forward forces: ``m (a - g)`` shared among the feet in contact.

    Args:
      contact: [N, 4] stance fractions.
      mass: total mass.
      accel: [N, 3] reference COM acceleration (default zero: m g shared).

    Returns:
      [N, 4, 3].
    """
    share = contact / jnp.maximum(contact.sum(axis=-1, keepdims=True), 1e-6)
    total = jnp.zeros(contact.shape[:-1] + (3,)) if accel is None else accel
    total = mass * (total + jnp.array([0.0, 0.0, GRAVITY]))
    return share[..., None] * total[..., None, :]


def reference_forces(problem: MPCProblem, params: MPCParams, config: MPCConfig) -> jax.Array:
    """[N, 4, 3] the forces that produce the reference COM acceleration, shared by the feet."""
    accel = (problem.x_ref[1:, 9:12] - problem.x_ref[:-1, 9:12]) / config.dt
    return gravity_sharing_forces(problem.contact, params.mass, accel)


def cost(problem: MPCProblem, params: MPCParams, config: MPCConfig,
         forces: jax.Array) -> jax.Array:
    """The MPC objective of ``forces`` [N, 4, 3]."""
    x = predict(problem, params, config, forces)
    err = x - problem.x_ref[1:]
    state_cost = jnp.sum(problem.knot_weight[:, None] * params.w_state * err**2)
    f_ref = reference_forces(problem, params, config)
    force_cost = params.w_force * jnp.sum(problem.contact[..., None] * (forces - f_ref) ** 2)
    return 0.5 * (state_cost + force_cost)


def project_forces(forces: jax.Array, contact: jax.Array, mu: jax.Array,
                   f_max: jax.Array) -> jax.Array:
    """Projects each force onto {|f_t| <= mu f_z, f_z <= f_max}; zero where not in contact.

    The cone projection is the closed form for a second-order cone; the cap on ``f_z`` then
    scales the tangential part back inside the cone.

    Args:
      forces: [..., 3]; contact: [...] stance fractions.
    """
    ft = forces[..., :2]
    fz = forces[..., 2]
    t = jnp.linalg.norm(ft, axis=-1)
    inside = t <= mu * fz
    polar = mu * t <= -fz
    fz_s = (mu * t + fz) / (1.0 + mu**2)
    scale_s = mu * fz_s / jnp.maximum(t, 1e-12)
    fz_p = jnp.where(inside, fz, jnp.where(polar, 0.0, fz_s))
    ft_p = jnp.where(inside[..., None], ft,
                     jnp.where(polar[..., None], 0.0, ft * scale_s[..., None]))
    fz_c = jnp.minimum(fz_p, f_max)
    t_c = jnp.linalg.norm(ft_p, axis=-1)
    ft_c = ft_p * jnp.minimum(1.0, mu * fz_c / jnp.maximum(t_c, 1e-12))[..., None]
    out = jnp.concatenate([ft_c, fz_c[..., None]], axis=-1)
    return jnp.where((contact > 0)[..., None], out, 0.0)


def cone_violation(forces: jax.Array, contact: jax.Array, mu: jax.Array,
                   f_max: jax.Array) -> jax.Array:
    """Largest violation (N) of the force constraints by ``forces`` [..., 3]."""
    t = jnp.linalg.norm(forces[..., :2], axis=-1)
    fz = forces[..., 2]
    in_contact = contact > 0
    v_cone = jnp.where(in_contact, jnp.maximum(t - mu * fz, 0.0), 0.0)
    v_cap = jnp.where(in_contact, jnp.maximum(fz - f_max, 0.0), 0.0)
    v_swing = jnp.where(in_contact, 0.0, jnp.linalg.norm(forces, axis=-1))
    return jnp.max(jnp.maximum(jnp.maximum(v_cone, v_cap), v_swing))


def solve(problem: MPCProblem, params: MPCParams, config: MPCConfig,
          warm_start: jax.Array | None = None) -> tuple[jax.Array, jax.Array, SolveInfo]:
    """Solves the MPC by FISTA with a fixed iteration count.

    Args:
      problem: the solve's data.
      params: model and cost parameters.
      config: static solver settings.
      warm_start: [N, 4, 3] initial forces (e.g. the previous solution shifted by one knot);
        default: the gravity-sharing forces.

    Returns:
      forces [N, 4, 3] (world, feasible), the predicted trajectory [N, 12] at knots 1..N, and
      ``SolveInfo``.
    """
    contact = problem.contact
    if warm_start is None:
        warm_start = reference_forces(problem, params, config)
    proj = lambda f: project_forces(f, contact, params.mu, params.f_max)  # noqa: E731
    objective = lambda f: cost(problem, params, config, f)                 # noqa: E731
    grad = jax.grad(objective)
    mask = (contact > 0)[..., None].astype(jnp.float32)

    # Largest Hessian eigenvalue on the contact subspace: power iteration on H v.
    g0 = grad(jnp.zeros_like(warm_start))
    hvp = lambda v: (grad(v) - g0) * mask                                  # noqa: E731

    def power(v, _):
        hv = hvp(v)
        return hv / jnp.maximum(jnp.linalg.norm(hv), 1e-12), None

    v0 = mask * jnp.ones_like(warm_start)
    v0 = v0 / jnp.maximum(jnp.linalg.norm(v0), 1e-12)
    v, _ = jax.lax.scan(power, v0, None, length=config.power_iterations)
    lipschitz = 1.2 * jnp.linalg.norm(hvp(v)) + 1e-6

    f0 = proj(warm_start)

    def fista(carry, _):
        f, y, tk = carry
        f_next = proj(y - grad(y) / lipschitz)
        t_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * tk**2))
        y_next = f_next + ((tk - 1.0) / t_next) * (f_next - f)
        return (f_next, y_next, t_next), None

    (forces, _, _), _ = jax.lax.scan(fista, (f0, f0, jnp.ones(())), None,
                                     length=config.iterations)
    info = SolveInfo(cost=objective(forces), initial_cost=objective(f0), lipschitz=lipschitz,
                     cone_violation=cone_violation(forces, contact, params.mu, params.f_max))
    return forces, predict(problem, params, config, forces), info
