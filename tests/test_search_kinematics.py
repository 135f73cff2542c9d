"""Successors and kinematic pruning (``mjxplan.search.kinematics``)."""

import dataclasses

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


# --------------------------------------------------------------------------------------------
# The paper envelope (``--kinematics paper``), one rule at a time on hand-made stones.

# The nominal stance (0-3) and stones one rule each puts the feet on.
PAPER_STONES = np.array([
    [0.19, 0.15, 0], [0.19, -0.15, 0], [-0.19, 0.15, 0], [-0.19, -0.15, 0],     # 0-3 FL FR RL RR
    [0.43, 0.15, 0.10],                       # 4: FL + (0.24, 0, 0.10): 0.26 m in 3-D
    [0.19, 0.39, np.sqrt(0.28 ** 2 - 0.24 ** 2)],   # 5: FL + (0, 0.24, 0.144): 0.28 m in 3-D
    [-0.19, 0.0, 0],                          # 6: between the rear feet
    [0.19, 0.02, 0], [0.19, -0.02, 0],        # 7, 8: a 4 cm wide front stance
    [0.43, 0.15, 0],                          # 9: FL 0.24 m ahead of its nominal place
    [0.19, -0.05, 0], [0.19, 0.05, 0],        # 10, 11: FL right of FR, 0.20 m steps
    [-0.05, 0.15, 0], [0.05, 0.15, 0],        # 12, 13: FL behind RL, 0.24 m steps
])
CURRENT = np.array([0, 1, 2, 3])


def _rejected(limits, *states):
    bad = kinematics.kinematic_mask(PAPER_STONES, CURRENT, np.array(states), NOMINAL, limits)
    return [{r for r, v in bad.items() if v[k]} for k in range(len(states))]


def test_paper_step_is_3d_and_below_0269():
    """A foot's step counts in 3-D, height included: 0.26 m goes, 0.28 m does not (both 0.24 m
    in xy, which the compact envelope's xy reach of 0.34 m would take)."""
    paper = kinematics.KinematicLimits.paper()
    assert paper.max_step == 0.269
    np.testing.assert_allclose(np.linalg.norm(PAPER_STONES[[4, 5]] - PAPER_STONES[0], axis=-1),
                               [0.26, 0.28])
    assert _rejected(paper, [4, 1, 2, 3], [5, 1, 2, 3]) == [set(), {"too_far"}]


def test_paper_max_step_is_the_papers_reach(robot):
    """0.269 m = 0.55 x the straight-leg foot's distance from the base origin (0.489 m)."""
    import jax.numpy as jnp
    feet = np.asarray(robot_lib.forward_kinematics(robot.kin, jnp.zeros((4, 3))))
    assert 0.55 * np.linalg.norm(feet, axis=-1).max() == pytest.approx(0.269, abs=5e-4)


def test_shared_stone_paper_accepts_and_compact_rejects():
    both_rear_on_6 = [0, 1, 6, 6]
    assert _rejected(kinematics.KinematicLimits.paper(), both_rear_on_6) == [set()]
    assert "shared_stone" in _rejected(kinematics.KinematicLimits(), both_rear_on_6)[0]


def test_paper_crossing_legs_by_the_segment_test():
    """FL right of FR: the side segments FL-RL and FR-RR cross; FL behind RL: the front FL-FR
    and rear RL-RR cross. Every step is short, so only the crossing test rejects."""
    paper = kinematics.KinematicLimits.paper()
    assert _rejected(paper, [10, 11, 2, 3], [12, 1, 13, 3]) == [{"crossing"}, {"crossing"}]
    p = lambda *xy: np.array([xy], float)
    cross = kinematics.segments_cross
    assert cross(p(0, 0), p(1, 1), p(0, 1), p(1, 0))[0]                 # an X
    assert not cross(p(0, 0), p(1, 0), p(0, 1), p(1, 1))[0]             # parallel
    assert not cross(p(0, 0), p(1, 1), p(1, 1), p(2, 0))[0]             # a shared end
    assert not cross(p(0, 0), p(0, 0), p(-1, 0), p(1, 0))[0]            # a point on a segment


def test_stances_compact_rejects_and_paper_accepts():
    """The paper prunes nothing but reach and crossing: a 4 cm wide stance and a foot 0.24 m
    ahead of its nominal place are fine there, and the state itself is no successor."""
    narrow, ahead = [7, 8, 2, 3], [9, 1, 2, 3]
    assert _rejected(kinematics.KinematicLimits.paper(), narrow, ahead, [0, 1, 2, 3]) == [
        set(), set(), {"no_move"}]
    compact = _rejected(kinematics.KinematicLimits(), narrow, ahead)
    assert "crossing" in compact[0] and "stance" in compact[1], compact


def _paper_terrain(stones, start=(0, 1, 2, 3), goal=(4, 1, 2, 3), present=None):
    doc = {"schema": terrain_lib.SCHEMA, "stones": [[*map(float, s), 0.05] for s in stones],
           "start": list(start), "goal": list(goal)}
    if present is not None:
        doc["present"] = present
    return terrain_lib.from_json(doc)


def test_paper_graph_successors(robot):
    graph = kinematics.KinematicGraph(robot, _paper_terrain(PAPER_STONES[:7]),
                                      kinematics.KinematicLimits.paper())
    succ = {tuple(int(i) for i in s) for s in graph.successors((0, 1, 2, 3))}
    assert (4, 1, 2, 3) in succ and (0, 1, 6, 6) in succ and (0, 1, 2, 3) not in succ
    assert not any(5 in s for s in succ)                     # 0.28 m from FL, farther from all


def test_paper_depth_matches_the_breadth_first_search(robot):
    """``KinematicGraph.depth`` (all states at once) against the state-by-state BFS."""
    rng = np.random.default_rng(0)
    grid = [[c * 0.18, (r - 1) * 0.25, rng.uniform(-0.03, 0.03)] for r in range(3)
            for c in range(4)]                                  # index = row * 4 + col
    gap = [[x + 0.1 * (x > 0.2), y, z] for x, y, z in grid]     # columns 1-2: 0.28 m apart
    start, goal = (9, 1, 8, 0), (11, 3, 10, 2)                  # two columns ahead
    cases = [(grid, None), (grid, [True] * 5 + [False] * 3 + [True] * 4), (gap, None)]
    depths = []
    for stones, present in cases:
        t = _paper_terrain(stones, start, goal, present)
        graph = kinematics.KinematicGraph(robot, t, kinematics.KinematicLimits.paper())
        assert graph.dense
        for max_depth in (1, 2, 3):
            bfs = kinematics.kinematic_depth(graph.successors, start, goal, max_depth)
            assert graph.depth(start, goal, max_depth) == bfs
            depths.append(bfs)
    assert depths == [None, 2, 2, None, 2, 2, None, None, None], depths


def test_goal_distance_matches_the_breadth_first_search_from_each_state(robot):
    """``GoalDistance`` (backwards from the goal, all states at once) against the forward BFS
    from each state one and two transitions from the start, and the goal's own."""
    rng = np.random.default_rng(1)
    grid = [[c * 0.18, (r - 1) * 0.25, rng.uniform(-0.03, 0.03)] for r in range(3)
            for c in range(4)]
    start, goal = (9, 1, 8, 0), (11, 3, 10, 2)
    t = _paper_terrain(grid, start, goal, None)
    graph = kinematics.KinematicGraph(robot, t, kinematics.KinematicLimits.paper())
    table = graph.goal_distance(goal, 3)
    assert graph.goal_distance(goal, 3) is table
    first = graph.successors(start)
    second = graph.successors(tuple(int(i) for i in first[len(first) // 2]))
    picks = [first[k] for k in rng.choice(len(first), 6, replace=False)]
    picks += [second[k] for k in rng.choice(len(second), 6, replace=False)]
    states = sorted({start, goal} | {tuple(int(i) for i in s) for s in picks})
    got = table(np.asarray(states))
    want = [kinematics.kinematic_depth(graph.successors, s, goal, 3) for s in states]
    assert [int(g) for g in got] == [4 if w is None else w for w in want]
    assert 0 in got and len(set(got.tolist())) >= 3          # the goal, nearer and farther states
    absent = np.array([[0, 1, 2, 7]])
    t2 = _paper_terrain(grid, start, goal, [True] * 7 + [False] + [True] * 4)
    g2 = kinematics.KinematicGraph(robot, t2, kinematics.KinematicLimits.paper())
    assert g2.goal_distance(goal, 3)(absent)[0] == 4            # a stone that is not there


def test_envelopes_by_name_and_one_line_errors(capsys):
    from mjxplan.search import SearchConfig
    from mjxplan.search.__main__ import main
    assert kinematics.KinematicLimits() == kinematics.KinematicLimits.named("compact")
    assert dataclasses.astuple(kinematics.KinematicLimits())[2:] == (0.80, 0.16, 0.08, 0.20, 0.35)
    sc = SearchConfig(kinematics="paper")
    assert sc.kinematics == kinematics.KinematicLimits.paper() and sc.kinematics_name == "paper"
    for make in (lambda: kinematics.KinematicLimits.named("wide"),
                 lambda: kinematics.KinematicLimits(kinematics="wide"),
                 lambda: SearchConfig(kinematics="wide")):
        with pytest.raises(ValueError, match=r"^unknown kinematics 'wide'; expected one of "
                                             r"paper, compact$"):
            make()
    with pytest.raises(ValueError, match="reach_factor applies to the compact kinematics only"):
        kinematics.KinematicLimits(kinematics="paper", reach_factor=0.9)
    with pytest.raises(ValueError, match="max_step applies to the paper kinematics only"):
        kinematics.KinematicLimits(max_step=0.3)
    assert main(["--kinematics", "wide", "--method", "kin"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown kinematics 'wide'" in err[0], err
