"""MuJoCo C on stepping stones (``mujoco_c.terrain_mj_model``, ``rollout_mujoco(terrain=)``,
``verify_mujoco``) against the MJX stone world of the same terrain and plant.

The cheap tests check the compiled C scene (stones, floor, plant, contacts) and a short C
rollout on stones; the MJX comparison of a whole stone plan is ``slow`` (its MJX compilation
takes minutes on a CPU).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxplan import controller as ctrl
from mjxplan import mujoco_c
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib

SEED, RATIO = 6, 0.7          # a generated terrain with a straight reference plan


@pytest.fixture(scope="module")
def stones():
    return robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)


@pytest.fixture(scope="module")
def terrain():
    return terrain_lib.from_seed(SEED, RATIO)


def _contacts(m, d):
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
    return {frozenset((name(c.geom1), name(c.geom2))) for c in d.contact[:d.ncon] if c.dist < 0}


def test_terrain_model_is_the_mjx_stone_world(stones, terrain):
    """Stones, floor and plant fields of the C model are those of the MJX world model of the
    same terrain and plant; geom ids are the robot's."""
    plant = plant_lib.nominal(stones)
    m = mujoco_c.terrain_mj_model(stones, terrain, plant)
    mx = plant_lib.scene_model(stones, plant, terrain_lib.world_model(
        stones, terrain, plant_lib.base_model(stones, plant)))
    ids = stones.ids.stone_geoms
    present = np.asarray(terrain.present)
    assert not present.all()                                        # parked stones too
    for field in ("geom_pos", "geom_size"):
        np.testing.assert_allclose(getattr(m, field)[ids], np.asarray(getattr(mx, field))[ids],
                                   atol=1e-7, err_msg=field)
    top = m.geom_pos[ids, 2] + m.geom_size[ids, 2]
    np.testing.assert_allclose(top[present], np.asarray(terrain.centers)[present, 2], atol=1e-6)
    assert m.geom_pos[stones.ids.floor_geom, 2] == pytest.approx(float(terrain.ground))
    for field in mujoco_c.PLANT_FIELDS:
        np.testing.assert_allclose(getattr(m, field), np.asarray(getattr(mx, field)),
                                   rtol=1e-6, err_msg=field)
    assert m.dof_damping[stones.ids.joint_dof].min() == pytest.approx(2.0)
    for field in ("geom_contype", "geom_conaffinity", "geom_bodyid", "geom_type"):
        np.testing.assert_array_equal(getattr(m, field), getattr(stones.mj_model, field))


def test_feet_and_shanks_touch_the_stones_in_c(stones, terrain):
    """Standing on the start stones, each foot touches its start stone and nothing else
    touches; lowered 8 cm, the shanks touch the stones too (a collision for the success
    test, as in MJX), and the ground is still 20 cm below."""
    m = mujoco_c.terrain_mj_model(stones, terrain)
    qpos, _ = terrain_lib.start_qpos(stones, terrain)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, np.float64)
    d.qpos[2] -= 0.003                                               # 3 mm into the tops
    mujoco.mj_forward(m, d)
    start = np.asarray(terrain.start)
    expect = {frozenset((f"{leg}_foot", f"stone_{s}")) for leg, s in zip(robot_lib.LEGS, start)}
    assert _contacts(m, d) == expect
    d.qpos[2] -= 0.08
    mujoco.mj_forward(m, d)
    touching = _contacts(m, d)
    shank_stone = {p for p in touching if any(g.endswith("_shank") for g in p)
                   and any(g.startswith("stone_") for g in p)}
    assert shank_stone, touching
    body = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in stones.ids.body_collision_geoms}
    assert all(p & body for p in shank_stone)
    assert not any("floor" in p for p in touching)


def test_terrain_model_refuses_a_scene_without_its_stones_or_a_batch(go2, stones, terrain):
    with pytest.raises(ValueError, match="scene has 0 stones, the terrain 35") as e:
        mujoco_c.terrain_mj_model(go2, terrain)
    assert "\n" not in str(e.value)
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), terrain)
    with pytest.raises(ValueError, match="takes one terrain"):
        mujoco_c.terrain_mj_model(stones, batch)


def test_rollout_on_stones_in_c(stones, terrain):
    """A short C rollout on the stones (trot, nominal plant): stepping onto the next stones
    of the straight plan succeeds, every foot lands on its target stone's top (not on a
    floor at z = 0, nor 20 cm down), no collision; the settle records hold the feet standing
    there at every goal check, which is not the goal."""
    cfg = verify_lib.default_verify_config("trot")
    params = ctrl.default_params(stones)
    plan = terrain_lib.straight_plan(terrain)[:1]                    # one transition
    targets = np.asarray(terrain_lib.stone_footholds(terrain, jnp.asarray(plan)))
    v = mujoco_c.verify_mujoco(stones, cfg, params, terrain, targets,
                               plant=plant_lib.nominal(stones))
    tr = v.transitions
    assert bool(tr.success[0]) and bool(v.landed[0]) and not bool(tr.collision[0])
    tops = np.asarray(terrain.centers)[plan[0], 2]
    np.testing.assert_allclose(np.asarray(tr.achieved)[0, :, 2], tops, atol=0.005)
    assert float(tr.contact_error.max()) < 0.03
    assert tr.settle_feet.shape == (cfg.goal_checks, 4, 3) and bool(tr.settle_ok.all())
    np.testing.assert_allclose(np.asarray(tr.settle_feet), np.asarray(tr.achieved)[[0] * 3],
                               atol=0.01)
    assert not bool(v.on_goal) and not bool(v.success)               # the goal is 4 columns on


@pytest.mark.slow
def test_stone_plan_agrees_with_mjx(stones, terrain):
    """The straight reference plan, nominal plant, trot: MJX's ``verify_one`` and
    ``verify_mujoco`` both accept it, every transition's success and every goal check is the
    same, contact errors and the feet at the goal checks agree within 0.5 cm."""
    cfg = verify_lib.default_verify_config("trot")
    params = ctrl.default_params(stones)
    plant = plant_lib.nominal(stones)
    plan = np.asarray(terrain_lib.stone_footholds(
        terrain, jnp.asarray(terrain_lib.straight_plan(terrain))))
    v = jax.jit(lambda p: verify_lib.verify_one(stones, cfg, params, terrain, p,
                                                plant=plant))(jnp.asarray(plan))
    c = mujoco_c.verify_mujoco(stones, cfg, params, terrain, plan, plant=plant)
    assert bool(v.success), "MJX no longer accepts the reference plan: pick another"
    assert bool(c.success) == bool(v.success) and bool(c.on_goal) == bool(v.on_goal)
    for field in ("success", "collision", "fallen"):
        np.testing.assert_array_equal(np.asarray(getattr(c.transitions, field)),
                                      np.asarray(getattr(v.transitions, field)), err_msg=field)
    np.testing.assert_array_equal(np.asarray(c.transitions.settle_ok),
                                  np.asarray(v.transitions.settle_ok))
    diff = np.abs(np.asarray(c.transitions.contact_error)
                  - np.asarray(v.transitions.contact_error))
    settle = np.abs(np.asarray(c.transitions.settle_feet)
                    - np.asarray(v.transitions.settle_feet)).max()
    print(f"\nMuJoCo C vs MJX on stones: contact error difference max {100 * diff.max():.3f} "
          f"cm, mean {100 * diff.mean():.3f} cm; feet at the goal checks {100 * settle:.3f} cm")
    assert diff.max() <= 0.005
    assert settle <= 0.005
