"""MCTS search: kinematic pruning rules, heuristics, hand-made terrains, CLI errors.

The verification rollouts are compiled once (one ``Planner`` for the module: ``kin`` method
without adjustment, 1 plan per call, plans of up to 2 transitions).
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from mjxplan import search as search_lib
from mjxplan import terrain as terrain_lib

CFG = search_lib.SearchConfig(method="kin", adjust=False, max_candidates=1, max_transitions=2,
                              max_iterations=200)
NOMINAL = np.array([[0.19, 0.148], [0.19, -0.148], [-0.19, 0.148], [-0.19, -0.148]])


def _grid(cols, rows, dx=0.18, dy=0.14):
    """Stones [x, y, 0, side] on a grid, index = row * cols + col, centred."""
    return [[(c - (cols - 1) / 2) * dx, (r - (rows - 1) / 2) * dy, 0.0, 0.1]
            for r in range(rows) for c in range(cols)]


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
    bad = search_lib.kinematic_mask(centers, cur, succ, NOMINAL, search_lib.SearchConfig())
    for k, name in enumerate(cases):
        rejected = {r for r, v in bad.items() if v[k]}
        if name == "ok" or name == "too_long":
            assert not rejected, (name, rejected)
        else:
            assert name in rejected, (name, rejected)
    short = search_lib.SearchConfig(max_centroid_step=0.1)
    bad = search_lib.kinematic_mask(centers, cur, succ[4:5], NOMINAL, short)
    assert bad["too_long"][0]


def test_heuristics_match_the_formulas():
    centers = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [3, 0, 0], [4, 0, 0]], float)
    succ, goal, d_max = np.array([[0, 1, 2, 3]]), np.array([1, 1, 2, 4]), 5.0
    d = np.array([1.0, 0.0, 0.0, 1.0])
    expected = 1 / (1 + np.exp(-5 * np.mean(1 - d / d_max)))
    np.testing.assert_allclose(search_lib.h_goal(centers, succ, goal, d_max), [expected])
    np.testing.assert_allclose(search_lib.h_safety(np.array([5.0])), [1 / (1 + np.exp(-1))])
    res = np.zeros((1, 4, 3))
    res[0, :, 0] = 0.01                                           # 4 cm of residual in total
    np.testing.assert_allclose(search_lib.h_accuracy(res), [1 / (1 + np.exp(-(1 / 0.04) / 5))])


def test_seed_lists_and_ranges():
    assert search_lib.parse_seeds("7") == [7]
    assert search_lib.parse_seeds("0-3") == [0, 1, 2, 3]
    assert search_lib.parse_seeds("1,4,9") == [1, 4, 9]
    for bad in ("x", "3-1", "1.5"):
        with pytest.raises(ValueError, match="--env-seed"):
            search_lib.parse_seeds(bad)


START, GOAL = [6, 2, 4, 0], [7, 3, 5, 1]


def _one_step_terrain(far: float = 0.0):
    """Two rows of 4 stones (index = row * 4 + col; row 0 right, row 1 left): the goal is
    the start moved one column ahead; ``far`` moves the last column away."""
    stones = _grid(4, 2, dy=0.30)
    for s in stones:
        if s[0] > 0.2:
            s[0] += far
    return {"schema": terrain_lib.SCHEMA, "stones": stones, "start": START, "goal": GOAL}


@pytest.fixture(scope="module")
def planner():
    return search_lib.Planner(CFG, num_stones=8)


def test_goal_one_step_away_is_found_at_once(planner):
    r = planner.search(terrain_lib.from_json(_one_step_terrain()))
    assert r.success, r
    assert r.iterations <= 3 and r.verification_rollouts == 1
    np.testing.assert_array_equal(r.plan, [GOAL])
    assert r.contact_error < 0.02


def test_kinematic_depth_counts_transitions_or_says_unreachable(planner):
    for far, depth in ((0.0, 1), (1.0, None)):
        t = terrain_lib.from_json(_one_step_terrain(far))
        centers = np.asarray(t.centers)
        nb = search_lib.neighbour_table(t, planner.reach)
        assert search_lib.kinematic_depth(nb, centers, tuple(START), tuple(GOAL),
                                          planner.nominal_xy, CFG) == depth
    assert search_lib.kinematic_depth(nb, centers, tuple(GOAL), tuple(GOAL),
                                      planner.nominal_xy, CFG) == 0


def test_unreachable_goal_ends_without_a_plan(planner):
    r = planner.search(terrain_lib.from_json(_one_step_terrain(far=1.0)))
    assert not r.success and r.plan is None and r.verification_rollouts == 0
    assert r.iterations <= CFG.max_iterations


def test_verification_budget_ends_the_search(planner):
    """The goal's new stones raised 15 cm: every candidate fails verification (8 of them
    within the iteration budget, uncapped); a budget of 2 rollouts ends the search after 2."""
    t = _one_step_terrain()
    for i in set(GOAL) - set(START):
        t["stones"][i][2] = 0.15
    r = planner.variant(max_rollouts=2).search(terrain_lib.from_json(t))
    assert not r.success and r.verification_rollouts == 2, r
    assert r.iterations < CFG.max_iterations


def test_search_many_matches_one_by_one(planner):
    """Lock-step searches with batched verification across terrains give the one-by-one
    results (plan found where it exists, none where the goal is out of reach), with more
    terrains than run at once (2: the next takes a finished one's place), a smaller batch for
    the last round (1) and a variant per terrain."""
    near, far = (terrain_lib.from_json(_one_step_terrain(f)) for f in (0.0, 1.0))
    for size in (2, 1):
        planner.compile_many(near, size)
    other = planner.variant(max_iterations=150)
    seen = []
    many = planner.search_many([near, far, near, near], on_result=lambda i, r: seen.append(i),
                               variants=[planner, other, other, planner])
    assert sorted(seen) == [0, 1, 2, 3]
    for r in (many[0], many[2], many[3]):
        assert r.success and r.verification_rollouts == 1
        np.testing.assert_array_equal(r.plan, [GOAL])
        assert r.contact_error < 0.02
    assert not many[1].success and many[1].verification_rollouts == 0
    with pytest.raises(ValueError, match="variant"):
        planner.search_many([near], variants=[search_lib.Planner(CFG)])


def test_variant_shares_compiled_functions(planner):
    near = terrain_lib.from_json(_one_step_terrain())
    planner.compile(near)
    before = planner.compile_seconds
    v = planner.variant(max_iterations=50, ucb_c=0.1)
    assert v.config.max_iterations == 50 and planner.config.max_iterations == 200
    r = v.search(near)
    assert r.success and planner.compile_seconds == before == v.compile_seconds
    with pytest.raises(ValueError, match="cannot change gait"):
        planner.variant(gait="trot")
    with pytest.raises(ValueError, match="needs a planner built with networks"):
        planner.variant(method="dyn")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mjxplan.search", *args], capture_output=True,
                          text=True)


def test_cli_exit_status_1_when_no_plan(tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps(_one_step_terrain(far=1.0)))
    r = _cli("--terrain", str(path), "--method", "kin", "--no-adjust", "--max-iterations", "50",
             "--out", str(tmp_path / "o"), "--no-picture")
    assert r.returncode == 1, r.stderr
    assert "no plan found" in r.stdout


@pytest.mark.parametrize("content,expect", [
    ("{broken", "not valid JSON"),
    (json.dumps({**_one_step_terrain(), "present": [True] * 7 + [False]}),
     "'goal' stone 7 is not present"),
])
def test_cli_bad_terrain_file_one_line_error(tmp_path, content, expect):
    path = tmp_path / "t.json"
    path.write_text(content)
    r = _cli("--terrain", str(path), "--method", "kin", "--no-adjust", "--out", str(tmp_path))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


@pytest.mark.parametrize("args,expect", [
    (["--env-seed", "abc"], "--env-seed"),
    (["--gait", "gallop"], "unknown gait"),
    (["--method", "magic"], "unknown method"),
    (["--size-ratio", "3"], "out of range"),
    (["--env-seed", "0-1", "--video", "v.gif"], "single environment"),
    (["--video", "v.mp4"], "GIF"),
    (["--batch-envs", "0"], "--batch-envs"),
    (["--max-rollouts", "x"], "--max-rollouts"),
])
def test_cli_bad_arguments_one_line_error(tmp_path, args, expect):
    r = _cli(*args, "--out", str(tmp_path), "--no-adjust")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr
