"""The MCTS steps and loop (``mjxplan.search.tree``) on hand-made trees and terrains, with a
rule in place of the MJX verification (fast and exact: the golden search is checked against
``tests/data/golden_search.json``)."""

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.search import PlannerConfig, SearchConfig, tree
from mjxplan.search.planner import Planner

GOLDEN = Path(__file__).parent / "data" / "golden_search.json"


def _nodes(values):
    """A root with one child per (visits, value) pair, all expanded below nothing."""
    nodes = [tree.Node(stones=(0, 0, 0, 0), parent=-1, visits=sum(v for v, _ in values))]
    nodes[0].children = []
    for k, (visits, value) in enumerate(values):
        nodes[0].children.append(len(nodes))
        nodes.append(tree.Node(stones=(k + 1,) * 4, parent=0, visits=visits, value=value))
    return nodes


def test_select_takes_a_fresh_child_first_then_the_best_ucb():
    nodes = _nodes([(3, 1.5), (0, 0.0), (2, 0.2)])
    assert tree.select(nodes, ucb_c=0.01) == 2                 # the unvisited one
    nodes = _nodes([(3, 1.5), (5, 0.5), (2, 0.2)])
    assert tree.select(nodes, ucb_c=0.01) == 1                 # W/N 0.5 beats 0.1 and 0.1
    assert tree.select(nodes, ucb_c=10.0) == 3                 # exploration: fewest visits


def test_select_marks_a_node_without_live_children_dead():
    nodes = _nodes([(1, 0.0)])
    nodes[1].dead = True
    assert tree.select(nodes, 0.01) == 0 and nodes[0].dead


def test_expand_and_backup():
    nodes = [tree.Node(stones=(0, 1, 2, 3), parent=-1, state="s", pos="p", yaw=0.5)]
    expansion = tree.Expansion(np.array([[4, 5, 6, 7], [8, 9, 10, 11]]), np.array([0.9, 0.4]))
    tree.expand(nodes, 0, expansion)
    assert nodes[0].children == [1, 2]
    assert nodes[1].stones == (4, 5, 6, 7) and nodes[1].h == pytest.approx(0.9)
    assert nodes[1].state == "s" and nodes[1].yaw == 0.5            # no prediction: inherited
    tree.backup(nodes, 2, 0.25)
    assert (nodes[2].visits, nodes[0].visits, nodes[1].visits) == (1, 1, 0)
    assert nodes[0].value == pytest.approx(0.25)
    tree.expand(nodes, 1, tree.Expansion(np.zeros((0, 4), int), np.zeros(0)))
    assert nodes[1].dead and nodes[1].children == []


def test_simulate_follows_the_best_successor_to_the_goal():
    chain = {(0,) * 4: (1,) * 4, (1,) * 4: (2,) * 4, (2,) * 4: (3,) * 4}

    def evaluate(node):
        nxt = chain.get(node.stones)
        if nxt is None:
            return tree.Expansion(np.zeros((0, 4), int), np.zeros(0))
        return tree.Expansion(np.array([nxt, (9,) * 4]), np.array([0.7, 0.1]))

    nodes = [tree.Node(stones=(0,) * 4, parent=-1)]
    plan, hstar, reached = tree.simulate(nodes, 0, (3,) * 4, n_sim=5, evaluate=evaluate)
    assert reached and plan == [(0,) * 4, (1,) * 4, (2,) * 4, (3,) * 4]
    assert hstar == pytest.approx(0.7)
    plan, _, reached = tree.simulate(nodes, 0, (3,) * 4, n_sim=2, evaluate=evaluate)
    assert not reached and len(plan) == 3


# ------------------------------------------------------------------------------------------
# The golden search: the real search loop and kinematics on a hand-made terrain.

#: 5 rows x 7 columns of 8 cm stones on the paper's spacing (0.18 m in x, 0.14 m in y), four
#: of them removed; start and goal as in the paper's layout.
COLS, ROWS = 7, 5
REMOVED = (3, 17, 19, 31)
REJECTED = 3         # the rule verifier fails the first 3 candidates (their -h* backed up)


def golden_terrain() -> dict:
    stones = [[(c - 3) * 0.18, (r - 2) * 0.14, 0.0, 0.08] for r in range(ROWS) for c in range(COLS)]
    return {"schema": terrain_lib.SCHEMA, "stones": stones,
            "present": [i not in REMOVED for i in range(COLS * ROWS)],
            "start": [23, 9, 21, 7], "goal": [27, 13, 25, 11]}


def rule_search(config: SearchConfig, rejected: float = REJECTED, pauses: list | None = None,
                causes: tuple[list, list] | None = None) -> tuple[tree.SearchResult, list]:
    """Runs the search on the golden terrain with the rule verifier (the first ``rejected``
    candidates fail, the others pass); returns its result and the candidates verified. With
    a list ``pauses``, the search pauses (``tree.run``) and the list gets, per pause, the
    number of candidates verified before it. ``causes``: (codes [k], transitions [k]) every
    rejected candidate reports per plant (``Verification.plant_cause``; a passing one all
    ok)."""
    planner = Planner(PlannerConfig(adjust=False, max_transitions=6, max_candidates=1),
                      num_stones=COLS * ROWS)
    t = terrain_lib.from_json(golden_terrain())
    steps = planner.steps(t, config, pauses=pauses is not None)
    verified = []
    try:
        request = next(steps)
        while True:
            if request is None:
                pauses.append(len(verified))
                request = steps.send(None)
                continue
            stones = [[int(np.argmin(np.linalg.norm(np.asarray(t.centers)[:, :2] - f[:2],
                                                    axis=-1))) for f in step]
                      for step in request.footholds[0][:request.num_transitions]]
            ok = len(verified) >= rejected
            verified.append(stones)
            per_plant = {}
            if causes is not None:
                code, where = (np.zeros_like(c) if ok else np.asarray(c) for c in causes)
                per_plant = dict(plant_cause=code[None], plant_transition=where[None])
            request = steps.send(verify_lib.Verification(
                success=np.array([ok]), landed=None, on_goal=None,
                contact_error=np.array([0.001]), transitions=None, **per_plant))
    except StopIteration as stop:
        return stop.value, verified


def golden_search() -> dict:
    """Runs the search (kin, no networks) with the rule verifier; returns its statistics."""
    r, verified = rule_search(SearchConfig(method="kin", max_iterations=300))
    return {"success": r.success, "plan": np.asarray(r.plan).tolist(),
            "iterations": r.iterations, "verification_rollouts": r.verification_rollouts,
            "candidates_rejected": r.candidates_rejected, "tree_size": r.tree_size,
            "verified": verified}


def test_golden_search_matches_the_stored_plan_and_tree():
    """Regenerate after an intended change with ``MJXPLAN_WRITE_GOLDEN=1`` (and say why in the
    commit)."""
    got = golden_search()
    if os.environ.get("MJXPLAN_WRITE_GOLDEN"):
        GOLDEN.write_text(json.dumps(got, indent=1) + "\n")
    want = json.loads(GOLDEN.read_text())
    assert got == want
    assert got["success"] and got["candidates_rejected"] == REJECTED
    assert got["plan"] == got["verified"][-1] and got["plan"][-1] == golden_terrain()["goal"]
    assert len({json.dumps(v) for v in got["verified"]}) == len(got["verified"])  # none twice


def test_rejection_causes_are_recorded_and_change_nothing():
    """The per-plant causes of rejected candidates (``Verification.plant_cause``) are counted
    in the result; the search is the golden one."""
    c = {name: i for i, name in enumerate(verify_lib.CAUSES)}
    causes = ([c["ok"], c["fall"], c["ok"], c["contact_error"]], [-1, 0, -1, 3])
    r, verified = rule_search(SearchConfig(method="kin", max_iterations=300), causes=causes)
    want = json.loads(GOLDEN.read_text())
    assert (r.iterations, r.verification_rollouts, r.candidates_rejected, r.tree_size,
            np.asarray(r.plan).tolist(), verified) == (
        want["iterations"], want["verification_rollouts"], want["candidates_rejected"],
        want["tree_size"], want["plan"], want["verified"])
    assert r.rejected_plant_causes.shape == (REJECTED, 4)
    assert r.rejection_causes == {"ok": 2 * REJECTED, "fall": REJECTED,
                                  "contact_error": REJECTED}
    assert r.rejection_transitions == {0: REJECTED, 3: REJECTED}
    assert r.rejected_plants_passed == {2: REJECTED}
    assert r.rejected_lengths.tolist() == [len(v) for v in verified[:REJECTED]]
    plain, _ = rule_search(SearchConfig(method="kin", max_iterations=300))
    assert plain.rejected_plant_causes is None and plain.rejection_causes == {}


def test_idle_budget_ends_a_search_without_new_candidates():
    """``max_idle_iterations``: the first candidate's iteration is recorded; a budget one
    short of it ends the search there with nothing verified; a budget that reaches it runs
    the same search up to its last new candidate plus the budget."""
    # Two greedy simulation steps: the first candidate comes only once the tree is deep.
    config = dict(method="kin", max_iterations=300, n_sim=2)
    full, verified = rule_search(SearchConfig(**config), rejected=np.inf)
    first = full.first_candidate_iteration
    assert not full.success and full.iterations == 300 and 1 < first < 300
    assert full.verification_rollouts == len(verified) > 1
    short, none = rule_search(SearchConfig(**config, max_idle_iterations=first - 1),
                              rejected=np.inf)
    assert short.iterations == first - 1 and short.verification_rollouts == 0 and not none
    assert short.first_candidate_iteration is None
    reach, some = rule_search(SearchConfig(**config, max_idle_iterations=first),
                              rejected=np.inf)
    assert reach.first_candidate_iteration == first and len(some) >= 1
    assert some == verified[:len(some)]                  # the same search, cut short
    assert first < reach.iterations <= 300
    with pytest.raises(ValueError, match="max_idle_iterations"):
        SearchConfig(max_idle_iterations=0)


def test_pauses_leave_the_search_as_it_is():
    """``tree.run``'s pauses (lock step: a search without a candidate runs in chunks): the
    same search and candidates, with a pause after every ``iterations_per_round`` iterations
    that left nothing pending (the candidate-less start of an n_sim = 2 search has them)."""
    for config in (SearchConfig(method="kin", max_iterations=300),
                   SearchConfig(method="kin", max_iterations=300, n_sim=2)):
        plain, verified = rule_search(config)
        seen: list = []
        paused, verified_paused = rule_search(config, pauses=seen)
        assert verified_paused == verified
        for f in ("success", "iterations", "verification_rollouts", "candidates_rejected",
                  "tree_size", "first_candidate_iteration"):
            assert getattr(paused, f) == getattr(plain, f), f
        np.testing.assert_array_equal(paused.plan, plain.plan)
    first = paused.first_candidate_iteration
    assert seen[:first // 16] == [0] * (first // 16)       # one per 16 idle iterations


# ------------------------------------------------------------------------------------------
# Lock-step scheduling (``Planner.search_many``) with scripted searches and a fake call
# that sleeps in the worker thread.


def test_lock_step_routes_replies_and_runs_paused_searches_during_a_call():
    """Random scripts of pauses and verification requests: every search runs its whole script,
    each reply reaches the search whose candidates it carries (never a paused one), the results
    come back in order, and paused searches run while a call is in flight."""
    rng = np.random.default_rng(0)
    k, flight, resumed_in_flight = 2, [False], []
    scripts = [list(rng.choice(["pause", "request"], size=rng.integers(0, 7), p=[0.6, 0.4]))
               for _ in range(9)]
    lengths = list(rng.uniform(1e-3, 3e-3, size=100))
    done = []

    def fake_steps(terrain, config, pauses=False):
        i = int(terrain["id"][0])
        assert pauses
        for kind in scripts[i]:
            if kind == "pause":
                got = yield None
                assert got is None
                resumed_in_flight.append(flight[0])
            else:
                got = yield tree.VerifyRequest(np.full((k, 1, 4, 3), float(i)), 1)
                assert got is not None and np.all(got["id"] == i)
        done.append(i)
        return tree.SearchResult(True, None, None, len(scripts[i]), 0, 0, 0.0, 0.0, 0)

    def fake_call(tb, plans, n):
        """A call that takes 1-3 ms in the worker thread, ``flight`` set meanwhile."""
        assert plans.shape[0] == len(tb["id"])
        flight[0] = True
        time.sleep(lengths.pop(0))
        flight[0] = False
        return {"id": plans[:, 0, 0, 0]}

    planner = Planner.__new__(Planner)
    planner.config = PlannerConfig(max_candidates=k)
    planner.compile_many = lambda *a, **kw: 0.0
    planner.steps = fake_steps
    planner._verify_many = {1: fake_call, 4: fake_call}
    planner.lock_step_stats = {"calls": 0, "call_s": 0.0, "wait_s": 0.0,
                               "overlapped_chunks": 0}
    terrains = [{"id": np.array([i])} for i in range(len(scripts))]
    seen = []
    results = planner.search_many(terrains, SearchConfig(method="kin"),
                                  on_result=lambda i, r: seen.append(i))
    assert sorted(done) == sorted(seen) == list(range(len(scripts)))
    assert [r.iterations for r in results] == [len(s) for s in scripts]
    assert any(resumed_in_flight)
    stats = planner.lock_step_stats
    assert stats["overlapped_chunks"] >= sum(resumed_in_flight) > 0 and stats["calls"] > 0
    assert 0 <= stats["wait_s"] <= stats["call_s"]


def test_prune_failed_prefix_verifies_no_failed_first_step_twice():
    """``prune_failed_prefix``: every candidate fails its first transition on its first plant;
    with the option no later candidate is verified that starts with a failed first step (such
    ones are rejected unverified), without it the search verifies them again."""
    c = {name: i for i, name in enumerate(verify_lib.CAUSES)}
    causes = ([c["collision"]], [0])
    config = dict(method="kin", max_iterations=300)
    plain, again = rule_search(SearchConfig(**config), rejected=np.inf, causes=causes)
    firsts = [json.dumps(v[0]) for v in again]
    assert len(set(firsts)) < len(firsts) and plain.prefix_rejections == 0
    pruned, verified = rule_search(SearchConfig(**config, prune_failed_prefix=True),
                                   rejected=np.inf, causes=causes)
    firsts = [json.dumps(v[0]) for v in verified]
    assert len(set(firsts)) == len(firsts) >= 2
    assert not pruned.success and pruned.candidates_rejected == len(verified)
    # a failure at the goal (-1: no failing transition) prunes nothing
    goal_only, same = rule_search(SearchConfig(**config, prune_failed_prefix=True),
                                  rejected=np.inf, causes=([c["goal_not_held"]], [-1]))
    assert same == again and goal_only.prefix_rejections == 0
