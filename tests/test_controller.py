"""Gait schedule, MPC, torque layer and closed-loop rollouts on flat ground.

The batched MJX rollout is compiled once for the module (jump gait, 4 plans x 3 transitions)
and shared by the tests that need it.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import controller as ctrl
from mjxplan import estimator
from mjxplan import gait as gait_lib
from mjxplan import geometry
from mjxplan import mpc
from mjxplan import mujoco_c
from mjxplan import robot as robot_lib
from mjxplan import rollout

N_TRANSITIONS = 3


# ------------------------------------------------------------------------------------------
# Gait schedule.


def test_jump_schedule():
    g = gait_lib.JUMP
    ph = gait_lib.foot_phase(g, jnp.array([0.1, 0.3, 0.55, 2.0]), 3)
    np.testing.assert_array_equal(ph.in_stance[0], [True] * 4)      # first stance
    np.testing.assert_array_equal(ph.foothold[0], [0] * 4)
    np.testing.assert_array_equal(ph.in_stance[1], [False] * 4)     # flight of cycle 0
    np.testing.assert_array_equal(ph.foothold[1], [1] * 4)
    np.testing.assert_allclose(ph.swing_progress[1], (0.3 - 0.2) / 0.3, atol=1e-6)
    np.testing.assert_array_equal(ph.foothold[2], [1] * 4)          # stance on target 1
    np.testing.assert_array_equal(ph.in_stance[3], [True] * 4)      # settle phase
    np.testing.assert_array_equal(ph.foothold[3], [3] * 4)


def test_trot_schedule_moves_diagonal_pairs_half_a_period_apart():
    g = gait_lib.TROT
    t = jnp.array([0.2, 0.6])                                       # phases 0.27, 0.8
    ph = gait_lib.foot_phase(g, t, 2)
    np.testing.assert_array_equal(ph.in_stance[0], [True, False, False, True])
    np.testing.assert_array_equal(ph.in_stance[1], [False, True, True, False])
    np.testing.assert_array_equal(ph.foothold[1], [1, 1, 1, 1])


def test_unknown_gait_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown gait 'gallop'"):
        gait_lib.get("gallop")


def test_swing_trajectory_ends_at_rest_on_target():
    start, end = jnp.zeros(3), jnp.array([0.15, 0.02, 0.01])
    p0, v0 = gait_lib.swing_trajectory(start, end, jnp.asarray(0.0), 0.3, 0.055)
    p1, v1 = gait_lib.swing_trajectory(start, end, jnp.asarray(1.0), 0.3, 0.055)
    pm, _ = gait_lib.swing_trajectory(start, end, jnp.asarray(0.5), 0.3, 0.055)
    np.testing.assert_allclose(p0, start, atol=1e-7)
    np.testing.assert_allclose(p1, end, atol=1e-7)
    np.testing.assert_allclose(v0, 0.0, atol=1e-6)
    np.testing.assert_allclose(v1, 0.0, atol=1e-6)
    assert float(pm[2]) == pytest.approx(0.005 + 0.055, abs=1e-6)


# ------------------------------------------------------------------------------------------
# MPC.


def test_force_projection():
    mu, fmax = 0.5, 100.0
    f = jnp.array([[1.0, 0.0, 10.0],        # inside: unchanged
                   [0.0, 0.0, -5.0],        # pulling (polar cone): zero
                   [10.0, 0.0, 10.0],       # outside: onto the surface
                   [0.0, 0.0, 500.0]])      # above the cap
    out = np.asarray(mpc.project_forces(f, jnp.ones(4), mu, fmax))
    np.testing.assert_allclose(out[0], f[0])
    np.testing.assert_allclose(out[1], 0.0)
    assert np.hypot(*out[2, :2]) == pytest.approx(mu * out[2, 2], rel=1e-5)
    np.testing.assert_allclose(out[3], [0.0, 0.0, fmax])
    swing = np.asarray(mpc.project_forces(f, jnp.zeros(4), mu, fmax))
    np.testing.assert_allclose(swing, 0.0)


@pytest.fixture(scope="module")
def standing(go2):
    """Controller settings, parameters, state and a controller state of a standing robot."""
    cfg = ctrl.default_config("trot")
    params = ctrl.default_params(go2)
    d = rollout.init_data(go2, robot_lib.settle_qpos(go2))
    rs = rollout.robot_state(go2, d)
    feet = ctrl.contact_points(params, rs)
    cs = ctrl.init(cfg, params, rs, jnp.broadcast_to(feet, (2, 4, 3)))
    return cfg, params, rs, cs


def test_standing_solve_carries_the_weight_inside_the_cone(go2, standing):
    cfg, params, rs, cs = standing
    # Put the COM exactly at its reference, so that the solve only has to hold it there.
    lift = ctrl.mpc_problem(cfg, params, cs, rs).x_ref[0, 3:6] - rs.com
    problem = ctrl.mpc_problem(cfg, params, cs, rs.replace(pos=rs.pos + lift, com=rs.com + lift))
    # From plain user code: jit(vmap(solve)) over a batch of two problems; the second expects
    # its forces to miss 1.5 m/s^2 of upward acceleration (mpc.MPCProblem.accel_offset).
    short = problem.replace(accel_offset=jnp.broadcast_to(
        jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.5]), problem.accel_offset.shape))
    batch = jax.tree.map(lambda x, y: jnp.stack([x, y]), problem, short)
    solve = jax.jit(jax.vmap(lambda p: mpc.solve(p, params.mpc, cfg.mpc)))
    forces, traj, info = solve(batch)
    assert forces.shape == (2, cfg.mpc.horizon, 4, 3)
    assert traj.shape == (2, cfg.mpc.horizon, 12)
    f0 = np.asarray(forces[0, 0])
    weight = go2.mass * mpc.GRAVITY
    print(f"\nstanding: sum f_z = {f0[:, 2].sum():.1f} N, m g = {weight:.1f} N")
    assert f0[:, 2].sum() == pytest.approx(weight, rel=0.05)
    assert np.abs(f0[:, :2].sum(axis=0)).max() < 0.05 * weight
    assert np.all(np.hypot(f0[:, 0], f0[:, 1]) <= 0.5 * f0[:, 2] + 1e-3)
    assert float(info.cone_violation.max()) < 1e-3
    assert float(info.cost[0]) <= float(info.initial_cost[0]) + 1e-6
    lifted = float(forces[1, 0, :, 2].sum())
    assert lifted == pytest.approx(go2.mass * (mpc.GRAVITY + 1.5), rel=0.05)


def test_flight_swing_turns_the_feet_heights_with_the_trunk_and_keeps_a_leg_floor(go2):
    """In flight, the feet's heights relative to the base turn with a rolled trunk (no
    extension on one side and retraction on the other); the end of the swing is aimed back at
    the ground, and a base fallen short of its arc keeps the legs ``flight_leg_floor`` long."""
    params = ctrl.default_params(go2)
    rs = rollout.robot_state(go2, rollout.init_data(go2, robot_lib.settle_qpos(go2)))
    feet = ctrl.contact_points(params, rs)
    up = jnp.array([0.0, 0.0, 1.0]) * params.foot_radius
    start_rel = feet + up - rs.pos
    roll = 0.1
    rolled = rs.replace(quat=jnp.asarray(geometry.rotvec_to_quat(jnp.array([roll, 0.0, 0.0]))))
    lateral = np.asarray(start_rel[:, 1])                               # FL, FR, RL, RR

    def heights(config, state, step):
        cs = ctrl.init(config, params, rs, jnp.broadcast_to(feet, (2, 4, 3)))
        cs = cs.replace(step=jnp.asarray(step, jnp.int32))
        phase = gait_lib.foot_phase(config.gait, step * config.physics_dt, 2)
        pos, _ = ctrl.flight_swing(config, params, cs, state, phase, feet + up, start_rel,
                                   jnp.zeros((4, 3)))
        return np.asarray(pos[:, 2] - state.pos[2])

    on = ctrl.default_config("jump")
    off = ctrl.default_config("jump", flight_follow_tilt=False, flight_leg_floor=0.0)
    just_up, about_down = 105, 249                                      # flight progress 0.03, 0.99
    turned = heights(on, rolled, just_up) - heights(off, rolled, just_up)
    np.testing.assert_allclose(turned, roll * lateral, atol=2e-3)
    # Aimed back: at touch-down the feet meet the ground under a still-rolled trunk.
    np.testing.assert_allclose(heights(on, rolled, about_down), heights(off, rolled, about_down),
                               atol=2e-3)
    # A base 10 cm below its arc: the legs end 0.22 m long rather than pulled up by 10 cm.
    low = rs.replace(pos=rs.pos - jnp.array([0.0, 0.0, 0.1]))
    assert np.all(heights(off, low, about_down) > -0.2)
    np.testing.assert_allclose(heights(on, low, about_down), -on.flight_leg_floor, atol=3e-3)


def test_admm_matches_a_long_fista_solve(standing):
    """Both solvers reach the same optimum on a problem where the robot is 5 cm too high."""
    import dataclasses
    cfg, params, rs, cs = standing
    high = rs.replace(pos=rs.pos + jnp.array([0.0, 0.0, 0.05]),
                      com=rs.com + jnp.array([0.0, 0.0, 0.05]))
    problem = ctrl.mpc_problem(cfg, params, cs, high)
    admm = dataclasses.replace(cfg.mpc, solver="admm", iterations=20)
    fista = dataclasses.replace(cfg.mpc, solver="fista", iterations=3000)
    f_a, _, info_a = jax.jit(lambda p: mpc.solve(p, params.mpc, admm))(problem)
    f_f, _, info_f = jax.jit(lambda p: mpc.solve(p, params.mpc, fista))(problem)
    print(f"\ncost admm(20) {float(info_a.cost):.4f}, fista(3000) {float(info_f.cost):.4f}")
    assert float(info_a.cost) <= 1.001 * float(info_f.cost)
    np.testing.assert_allclose(np.asarray(f_a[0]), np.asarray(f_f[0]), atol=0.5)
    assert float(f_a[0, :, 2].sum()) < 0.9 * params.mpc.mass * mpc.GRAVITY   # lets it sink


def test_unrolled_riccati_sweeps_give_the_same_forces(standing):
    """``MPCConfig.unroll`` changes the loop structure only: the same forces to float32
    rounding, with a horizon the unroll does not divide too."""
    import dataclasses
    cfg, params, rs, cs = standing
    problem = ctrl.mpc_problem(cfg, params, cs, rs)
    solve = lambda c: jax.jit(lambda p: mpc.solve(p, params.mpc, c)[0])(problem)  # noqa: E731
    base = np.asarray(solve(cfg.mpc))
    for unroll in (4, cfg.mpc.horizon):
        forces = np.asarray(solve(dataclasses.replace(cfg.mpc, unroll=unroll)))
        np.testing.assert_allclose(forces, base, atol=1e-3 * np.abs(base).max())


# ------------------------------------------------------------------------------------------
# Closed-loop rollouts (jump gait, compiled once).


@pytest.fixture(scope="module")
def jump_setup(go2):
    # The ideal plant's sensors are exact: the base-state filter is told so (off), which makes
    # this today's controller (the filter's own tests: tests/test_estimator.py).
    # Its flight swing is the one of the stored run too (the guards of ``ctrl.flight_swing``,
    # made for lossy plants, off).
    config = rollout.default_rollout_config(
        "jump", estimator=estimator.EstimatorConfig(enabled=False), flight_follow_tilt=False,
        flight_leg_floor=0.0)
    params = ctrl.default_params(go2)
    feet = np.asarray(rollout.start_feet(go2, params))
    # From plain user code: jit(vmap(rollout)) over plans.
    run = jax.jit(jax.vmap(lambda plan: rollout.rollout(go2, config, params, plan)))
    return config, params, feet, run


def _forward_plan(feet, step, n=N_TRANSITIONS):
    return np.stack([feet + np.array([step * (i + 1), 0.0, 0.0]) for i in range(n)])


@pytest.fixture(scope="module")
def mixed_batch(jump_setup):
    """One feasible plan beside three impossible ones, in one batch."""
    config, params, feet, run = jump_setup
    good = _forward_plan(feet, 0.12)
    far = good.copy()
    far[1] += np.array([1.0, 0.0, 0.0])                  # a 1 m jump in transition 1
    under = good.copy()
    under[1, 0, 2] = -0.2                                # a foot target 20 cm under the ground
    nan = good.copy()
    nan[1, 2] = np.nan                                   # NaN targets
    plans = jnp.asarray(np.stack([good, far, under, nan]), jnp.float32)
    return plans, jax.block_until_ready(run(plans))


def test_batched_rollout_walks_the_feasible_plan(mixed_batch):
    plans, tr = mixed_batch
    assert tr.success.shape == (4, N_TRANSITIONS)
    assert bool(tr.success[0].all())
    err = np.asarray(tr.contact_error[0])
    print(f"\nfeasible jump plan: contact error mean {err.mean() * 100:.2f} cm")
    assert err.mean() < 0.015
    # The robot moved forward with its feet.
    moved = float(tr.state_after.pos[0, -1, 0] - tr.state_before.pos[0, 0, 0])
    assert moved == pytest.approx(N_TRANSITIONS * 0.12, abs=0.05)


def test_impossible_plans_fail_flagged_with_finite_outputs(mixed_batch):
    _, tr = mixed_batch
    for leaf in jax.tree.leaves(tr):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=np.float64)))
    success = np.asarray(tr.success)
    for b, name in ((1, "1 m jump"), (2, "target under the ground"), (3, "NaN target")):
        assert success[b, 0], f"{name}: the transition before it should still succeed"
        assert not success[b, 1], f"{name}: not flagged as failed"
    # A foot aimed 20 cm under the ground cannot get there: its error is the missing depth.
    assert float(tr.achieved[2, 1, 0, 2]) > -0.05


def test_mujoco_c_agrees_with_mjx(go2, jump_setup, mixed_batch):
    """The step-at-a-time controller drives MuJoCo C through the same 3-transition plan."""
    config, params, _, _ = jump_setup
    plans, tr = mixed_batch
    c_tr = mujoco_c.rollout_mujoco(go2, config, params, np.asarray(plans[0]))
    np.testing.assert_array_equal(np.asarray(c_tr.success), np.asarray(tr.success[0]))
    diff = np.abs(np.asarray(c_tr.achieved) - np.asarray(tr.achieved[0])).max()
    print(f"\nMuJoCo C vs MJX achieved contacts: max difference {diff * 100:.2f} cm")
    assert diff < 0.03


IDEAL_RUN = Path(__file__).parent / "data" / "ideal_jump_trajectory.npz"


def test_ideal_plant_reproduces_the_stored_trajectory(mixed_batch):
    """The feasible plan's base and feet, cycle by cycle, close to the run stored
    (``tests/data/ideal_jump_trajectory.npz``) before the plant became separate from the
    controller's model: the ideal plant is today's robot (with the controller's base filter
    off, as for exact sensors, and the flight swing of that run).

    Tolerances, from the float32 noise of this closed loop, measured on a 2-core CPU (jax
    0.10.2): the same plan run alone, twice in a batch, or beside the three impossible plans
    (compiled for other batch sizes) moves the base by 0.9-1.1e-4 m and the feet by at most
    1.6e-5 m from each other; a 1e-6 m shift of the plan moves the base by 1.2e-4 m. Hence 1 mm
    for the base and 0.1 mm for the feet. Real changes exceed them: the base filter on moves
    the base by 9.5 mm (feet 0.25 mm), the flight-swing guards on move the feet by 3.1 mm."""
    plans, tr = mixed_batch
    ref = np.load(IDEAL_RUN, allow_pickle=False)
    np.testing.assert_allclose(np.asarray(plans[0]), ref["plan"], atol=1e-6)
    for name, got, atol in (("base_before", tr.state_before.pos[0], 1e-3),
                            ("base_after", tr.state_after.pos[0], 1e-3),
                            ("feet_before", tr.feet_before[0], 1e-4),
                            ("achieved", tr.achieved[0], 1e-4)):
        np.testing.assert_allclose(np.asarray(got), ref[name], atol=atol, err_msg=name)
