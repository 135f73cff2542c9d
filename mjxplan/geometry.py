"""Quaternions, rotations, cross-product matrices, angle wrapping, heading frames and small
linear solves.

The one math module of mjxplan: every other module takes its rotations from here, so that no
module imports another for math only. Everything is pure JAX and written for one item (``jit`` /
``vmap`` it for batches) unless a shape says ``...``.

Conventions: quaternions are (w, x, y, z) and rotate body vectors into the world
(``quat_to_mat(q) @ v_body = v_world``); Euler angles are roll, pitch, yaw (Z-Y-X). A *heading
frame* (``to_frame``) has its origin at a point, z up (world) and x along a heading (yaw).

``rot_z`` and ``rot_z_mpc`` build the same matrix, written differently; they are kept apart on
purpose, so that their callers' traced programs (and the search results) stay bit-identical to
the code they came from (``dataset.rot_z`` and ``mpc._rot_z``).

Shape legend: ``...`` any batch dims; ``3`` xyz; ``4`` quaternion (w, x, y, z); ``[]`` a scalar.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# --------------------------------------------------------------------------------------------
# Quaternions.


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """[4] unit quaternion (w, x, y, z) -> [3, 3] rotation matrix."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_to_euler(quat: jax.Array) -> jax.Array:
    """[4] quaternion -> [3] roll, pitch, yaw (Z-Y-X convention)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product [4] of quaternions ``a`` [4] and ``b`` [4]: the rotation ``a`` after
    ``b`` (``quat_to_mat(quat_mul(a, b)) = quat_to_mat(a) @ quat_to_mat(b)``)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw])


def rotvec_to_quat(v: jax.Array) -> jax.Array:
    """[4] unit quaternion of the rotation by ``|v|`` about ``v`` [3] (the exponential map)."""
    angle = jnp.linalg.norm(v)
    axis = v / jnp.maximum(angle, 1e-12)
    return jnp.concatenate([jnp.cos(0.5 * angle)[None], jnp.sin(0.5 * angle) * axis])


def quat_to_rotvec(quat: jax.Array) -> jax.Array:
    """[3] rotation vector (axis times angle, angle in [0, pi]) of a unit quaternion [4]: the
    inverse of ``rotvec_to_quat``."""
    q = canonical_quat(quat)
    s = jnp.linalg.norm(q[1:])
    angle = 2.0 * jnp.arctan2(s, q[0])
    # angle / s -> 2 as s -> 0 (small rotations), without dividing by zero.
    return jnp.where(s > 1e-7, angle / jnp.maximum(s, 1e-12), 2.0) * q[1:]


def euler_to_quat(euler: jax.Array) -> jax.Array:
    """[3] roll, pitch, yaw (Z-Y-X convention, as ``quat_to_euler``) -> [4] unit quaternion."""
    e = jnp.eye(3, dtype=euler.dtype)
    qx, qy, qz = (rotvec_to_quat(e[i] * euler[i]) for i in range(3))
    return quat_mul(quat_mul(qz, qy), qx)


def quat_conj(quat: jax.Array) -> jax.Array:
    """[4] the inverse rotation of a unit quaternion [4]."""
    return quat * jnp.array([1.0, -1.0, -1.0, -1.0])


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """[4] quaternion of a rotation by ``yaw`` [] about z."""
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])


def canonical_quat(q: jax.Array) -> jax.Array:
    """[4] the one of ``q``, ``-q`` (the same rotation) with w >= 0."""
    return jnp.where(q[0] < 0, -q, q)


def heading_yaw(quat: jax.Array) -> jax.Array:
    """[] heading (yaw) of a base orientation quaternion [4]."""
    return quat_to_euler(quat)[2]


# --------------------------------------------------------------------------------------------
# Rotation matrices, cross products, angles.


def rot_x(a: jax.Array) -> jax.Array:
    """[3, 3] rotation by ``a`` [] about x."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def rot_y(a: jax.Array) -> jax.Array:
    """[3, 3] rotation by ``a`` [] about y."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(yaw: jax.Array) -> jax.Array:
    """[3, 3] rotation by ``yaw`` [] about z (heading frames, features, search)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z = jnp.zeros_like(c)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, z + 1]])


def rot_z_mpc(yaw: jax.Array) -> jax.Array:
    """[3, 3] rotation by ``yaw`` [] about z, as the MPC's linearized dynamics build it.

    The same matrix as ``rot_z``, written differently (its 1 is ``ones_like(yaw)`` here,
    ``z + 1`` there): merging the two would change one caller's traced program, and search
    results are to stay bit-identical across restructures. Use ``rot_z`` in new code.
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, z = jnp.ones_like(yaw), jnp.zeros_like(yaw)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def skew(v: jax.Array) -> jax.Array:
    """[..., 3] -> [..., 3, 3] cross-product matrices: skew(a) @ b = a x b."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1),
                      jnp.stack([-y, x, o], -1)], -2)


def wrap_angle(a: jax.Array) -> jax.Array:
    """[...] angles (rad) wrapped into [-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


# --------------------------------------------------------------------------------------------
# Heading frames.


def to_frame(points: jax.Array, origin: jax.Array, yaw: jax.Array) -> jax.Array:
    """World points [..., 3] -> the frame at ``origin`` [3] rotated by ``yaw`` [] about z."""
    return (points - origin) @ rot_z(yaw)


def from_frame(points: jax.Array, origin: jax.Array, yaw: jax.Array) -> jax.Array:
    """Inverse of ``to_frame``: points [..., 3] in that frame -> world [..., 3]."""
    return points @ rot_z(yaw).T + origin


# --------------------------------------------------------------------------------------------
# Small linear systems.


def solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``x`` with ``a @ x = b``: ``a`` [..., n, n], ``b`` [..., n] or [..., n, k], for small
    static ``n`` (the controller's per-step 2x2 to 6x6 systems; the work grows as n^3 in
    unrolled operations, so not for large ones).

    Gauss-Jordan elimination with partial pivoting, unrolled over rows and columns: every
    operation is elementwise on static slices (the pivot search and the row swaps included, as
    comparisons and selects), so XLA can fuse it with its neighbours: no library call, no
    loop. ``jnp.linalg.solve`` lowers to an LU library call and a pivoting loop (LAPACK and a
    while loop on a CPU; cuBLAS / cuSOLVER kernels on a GPU), which a batched rollout pays at
    every physics step. Measured (``benchmarks.terrain --sections verify``, 16 jump plans on
    randomized plants, one H200, 2026-12-25): 3.66 s a verification call against 4.50 s with
    ``jnp.linalg.solve`` in the torque layer, estimator and observer. Same accuracy class as
    LU with partial pivoting; not bit-identical to it, so a search rerun from before this
    solver came in (bbf657f) can differ in its figures' last digits, and a marginal
    candidate's verdict can flip."""
    vector = b.ndim == a.ndim - 1
    n = a.shape[-1]
    m = jnp.concatenate([a, b[..., None] if vector else b], axis=-1)     # [..., n, n + k]
    rows = [m[..., j, :] for j in range(n)]                               # n x [..., n + k]
    for i in range(n):
        # Pivot: the row j >= i with the largest |entry| in column i, moved to row i.
        best, size = jnp.full(m.shape[:-2], i), jnp.abs(rows[i][..., i])
        for j in range(i + 1, n):
            candidate = jnp.abs(rows[j][..., i])
            larger = candidate > size
            best, size = jnp.where(larger, j, best), jnp.where(larger, candidate, size)
        old_i = rows[i]
        for j in range(i + 1, n):
            picked = (best == j)[..., None]
            rows[i] = jnp.where(picked, rows[j], rows[i])
            rows[j] = jnp.where(picked, old_i, rows[j])
        # Scale row i to a unit pivot and clear column i from every other row.
        rows[i] = rows[i] / rows[i][..., i, None]
        for j in range(n):
            if j != i:
                rows[j] = rows[j] - rows[j][..., i, None] * rows[i]
    x = jnp.stack(rows, axis=-2)[..., n:]
    return x[..., 0] if vector else x
