"""Batched verification of plans on stepping stones (``mjxplan.verify``).

The batched ``verify`` is compiled once for the module (jump gait, 4 plans of 4 transitions,
one terrain per plan) and serves every constructed case.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import controller as ctrl
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib


@pytest.fixture(scope="module")
def stones_robot():
    return robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)


@pytest.fixture(scope="module")
def constructed(stones_robot):
    """Four (terrain, plan) cases verified in one batched call: the straight plan; a foot
    aimed between stones; a 10 cm step down that drives the front-left shank into the edge
    of the stone it came from; a plan that stops one column short of the goal."""
    seed = next(s for s in range(200)
                if terrain_lib.straight_plan(terrain_lib.from_seed(s)) is not None)
    t = terrain_lib.from_seed(seed)
    stones = terrain_lib.straight_plan(t)
    good = np.asarray(terrain_lib.stone_footholds(t, jnp.asarray(stones)))
    between = good.copy()
    between[1, 0, 0] += 0.09                                  # FL into the gap ahead
    low = np.asarray(t.centers).copy()
    low[stones[0, 0], 2] -= 0.10                              # FL's first stone 10 cm down
    t_low = t.replace(centers=jnp.asarray(low))
    step_down = np.asarray(terrain_lib.stone_footholds(t_low, jnp.asarray(stones)))
    short = good.copy()
    short[-1] = short[-2]
    terrains = jax.tree.map(lambda *x: jnp.stack(x), t, t, t_low, t)
    cfg = verify_lib.default_verify_config("jump")
    v = verify_lib.verify(stones_robot, terrains, np.stack([good, between, step_down, short]),
                          cfg)
    return jax.tree.map(np.asarray, v)


def test_verify_accepts_the_straight_plan(constructed):
    v = constructed
    assert v.success[0] and v.on_goal[0] and v.landed[0].all()
    assert v.contact_error[0] < 0.02


def test_verify_rejects_a_foot_between_stones(constructed):
    v = constructed
    assert not v.success[1]
    assert not v.landed[1][1]                                 # caught at that transition


def test_verify_rejects_a_shank_driven_into_a_stone_edge(constructed):
    v = constructed
    assert not v.success[2]
    assert v.transitions.collision[2].any()


def test_verify_rejects_a_plan_that_ends_off_the_goal(constructed):
    v = constructed
    assert not v.success[3] and not v.on_goal[3]
    assert v.transitions.success[3].all() and v.landed[3].all()


#: A robot the controller does not know, and much worse than the nominal one: 30 % heavier
#: with a 4 kg payload, half the motor torque, feet on ice-like friction 0.15.
HEAVY_WEAK_SLIPPERY = plant_lib.PlantRanges(mass_scale=(1.3, 1.3), payload=(4.0, 4.0),
                                            torque_scale=(0.5, 0.5), friction=(0.15, 0.15))


def test_robust_verification_rejects_a_plan_that_fails_on_one_of_its_plants(constructed,
                                                                           stones_robot):
    """The straight plan the ideal plant accepts (``constructed``), verified on the nominal
    plant and a heavy, weak, slippery one in one call: it fails on the second, so robust
    verification (all plants) rejects it, and it succeeded on half its plants."""
    assert constructed.success[0]                                   # ideal: accepted
    seed = next(s for s in range(200)
                if terrain_lib.straight_plan(terrain_lib.from_seed(s)) is not None)
    t = terrain_lib.from_seed(seed)
    plan = terrain_lib.stone_footholds(t, jnp.asarray(terrain_lib.straight_plan(t)))
    plants, keys = verify_lib.verification_plants(stones_robot, 2, "nominal",
                                                  ranges=HEAVY_WEAK_SLIPPERY)
    assert float(plants.payload[1]) == 4.0 and float(plants.payload[0]) == 0.0
    fn = verify_lib.make_robust_verify_fn(stones_robot, verify_lib.default_verify_config("jump"),
                                          2)
    v = fn(ctrl.default_params(stones_robot), t, plan[None], jnp.asarray(plan.shape[0]),
           plants, keys)
    assert v.success.shape == (1,) and not bool(v.success[0])
    assert float(v.plant_success[0]) == 0.5                    # the nominal plant passed it


def test_robust_verdict_and_quorum():
    """Candidate c on plant j at c * k + j; passes on ``quorum`` successes."""
    ok = jnp.asarray([True, True, True, False, False, True, False, False, False])
    v = verify_lib.Verification(success=ok, landed=jnp.zeros((9, 2), bool),
                                on_goal=ok, contact_error=jnp.arange(9.0), transitions=None)
    all3, two = verify_lib.robust(v, 3), verify_lib.robust(v, 3, quorum=2)
    np.testing.assert_array_equal(all3.success, [True, False, False])
    np.testing.assert_array_equal(two.success, [True, False, False])
    np.testing.assert_array_equal(verify_lib.robust(v, 3, quorum=1).success, [True, True, False])
    # the first plant required: candidate 1 passed only on its third plant
    np.testing.assert_array_equal(verify_lib.robust(v, 3, quorum=1, require_first=True).success,
                                  [True, False, False])
    np.testing.assert_allclose(all3.plant_success, [1, 1 / 3, 0])
    np.testing.assert_array_equal(all3.contact_error, [0, 3, 6])        # the first plant's


def test_default_quorum_is_three_quarters_rounded_up():
    """Robust verification's default quorum (the planner's too): 1 of 1, 6 of 8, 12 of 16."""
    from mjxplan.search import PlannerConfig
    assert [verify_lib.default_quorum(k) for k in (1, 2, 3, 8, 16)] == [1, 2, 3, 6, 12]
    assert verify_lib.check_plants("nominal", 8, None) == 6
    assert verify_lib.check_plants("nominal", 8, 8) == 8
    assert PlannerConfig(plants=16).quorum == 12
    assert PlannerConfig(plants=16, plant_quorum=16).quorum == 16


@pytest.mark.parametrize("first,k,quorum,expect", [
    ("nominal", 0, None, "at least one plant"),
    ("nominal", 4, 5, "between 1 and the 4 plants"),
    ("ideal", 4, None, "the ideal plant"),
    ("perfect", 1, None, "unknown plant"),
])
def test_bad_plant_settings_are_one_line_errors(first, k, quorum, expect):
    with pytest.raises(ValueError) as err:
        verify_lib.check_plants(first, k, quorum)
    assert expect in str(err.value) and "\n" not in str(err.value)
