"""Quaternions, rotations, cross products and heading frames (``mjxplan.geometry``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import geometry


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_quat_to_mat_of_known_rotations():
    s = np.sqrt(0.5)
    # 90 degrees about z: x -> y, y -> -x.
    np.testing.assert_allclose(geometry.quat_to_mat(jnp.array([s, 0.0, 0.0, s])),
                               [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    # 90 degrees about x: y -> z, z -> -y.
    np.testing.assert_allclose(geometry.quat_to_mat(jnp.array([s, s, 0.0, 0.0])),
                               [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-6)
    np.testing.assert_allclose(geometry.quat_to_mat(jnp.array([1.0, 0.0, 0.0, 0.0])), np.eye(3))


def test_quat_to_mat_matches_axis_rotations():
    a = 0.7
    for axis, rot in ((1, geometry.rot_x), (2, geometry.rot_y), (3, geometry.rot_z)):
        q = np.zeros(4, np.float32)
        q[0], q[axis] = np.cos(a / 2), np.sin(a / 2)
        np.testing.assert_allclose(geometry.quat_to_mat(jnp.asarray(q)), rot(jnp.float32(a)),
                                   atol=1e-6)


def test_quat_mul_composes_rotations():
    qs = _random_quats(20)
    for a, b in zip(qs[:10], qs[10:]):
        composed = geometry.quat_to_mat(geometry.quat_mul(jnp.asarray(a), jnp.asarray(b)))
        np.testing.assert_allclose(
            composed, geometry.quat_to_mat(jnp.asarray(a)) @ geometry.quat_to_mat(jnp.asarray(b)),
            atol=1e-5)


def test_quat_to_euler_round_trip():
    roll, pitch, yaw = 0.3, -0.4, 2.5
    q = geometry.quat_mul(geometry.yaw_quat(jnp.float32(yaw)), geometry.quat_mul(
        jnp.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0], jnp.float32),
        jnp.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0], jnp.float32)))
    np.testing.assert_allclose(geometry.quat_to_euler(q), [roll, pitch, yaw], atol=1e-5)


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.0, 3.0])
def test_heading_yaw_of_yaw_only_quaternion(yaw):
    q = geometry.yaw_quat(jnp.float32(yaw))
    np.testing.assert_allclose(geometry.heading_yaw(q), yaw, atol=1e-6)
    # The same rotation written with w < 0 has the same heading, and its canonical form is q.
    assert float(q[0]) > 0
    np.testing.assert_allclose(geometry.heading_yaw(-q), yaw, atol=1e-6)
    np.testing.assert_array_equal(geometry.canonical_quat(-q), q)
    np.testing.assert_array_equal(geometry.canonical_quat(q), q)


def test_rotations_are_orthonormal_with_det_one():
    for a in (-2.5, -0.3, 0.0, 1.1, 3.0):
        a = jnp.float32(a)
        for r in (geometry.rot_x(a), geometry.rot_y(a), geometry.rot_z(a),
                  geometry.rot_z_mpc(a)):
            r = np.asarray(r)
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
        # The MPC's rot_z is the same matrix, only written differently (see its docstring).
        np.testing.assert_array_equal(geometry.rot_z_mpc(a), geometry.rot_z(a))


def test_rot_x_and_rot_y_turn_the_right_way():
    a = jnp.float32(np.pi / 2)
    np.testing.assert_allclose(geometry.rot_x(a) @ jnp.array([0.0, 1.0, 0.0]), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(geometry.rot_y(a) @ jnp.array([0.0, 0.0, 1.0]), [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(geometry.rot_z(a) @ jnp.array([1.0, 0.0, 0.0]), [0, 1, 0], atol=1e-6)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 5, 3)).astype(np.float32)
    got = np.einsum("nij,nj->ni", np.asarray(geometry.skew(jnp.asarray(a))), b)
    np.testing.assert_allclose(got, np.cross(a, b), atol=1e-5)
    assert geometry.skew(jnp.zeros((2, 7, 3))).shape == (2, 7, 3, 3)


def test_wrap_angle():
    a = jnp.array([0.0, 3.0, 3.5, -3.5, 7.0, -20.0])
    w = np.asarray(geometry.wrap_angle(a))
    assert np.all(np.abs(w) <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(np.asarray(a)), atol=1e-5)
    np.testing.assert_allclose(np.sin(w), np.sin(np.asarray(a)), atol=1e-5)
    np.testing.assert_allclose(w[:2], [0.0, 3.0], atol=1e-6)


def test_to_frame_and_from_frame_round_trip():
    rng = np.random.default_rng(2)
    points = jnp.asarray(rng.normal(size=(6, 4, 3)), jnp.float32)
    origin = jnp.array([0.5, -1.0, 0.2])
    yaw = jnp.float32(1.3)
    local = geometry.to_frame(points, origin, yaw)
    np.testing.assert_allclose(geometry.from_frame(local, origin, yaw), points, atol=1e-5)
    # The frame's x axis is the heading: a point 1 m ahead of the origin is at x = 1.
    ahead = origin + jnp.array([jnp.cos(yaw), jnp.sin(yaw), 0.0])
    np.testing.assert_allclose(geometry.to_frame(ahead, origin, yaw), [1, 0, 0], atol=1e-6)
    # Distances are kept.
    np.testing.assert_allclose(jnp.linalg.norm(local - local[:1], axis=-1),
                               jnp.linalg.norm(points - points[:1], axis=-1), atol=1e-5)


def test_functions_jit_and_vmap():
    qs = jnp.asarray(_random_quats(8))
    mats = jax.jit(jax.vmap(geometry.quat_to_mat))(qs)
    assert mats.shape == (8, 3, 3)
    yaws = jax.vmap(geometry.heading_yaw)(qs)
    assert yaws.shape == (8,)


@pytest.mark.parametrize("n", [2, 3, 6, 12])
def test_solve_matches_float64_reference(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(5, n, n)).astype(np.float32)
    b = rng.normal(size=(5, n, 4)).astype(np.float32)
    ref = np.linalg.solve(a.astype(np.float64), b.astype(np.float64))
    scale = np.abs(ref).max()
    x = np.asarray(jax.jit(geometry.solve)(a, b))                  # batch dims and k columns
    assert np.abs(x - ref).max() <= 1e-4 * scale
    v = np.asarray(jax.vmap(geometry.solve)(a, b[..., 0]))          # one right-hand side
    assert v.shape == (5, n)
    assert np.abs(v - ref[..., 0]).max() <= 1e-4 * scale


def test_solve_pivots_on_zero_and_tiny_diagonals():
    # Without row swaps the first has a zero pivot and the second loses every digit.
    np.testing.assert_allclose(geometry.solve(jnp.array([[0.0, 1.0], [1.0, 0.0]]),
                                              jnp.array([2.0, 3.0])), [3.0, 2.0])
    a = jnp.array([[1e-8, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    np.testing.assert_allclose(geometry.solve(a, jnp.array([1.0, 2.0, 4.0])),
                               np.linalg.solve(np.asarray(a, np.float64), [1.0, 2.0, 4.0]),
                               rtol=1e-5)
