"""Single-rigid-body MPC over ground-reaction forces.

The robot is one rigid body of mass ``m`` and (yaw-rotated) inertia ``I_w`` about its centre of
mass; the decision variables are the four feet's ground-reaction forces at ``N`` knots of
length ``dt``; the footholds (lever arms) and the contact flags are fixed by the plan. With
semi-implicit Euler per knot ``k``

    v[k+1] = v[k] + dt (sum_j c[k,j] f[k,j] / m + g + a[k])  p[k+1] = p[k] + dt v[k+1]
    w[k+1] = w[k] + dt (I_w^-1 sum_j c[k,j] (r[k,j] - pbar[k]) x f[k,j] + alpha[k])
    theta[k+1] = theta[k] + dt Rz(yaw)^T w[k+1]               (small roll and pitch)

where ``pbar`` is the reference path shifted to start at the measured COM (the moment arms are
linearised about the measured COM) and ``alpha``, ``a`` acceleration offsets given with the
problem (the controller's estimate of what its forces miss): ``x[k+1] = A x[k] + B[k] u[k] + d[k]``.
The cost is

    1/2 sum_k weight[k] |x[k] - x_ref[k]|^2_Q + 1/2 w_force sum_kj |f[k,j] - f_ref[k,j]|^2

with ``f_ref`` the forces that produce the reference acceleration, shared among the stance
feet. Constraints: each force in its friction cone ``|f_t| <= mu f_z``, ``f_z <= f_max``, zero
for a foot not in contact.

Two fixed-iteration solvers, both pure JAX (``solve`` jits and vmaps):

- ``"admm"`` (default): ADMM splitting between the dynamics and the cones. Each iteration's
  primal step is the exact (Gauss-)Newton step of the equality-constrained quadratic problem,
  computed by a Riccati recursion whose gains are factorised once per solve; the other step
  projects the forces onto their cones; the scaled dual is the accumulated constraint gap.
  Insensitive to the poor conditioning of the double-integrator chain.
- ``"fista"``: accelerated projected gradient with the exact gradient from ``jax.grad`` (the
  state is a cumulative-sum function of the forces, O(N)) and step ``1/L`` from power
  iteration. Cheap per iteration, but its first-knot force converges slowly from a cold start
  (condition numbers ~1e4), so it needs a good warm start.

State layout ``x`` [12]: roll, pitch, yaw, COM position (3), angular velocity (world, 3), COM
velocity (world, 3). Shape legend: ``N`` knots, ``4`` feet, ``3`` xyz.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from mjxplan import geometry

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
      iterations: solver iterations per solve.
      solver: "admm" or "fista".
      rho: ADMM penalty (on forces in N; scales with the force weight).
      relaxation: ADMM over-relaxation factor in (0, 2).
      power_iterations: FISTA's power-iteration steps for the step size.
      unroll: knots per loop iteration of the ADMM's Riccati sweeps over the horizon (``lax.scan``'s
        ``unroll``; the same arithmetic, fewer, longer loop iterations). Measured on a
        verification call of one jump plan (``benchmarks.terrain --sections verify
        --mpc-unroll``): unroll 25 is 1.76 times slower on the 2-core CPU (2 plans) and 2.5 %
        faster on one H200 (16 plans, 4.74 s against 4.86 s), so the default stays 1.
    """

    horizon: int = 25
    dt: float = 0.02
    iterations: int = 20
    solver: str = "admm"
    rho: float = 1e-3
    relaxation: float = 1.6
    power_iterations: int = 12
    unroll: int = 1

    def __post_init__(self):
        if self.solver not in ("admm", "fista"):
            raise ValueError(f"unknown MPC solver {self.solver!r}; expected 'admm' or 'fista'")


@struct.dataclass
class MPCProblem:
    """One solve's data (a pytree).

    Attributes:
      x0: [12] measured state.
      contact: [N, 4] fraction of each knot each foot is in stance (0 = swing).
      feet: [N, 4, 3] world position of each foot's contact point at each knot.
      x_ref: [N + 1, 12] reference state at knots 0..N (knot 0 = now).
      knot_weight: [N] multiplier of the state cost at knots 1..N.
      accel_offset: [N, 6] angular and linear acceleration the model adds at each knot to the
        forces' and gravity's (world; the controller's estimate of what its forces miss, on
        knots in contact).
    """

    x0: jax.Array
    contact: jax.Array
    feet: jax.Array
    x_ref: jax.Array
    knot_weight: jax.Array
    accel_offset: jax.Array


@struct.dataclass
class SolveInfo:
    """Diagnostics of one solve.

    Attributes:
      cost: cost of the returned forces.
      initial_cost: cost of the (projected) warm start.
      residual: ADMM primal residual |u - z| at the end (N; 0 for FISTA).
      cone_violation: largest violation of friction cone / force bounds of the returned forces
        (N; 0 up to rounding: the forces are projected).
    """

    cost: jax.Array
    initial_cost: jax.Array
    residual: jax.Array
    cone_violation: jax.Array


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
    rz = geometry.rot_z_mpc(x0[2])
    inertia_w = rz @ params.inertia @ rz.T
    inv_inertia = jnp.linalg.inv(inertia_w)
    p_lin = problem.x_ref[:-1, 3:6] - problem.x_ref[0, 3:6] + x0[3:6]       # [N, 3]
    lever = problem.feet - p_lin[:, None, :]                                 # [N, 4, 3]
    f = forces * problem.contact[..., None]
    lin_acc = (f.sum(axis=1) / params.mass + jnp.array([0.0, 0.0, -GRAVITY])
               + problem.accel_offset[:, 3:])                                # [N, 3]
    torque = jnp.cross(lever, f).sum(axis=1)                                 # [N, 3]
    ang_acc = torque @ inv_inertia.T + problem.accel_offset[:, :3]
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
    """[N, 4, 3] the forces that produce the reference COM acceleration (beside the model's
    ``accel_offset``), shared by the feet."""
    accel = ((problem.x_ref[1:, 9:12] - problem.x_ref[:-1, 9:12]) / config.dt
             - problem.accel_offset[:, 3:])
    return gravity_sharing_forces(problem.contact, params.mass, accel)


def cost(problem: MPCProblem, params: MPCParams, config: MPCConfig,
         forces: jax.Array) -> jax.Array:
    """The MPC objective of ``forces`` [N, 4, 3]."""
    x = predict(problem, params, config, forces)
    err = x - problem.x_ref[1:]
    state_cost = jnp.sum(problem.knot_weight[:, None] * params.w_state * err**2)
    f_ref = reference_forces(problem, params, config)
    force_cost = params.w_force * jnp.sum((forces - f_ref) ** 2)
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


def linear_dynamics(problem: MPCProblem, params: MPCParams,
                    config: MPCConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The per-knot affine dynamics ``x[k+1] = A x[k] + B[k] u[k] + d + e[k]`` (``u`` = forces
    [12]): ``d`` gravity's, ``e`` the acceleration offset's.

    Returns:
      A [12, 12], B [N, 12, 12], d [12], e [N, 12]; the same model as ``predict``. (Gravity
      and offset are kept apart so that a zero offset adds exact zeros: the runs from before
      the offset existed are reproduced bit for bit.)
    """
    dt = config.dt
    rz = geometry.rot_z_mpc(problem.x0[2])
    inv_inertia = jnp.linalg.inv(rz @ params.inertia @ rz.T)
    p_lin = problem.x_ref[:-1, 3:6] - problem.x_ref[0, 3:6] + problem.x0[3:6]
    lever = problem.feet - p_lin[:, None, :]                                 # [N, 4, 3]
    c = problem.contact[..., None, None]                                      # [N, 4, 1, 1]
    d_omega = dt * c * (inv_inertia @ geometry.skew(lever))                 # [N, 4, 3, 3]
    d_vel = dt * c / params.mass * jnp.eye(3)                                # [N, 4, 3, 3]
    blocks = jnp.concatenate([dt * (rz.T @ d_omega), dt * d_vel, d_omega, d_vel], axis=-2)
    b = jnp.swapaxes(blocks, 1, 2).reshape(blocks.shape[0], 12, 12)          # [N, 12, 4*3]
    eye, zero = jnp.eye(3), jnp.zeros((3, 3))
    a = jnp.block([[eye, zero, dt * rz.T, zero], [zero, eye, zero, dt * eye],
                   [zero, zero, eye, zero], [zero, zero, zero, eye]])
    g = jnp.array([0.0, 0.0, -GRAVITY])
    d = jnp.concatenate([jnp.zeros(3), dt**2 * g, jnp.zeros(3), dt * g])
    alpha, acc = problem.accel_offset[:, :3], problem.accel_offset[:, 3:]
    e = jnp.concatenate([dt**2 * alpha @ rz, dt**2 * acc, dt * alpha, dt * acc],
                        axis=-1)                                              # [N, 12]
    return a, b, d, e


def _solve_admm(problem: MPCProblem, params: MPCParams, config: MPCConfig,
                warm_start: jax.Array) -> tuple[jax.Array, jax.Array]:
    """ADMM with Riccati primal steps. Returns (forces [N, 4, 3], final primal residual)."""
    n = config.horizon
    contact = problem.contact
    a, b, d, e = linear_dynamics(problem, params, config)
    q = problem.knot_weight[:, None] * params.w_state                        # [N, 12] (knots 1..N)
    r_in = params.w_force + config.rho                                       # input Hessian diag
    u_ref = reference_forces(problem, params, config).reshape(n, 12)
    x_ref = problem.x_ref[1:]

    # Riccati factorisation, once per solve (the gains do not change across iterations).
    # The backward carry is the value function of x[k+1] without x[k+1]'s own state cost;
    # input k drives x[k+1], whose weights are q[k].
    def factor(p_hat, k_inputs):
        b_k, q_k = k_inputs
        p_next = p_hat + jnp.diag(q_k)
        quu_inv = jnp.linalg.inv(r_in * jnp.eye(12) + b_k.T @ p_next @ b_k)
        qux = b_k.T @ p_next @ a
        gain = -quu_inv @ qux
        return a.T @ p_next @ a + qux.T @ gain, (p_next, qux, gain, quu_inv)

    _, (p_seq, qux_seq, gains, quu_invs) = jax.lax.scan(factor, jnp.zeros((12, 12)), (b, q),
                                                        reverse=True, unroll=config.unroll)

    def primal(z, y):
        """Minimises the quadratic cost + rho/2 |u - (z - y)|^2 subject to the dynamics."""
        lin_u = -params.w_force * u_ref - config.rho * (z - y)              # [N, 12]

        def backward(s_hat, k_inputs):
            b_k, p_next, qux, quu_inv, lin_k, q_k, xr_k, e_k = k_inputs
            h = p_next @ d + s_hat - q_k * xr_k + p_next @ e_k
            kff = -quu_inv @ (lin_k + b_k.T @ h)
            return a.T @ h + qux.T @ kff, kff

        _, kffs = jax.lax.scan(backward, jnp.zeros(12),
                               (b, p_seq, qux_seq, quu_invs, lin_u, q, x_ref, e), reverse=True,
                               unroll=config.unroll)

        def forward(x, k_inputs):
            b_k, gain, kff, e_k = k_inputs
            u = gain @ x + kff
            return a @ x + b_k @ u + d + e_k, u

        _, u = jax.lax.scan(forward, problem.x0, (b, gains, kffs, e), unroll=config.unroll)
        return u

    proj = lambda f: project_forces(f.reshape(n, 4, 3), contact, params.mu,  # noqa: E731
                                    params.f_max).reshape(n, 12)
    z0 = proj(warm_start.reshape(n, 12))

    def iteration(carry, _):
        z, y = carry
        u = primal(z, y)
        u_relaxed = config.relaxation * u + (1.0 - config.relaxation) * z
        z_next = proj(u_relaxed + y)
        y_next = y + u_relaxed - z_next
        return (z_next, y_next), jnp.linalg.norm(u - z_next)

    (z, _), residuals = jax.lax.scan(iteration, (z0, jnp.zeros_like(z0)), None,
                                     length=config.iterations)
    return z.reshape(n, 4, 3), residuals[-1]


def _solve_fista(problem: MPCProblem, params: MPCParams, config: MPCConfig,
                 warm_start: jax.Array) -> jax.Array:
    """Accelerated projected gradient. Returns forces [N, 4, 3]."""
    contact = problem.contact
    proj = lambda f: project_forces(f, contact, params.mu, params.f_max)  # noqa: E731
    grad = jax.grad(lambda f: cost(problem, params, config, f))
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

    def fista(carry, _):
        f, y, tk = carry
        f_next = proj(y - grad(y) / lipschitz)
        t_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * tk**2))
        y_next = f_next + ((tk - 1.0) / t_next) * (f_next - f)
        return (f_next, y_next, t_next), None

    f0 = proj(warm_start)
    (forces, _, _), _ = jax.lax.scan(fista, (f0, f0, jnp.ones(())), None,
                                     length=config.iterations)
    return forces


def solve(problem: MPCProblem, params: MPCParams, config: MPCConfig,
          warm_start: jax.Array | None = None) -> tuple[jax.Array, jax.Array, SolveInfo]:
    """Solves the MPC with a fixed number of iterations of ``config.solver``.

    Args:
      problem: the solve's data.
      params: model and cost parameters.
      config: static solver settings.
      warm_start: [N, 4, 3] initial forces (e.g. the previous solution shifted by one knot);
        default: the reference forces.

    Returns:
      forces [N, 4, 3] (world, feasible), the predicted trajectory [N, 12] at knots 1..N, and
      ``SolveInfo``.
    """
    if warm_start is None:
        warm_start = reference_forces(problem, params, config)
    if config.solver == "admm":
        forces, residual = _solve_admm(problem, params, config, warm_start)
    else:
        forces, residual = _solve_fista(problem, params, config, warm_start), jnp.zeros(())
    initial = project_forces(warm_start, problem.contact, params.mu, params.f_max)
    info = SolveInfo(cost=cost(problem, params, config, forces),
                     initial_cost=cost(problem, params, config, initial), residual=residual,
                     cone_violation=cone_violation(forces, problem.contact, params.mu,
                                                   params.f_max))
    return forces, predict(problem, params, config, forces), info
