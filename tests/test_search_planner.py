"""The planner (``mjxplan.search.planner``): searches with MJX verification on hand-made
terrains, lock-step batches, budgets, and the learned path on the shipped checkpoints.

One planner serves the module: the jump with learned target adjustment on the shipped
predictor, 1 plan per call, plans of up to 2 transitions, its verification compiled once;
``kin`` and ``dyn`` searches share it (the method is a search setting). The lock-step test
compiles one batch of 2 (the slow one a second, of 1).
"""

import numpy as np
import pytest
from hand_terrains import GOAL, START, one_step_terrain

from mjxplan import terrain as terrain_lib
from mjxplan.search import Planner, PlannerConfig, SearchConfig

PLANNER = PlannerConfig(gait="jump", adjust=True, max_candidates=1, max_transitions=2)
KIN = SearchConfig(method="kin", max_iterations=200)


@pytest.fixture(scope="module")
def planner():
    return Planner(PLANNER, num_stones=8)


def test_goal_one_step_away_is_found_at_once(planner):
    r = planner.search(terrain_lib.from_json(one_step_terrain()), KIN)
    assert r.success, r
    assert r.iterations <= 3 and r.verification_rollouts == 1
    np.testing.assert_array_equal(r.plan, [GOAL])
    assert r.contact_error < 0.02


def test_unreachable_goal_ends_without_a_plan(planner):
    r = planner.search(terrain_lib.from_json(one_step_terrain(far=1.0)), KIN)
    assert not r.success and r.plan is None and r.verification_rollouts == 0
    assert r.iterations <= KIN.max_iterations


def test_verification_budget_ends_the_search(planner):
    """The goal's new stones raised 15 cm: every candidate fails verification (8 of them
    within the iteration budget, uncapped); a budget of 2 rollouts ends the search after 2."""
    t = one_step_terrain()
    for i in set(GOAL) - set(START):
        t["stones"][i][2] = 0.15
    r = planner.search(terrain_lib.from_json(t), SearchConfig(method="kin", max_iterations=200,
                                                              max_rollouts=2))
    assert not r.success and r.verification_rollouts == 2, r
    assert r.iterations < KIN.max_iterations


def test_reach_pruning_keeps_the_successors_that_can_still_reach_the_goal(planner):
    """Paper envelope, plans of up to 2 transitions: with reach pruning the root keeps only the
    successors one transition from the goal (the same plan, a smaller tree); on a terrain
    whose goal is out of reach the root has none and the search ends at once."""
    near, far = (terrain_lib.from_json(one_step_terrain(f)) for f in (0.0, 1.0))
    runs = {prune: planner.search(near, SearchConfig(method="kin", kinematics="paper",
                                                     max_iterations=200,
                                                     reach_pruning=prune))
            for prune in (True, False)}
    for r in runs.values():
        assert r.success, r
        np.testing.assert_array_equal(r.plan, [GOAL])
    assert 1 < runs[True].tree_size < runs[False].tree_size
    r = planner.search(far, SearchConfig(method="kin", kinematics="paper", max_iterations=200))
    assert not r.success and r.iterations <= 2 and r.tree_size == 1


def _check_lock_step(planner, sizes):
    near, far = (terrain_lib.from_json(one_step_terrain(f)) for f in (0.0, 1.0))
    for size in sizes:
        planner.compile_many(near, size)
    other = SearchConfig(method="kin", max_iterations=150)
    seen = []
    many = planner.search_many([near, far, near, near], [KIN, other, other, KIN],
                               on_result=lambda i, r: seen.append(i))
    assert sorted(seen) == [0, 1, 2, 3]
    for r in (many[0], many[2], many[3]):
        assert r.success and r.verification_rollouts == 1
        np.testing.assert_array_equal(r.plan, [GOAL])
        assert r.contact_error < 0.02
    assert not many[1].success and many[1].verification_rollouts == 0
    with pytest.raises(ValueError, match="one config per terrain"):
        planner.search_many([near, far], [KIN])
    assert planner.search_many([], KIN) == []


def test_search_many_matches_one_by_one(planner):
    """Lock-step searches with batched verification across terrains give the one-by-one
    results (plan found where it exists, none where the goal is out of reach), with more
    terrains than run at once (2: the next takes a finished one's place), the last round's
    single search padded to the compiled batch of 2, and a config per terrain."""
    _check_lock_step(planner, (2,))


def test_search_many_without_overlap_gives_the_same_results(planner):
    """With no search run while a call is in flight (``overlap=False``, a timing option) the
    lock step gives the same plans, iterations and rollouts, and runs no chunk during a call."""
    near, far = (terrain_lib.from_json(one_step_terrain(f)) for f in (0.0, 1.0))
    planner.compile_many(near, 2)
    other = SearchConfig(method="kin", max_iterations=150)
    terrains, configs = [near, far, near], [KIN, other, KIN]
    runs = {}
    for overlap in (True, False):
        before = planner.lock_step_stats["overlapped_chunks"]
        runs[overlap] = planner.search_many(terrains, configs, overlap=overlap)
        if not overlap:
            assert planner.lock_step_stats["overlapped_chunks"] == before
    for a, b in zip(runs[True], runs[False]):
        assert (a.success, a.iterations, a.verification_rollouts) == \
            (b.success, b.iterations, b.verification_rollouts)
        np.testing.assert_array_equal(a.plan, b.plan)


@pytest.mark.slow
def test_search_many_takes_the_smallest_compiled_batch(planner):
    """As above with batches of 2 and 1 compiled: the last round runs in the batch of 1."""
    _check_lock_step(planner, (2, 1))
    assert sorted(planner._verify_many) == [1, 2]


def test_search_configs_share_the_compiled_functions(planner):
    near = terrain_lib.from_json(one_step_terrain())
    planner.compile(near)
    before = planner.compile_seconds
    r = planner.search(near, SearchConfig(method="kin", max_iterations=50, ucb_c=0.1))
    assert r.success and planner.compile_seconds == before


def test_learned_search_with_adjustment_on_the_shipped_checkpoints(planner):
    """``dyn`` pruning and learned target adjustment (jump classifier and predictor as
    shipped) find and verify the one-step plan; the learned scoring pruned nothing it
    needed."""
    r = planner.search(terrain_lib.from_json(one_step_terrain()),
                       SearchConfig(method="dyn", alpha=0.2, beta=0.4, max_iterations=100))
    assert r.success, r
    np.testing.assert_array_equal(r.plan, [GOAL])
    assert r.contact_error < 0.02
    assert planner.classifier is not None and planner.residual_fn is not None


def test_configs_check_their_values():
    with pytest.raises(ValueError, match="unknown method"):
        SearchConfig(method="magic")
    with pytest.raises(ValueError, match="gait"):
        PlannerConfig(gait="gallop")
    with pytest.raises(ValueError, match="max_candidates"):
        PlannerConfig(max_candidates=0)
    with pytest.raises(ValueError, match="iterations_per_round"):
        SearchConfig(iterations_per_round=0)
