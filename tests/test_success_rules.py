"""The failure rules of DESIGN.md §3b on hand-made cases, without full rollouts: a hip resting
on a stone edge is a collision (one MJX forward pass in a stone world, and MuJoCo C), a foot
sliding 3 cm in stance fails its transition (``rollout.transition_outcome``), a tilt of 0.6 rad
is a fall (``rollout.is_fallen``), and the goal must be held at three checks one gait period
apart (``verify.goal_held`` / ``verify.plan_outcome``)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxplan import mujoco_c
from mjxplan import robot as robot_lib
from mjxplan import rollout
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib

G = mujoco.mjtObj.mjOBJ_GEOM
NON_FOOT = {"trunk", "head"} | {f"{leg}_{part}" for leg in robot_lib.LEGS
                                for part in ("hip", "thigh", "shank")}


@pytest.fixture(scope="module")
def stones():
    return robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)


def _names(m, geoms):
    return {mujoco.mj_id2name(m, G, int(g)) for g in geoms}


# ------------------------------------------------------------------------------------------
# Collision geoms.


@pytest.mark.parametrize("num_stones", [0, 35])
def test_every_non_foot_collision_geom_counts_and_weighs_nothing(num_stones):
    """``body_collision_geoms`` is every robot geom that can touch the world except the feet:
    trunk, head, hips, thighs, shanks; on stones all but the trunk meet the stones too. The
    new geoms carry no mass: the robot weighs what the brief says."""
    r = robot_lib.load(num_stones=num_stones)
    m = r.mj_model
    assert _names(m, r.ids.body_collision_geoms) == NON_FOOT
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    colliding = {g for g in robot_geoms if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == set(r.ids.body_collision_geoms) | set(r.ids.foot_geom)
    assert float(m.body_subtreemass[r.ids.base_body]) == pytest.approx(15.2066, abs=1e-4)
    if num_stones:
        meets_stones = {mujoco.mj_id2name(m, G, g) for g in colliding
                        if m.geom_conaffinity[g] & robot_lib.STONE_CONTYPE}
        assert meets_stones == (NON_FOOT - {"trunk"}) | {f"{leg}_foot" for leg in robot_lib.LEGS}


def _hip_on_edge(robot, terrain, depth):
    """``terrain`` with one spare stone moved under the FL hip capsule: its edge under the
    capsule's lowest line, its top ``depth`` above that line (negative: below), clear of the
    trunk and the FL leg (stone y from 5 to 11 cm off the base axis; the capsule spans 3.6-16.8
    cm, the trunk ends at 4.7 cm, the FL leg starts at 12 cm)."""
    qpos, _ = terrain_lib.start_qpos(robot, terrain)
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, np.float64)
    mujoco.mj_kinematics(m, d)
    hip = mujoco.mj_name2id(m, G, "FL_hip")
    centre, radius = d.geom_xpos[hip], m.geom_size[hip, 0]
    used = set(np.asarray(terrain.start).tolist()) | set(np.asarray(terrain.goal).tolist())
    spare = next(i for i in range(terrain.num_stones) if i not in used)
    side = 0.06
    top = centre[2] - radius + depth
    centers = terrain.centers.at[spare].set(jnp.asarray([centre[0], centre[1] - 0.0215, top]))
    return terrain.replace(centers=centers, sides=terrain.sides.at[spare].set(side),
                           present=terrain.present.at[spare].set(True)), qpos, spare


def test_a_hip_resting_on_a_stone_edge_is_a_collision(stones):
    """The robot standing on its start stones with a stone's edge 3 mm into the FL hip
    capsule (35-stone world: the broad phase keeps the pair): a collision by the FL hip alone
    in MJX and in MuJoCo C; the same stone 5 mm under the hip: no collision."""
    base = terrain_lib.from_seed(0)
    touch, qpos, spare = _hip_on_edge(stones, base, 0.003)
    clear, _, _ = _hip_on_edge(stones, base, -0.005)
    both = jax.tree.map(lambda *x: jnp.stack(x), touch, clear)

    def judge(t):
        d = rollout.init_data(stones, qpos, model=terrain_lib.world_model(stones, t))
        body = stones.ids.body_collision_geoms
        return rollout.body_collision(stones, d), rollout.geom_touching(stones, d, body)

    collided, touching = jax.device_get(jax.jit(jax.vmap(judge))(both))
    body = stones.ids.body_collision_geoms
    assert collided.tolist() == [True, False]
    assert _names(stones.mj_model, body[touching[0]]) == {"FL_hip"}

    for t, expect in ((touch, True), (clear, False)):          # the same in MuJoCo C
        m = mujoco_c.terrain_mj_model(stones, t)
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(qpos, np.float64)
        mujoco.mj_forward(m, d)
        pairs = {frozenset(_names(m, (c.geom1, c.geom2))) for c in d.contact[:d.ncon]
                 if c.dist < 0}
        assert (frozenset({"FL_hip", f"stone_{spare}"}) in pairs) == expect, pairs
        assert not any(p & (NON_FOOT - {"FL_hip"}) for p in pairs), pairs


# ------------------------------------------------------------------------------------------
# Slip, tilt.


def _outcome(config, lifted_shift):
    """``transition_outcome`` of three perfect transitions, one foot (transition 1, RL)
    moved by ``lifted_shift`` [3] between its achieved contact and its lift-off."""
    targets = jnp.asarray(np.arange(3)[:, None, None] * np.array([0.15, 0.0, 0.0])
                          + np.array([[0.19, 0.14, 0], [0.19, -0.14, 0], [-0.19, 0.14, 0],
                                      [-0.19, -0.14, 0]]), jnp.float32)
    lifted = targets.at[1, 2].add(jnp.asarray(lifted_shift, jnp.float32))
    cycles = 3 + config.settle_cycles
    no = jnp.zeros(cycles, bool)
    return rollout.transition_outcome(config, targets, targets, lifted, no, no, no,
                                      jnp.zeros(3, bool))


def test_a_foot_sliding_3_cm_in_stance_fails_its_transition():
    config = rollout.default_rollout_config("jump")
    err, slip, collision, fallen, nonfinite, success = _outcome(config, [0.03, 0.0, 0.0])
    assert float(slip[1, 2]) == pytest.approx(0.03, abs=1e-6)
    assert np.asarray(success).tolist() == [True, False, True]
    assert not np.asarray(collision | fallen | nonfinite).any()
    np.testing.assert_allclose(np.asarray(err), 0.0, atol=1e-7)
    # 1.5 cm (diagonal, with a vertical drop that is not slip) is within the 2 cm rule.
    *_, success = _outcome(config, [0.0106, 0.0106, -0.05])
    assert np.asarray(success).all()
    # The threshold is the config's.
    *_, success = _outcome(dataclasses.replace(config, max_slip=0.04), [0.03, 0.0, 0.0])
    assert np.asarray(success).all()


def _tilted(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def test_a_tilt_of_0_6_rad_is_a_fall():
    config = rollout.default_rollout_config("jump")
    horizontal = ([1, 0, 0], [0, 1, 0], [1, -1, 0])
    cases = ([(_tilted(a, 0.6), 0.27, True) for a in horizontal]          # tilted 0.6: fall
             + [(_tilted(a, 0.4), 0.27, False) for a in horizontal]       # 0.4: standing
             + [(_tilted([0, 0, 1], 1.2), 0.27, False),                    # yaw is no tilt
                (_tilted([0, 1, 0], 0.0), 0.10, True)])                   # too low
    quats = jnp.asarray(np.stack([q for q, _, _ in cases]), jnp.float32)
    pos = jnp.asarray([[0.0, 0.0, z] for _, z, _ in cases], jnp.float32)
    stand = jnp.zeros(len(cases))
    got = jax.jit(jax.vmap(lambda p, q, s: rollout.is_fallen(config, p, q, s)))(pos, quats, stand)
    assert np.asarray(got).tolist() == [f for _, _, f in cases]


# ------------------------------------------------------------------------------------------
# The goal held for three checks.


def _two_row_terrain():
    """Eight 9.8 cm stones, one per foot (FL, FR, RL, RR) at the start and 18 cm ahead at
    the goal."""
    feet = np.array([[0.19, 0.07], [0.19, -0.07], [-0.19, 0.07], [-0.19, -0.07]])
    centers = np.concatenate([np.c_[feet + [dx, 0.0], np.zeros(4)] for dx in (0.0, 0.18)])
    return terrain_lib.Terrain(centers=jnp.asarray(centers, jnp.float32),
                               sides=jnp.full(8, 0.098, jnp.float32),
                               present=jnp.ones(8, bool), start=jnp.arange(4),
                               goal=jnp.arange(4, 8), ground=jnp.asarray(-0.2, jnp.float32))


def _settle(terrain, moves=None, ok=(True, True, True)):
    """Settle records: the feet on the goal stones at three checks, ``moves`` {check: (foot,
    [dx, dy])} shifting a foot at one check."""
    feet = np.repeat(np.asarray(terrain.centers[terrain.goal])[None], 3, axis=0)
    for k, (j, d) in (moves or {}).items():
        feet[k, j, :2] += d
    return jnp.asarray(feet, jnp.float32), jnp.asarray(ok)


def test_the_goal_must_be_held_at_three_consecutive_checks():
    config = verify_lib.default_verify_config("jump")
    assert config.goal_checks == 3 and config.rollout.settle_cycles >= 3
    t = _two_row_terrain()
    held = lambda feet, ok: bool(verify_lib.goal_held(config, t, feet, ok))  # noqa: E731
    assert held(*_settle(t))
    assert held(*_settle(t, {2: (0, [0.02, 0.0])}))                   # still on the top face
    assert not held(*_settle(t, {1: (0, [0.06, 0.0])}))               # off at the second check
    assert not held(*_settle(t, {2: (3, [0.0, -0.06])}))              # off at the third
    assert not held(*_settle(t, ok=(True, True, False)))              # fell after the 2nd
    with pytest.raises(ValueError, match="2 settle records for 3 goal checks"):
        verify_lib.goal_held(config, t, *(x[:2] for x in _settle(t)))
    one = rollout.default_rollout_config("jump")                      # settle_cycles 1
    with pytest.raises(ValueError, match="settle_cycles >= goal_checks"):
        verify_lib.VerifyConfig(rollout=one)


def _records(terrain, settle_feet, settle_ok):
    """A hand-made rollout record of the one-transition plan start -> goal, every transition
    successful and landed (state fields left empty: the plan test does not read them)."""
    goal = terrain.centers[terrain.goal][None]
    f = jnp.zeros((1,), bool)
    return rollout.Transitions(
        state_before=None, state_after=None, feet_before=terrain.centers[terrain.start][None],
        targets=goal, commanded=goal, achieved=goal, contact_error=jnp.zeros((1, 4)),
        slip=jnp.zeros((1, 4)), collision=f, fallen=f, nonfinite=f, success=~f,
        peak_torque_ratio=jnp.zeros((1, 4, 3)), reset=f, active=~f,
        settle_feet=settle_feet, settle_ok=settle_ok)


def test_plan_success_needs_the_goal_held():
    """``plan_outcome`` (what ``verify_one`` applies to its rollout): with every transition
    successful and landed on the goal, the plan succeeds only if the goal is held."""
    config = verify_lib.default_verify_config("jump")
    t = _two_row_terrain()
    good = verify_lib.plan_outcome(config, t, _records(t, *_settle(t)))
    assert bool(good.success) and bool(good.on_goal) and bool(good.landed.all())
    walked_off = verify_lib.plan_outcome(config, t, _records(t, *_settle(t, {2: (1, [0.07, 0])})))
    assert bool(walked_off.landed.all()) and not bool(walked_off.on_goal)
    assert not bool(walked_off.success)
    no_settle = _records(t, None, None)
    with pytest.raises(ValueError, match="settle records"):
        verify_lib.plan_outcome(config, t, no_settle)
