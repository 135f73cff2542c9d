"""Batched verification of plans on stepping stones (``mjxplan.verify``).

The batched ``verify`` is compiled once for the module (jump gait, 4 plans of 4 transitions,
one terrain per plan) and serves every constructed case.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
