"""Successors and kinematic pruning (``mjxplan.search.kinematics``)."""

import numpy as np
import pytest
from hand_terrains import GOAL, START, one_step_terrain

from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib
from mjxplan.search import kinematics

NOMINAL = np.array([[0.19, 0.148], [0.19, -0.148], [-0.19, 0.148], [-0.19, -0.148]])
def test_kinematic_rules_each_reject_their_case():
    centers = np.array([[0.19, 0.15, 0], [0.19, -0.15, 0], [-0.19, 0.15, 0], [-0.19, -0.15, 0],
                        [0.37, 0.15, 0], [0.37, -0.15, 0], [-0.01, 0.15, 0], [-0.01, -0.15, 0],
                        [0.9, 0.15, 0]], float)
    cur = np.array([0, 1, 2, 3])
    cases = {
        "ok": [4, 5, 6, 7],                 # all feet one column ahead
        "shared_stone": [0, 0, 2, 3],
        "crossing": [1, 0, 2, 3],           # FL and FR swapped
        "stance": [8, 1, 2, 3],             # FL far ahead of its nominal place
        "too_long": [4, 5, 6, 7],           # tested with a shorter limit below
        "no_move": [0, 1, 2, 3],
    }
    succ = np.array(list(cases.values()))
    bad = kinematics.kinematic_mask(centers, cur, succ, NOMINAL, kinematics.KinematicLimits())
    for k, name in enumerate(cases):
        rejected = {r for r, v in bad.items() if v[k]}
        if name == "ok" or name == "too_long":
            assert not rejected, (name, rejected)
        else:
            assert name in rejected, (name, rejected)
    short = kinematics.KinematicLimits(max_centroid_step=0.1)
    bad = kinematics.kinematic_mask(centers, cur, succ[4:5], NOMINAL, short)
    assert bad["too_long"][0]


@pytest.fixture(scope="module")
def robot():
    return robot_lib.load(num_stones=8)


def test_kinematic_depth_counts_transitions_or_says_unreachable(robot):
    for far, depth in ((0.0, 1), (1.0, None)):
        graph = kinematics.KinematicGraph(robot, terrain_lib.from_json(one_step_terrain(far)),
                                          kinematics.KinematicLimits())
        assert kinematics.kinematic_depth(graph.successors, tuple(START), tuple(GOAL), 2) == depth
    assert kinematics.kinematic_depth(graph.successors, tuple(GOAL), tuple(GOAL), 2) == 0


def test_successors_are_cached_and_feasible(robot):
    t = terrain_lib.from_json(one_step_terrain())
    graph = kinematics.KinematicGraph(robot, t, kinematics.KinematicLimits())
    succ = graph.successors(tuple(START))
    assert graph.successors(tuple(START)) is succ
    assert any(tuple(s) == tuple(GOAL) for s in succ)
    bad = kinematics.kinematic_mask(graph.centers, np.asarray(START), succ, graph.nominal_xy,
                                    graph.limits)
    assert not np.any(np.stack(list(bad.values())))


def test_pad_plan_stands_on_the_last_stones():
    plan = np.array([[1, 2, 3, 4], [5, 6, 7, 8]])
    np.testing.assert_array_equal(kinematics.pad_plan(plan, 3), [[1, 2, 3, 4], [5, 6, 7, 8],
                                                                 [5, 6, 7, 8]])
    np.testing.assert_array_equal(kinematics.pad_plan(plan, 1), plan[:1])
