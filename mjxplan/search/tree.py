"""Monte Carlo tree search over stepping-stone states (the paper's Algorithms 1-2).

The tree lives on the host (successor counts vary; verification dominates the cost). A node is
the stone under each foot plus the robot state predicted there. One iteration:

1. ``select``: from the root, unvisited children first (stored best first: the goal state, else
   the highest heuristic), else the highest UCB ``W/N + C sqrt(ln N_parent / N)``.
2. ``expand``: the node's successors (an ``Expansion``: kinematically feasible, learned-pruned
   for ``dyn``, ordered best first) become its children.
3. ``simulate``: ``n_sim`` greedy steps along the heuristic ``h`` (a step onto the goal state is
   always taken when it is a successor: with alpha, beta > 0 the goal's small lead in h_goal was
   often outweighed, measured on seed 0 at ratio 0.50: no candidate in 10 000 iterations); the
   reward is the last maximum h*. A simulation that reaches the goal yields a candidate plan.
   ``n_sim`` = 5 rather than the paper's ~2: on seeds 0-9 (ratio 0.50, jump, alpha 0.2, beta
   0.4) the median number of iterations to the first candidates fell from 80 to 16.
4. ``backup`` of the reward along the path.

``run`` is the search loop as a generator: it yields a ``VerifyRequest`` when candidates are to
be verified and receives their ``Verification``, so a caller can verify the candidates of many
searches in one batched call (``Planner.search_many``). Candidates are gathered over
``iterations_per_round`` iterations (or until ``max_candidates`` are pending); a failed plan
backs up -h*, the first verified plan ends the search. With ``pauses``, it also yields None
(and is sent None back) after every ``iterations_per_round`` iterations that left no
candidate pending, so a lock-step caller can run such a search in chunks, while a batched
call for the others is in flight, instead of to its next candidate in one go.

Reach pruning (``SearchConfig.reach_pruning``, the paper envelope; not in the paper): the
Planner's expansion keeps only successors from which the goal is at most the plan's remaining
transitions away (``Node.depth`` counts those used). Without it, on seeds whose goal needs 6 or
more of the 8 transitions, the greedy simulation kept walking into dead ends around missing
stones and no such seed was solved (jump, ratio 0.50, K = 8 quorum 6, seeds 0-99: 82 / 100);
with it, 84 / 100, no seed lost, the 16 failures ending in half the time (README, Results).

When the first ``iterations_per_round`` iterations gave no candidate, a reachability check
(``kinematic_depth``) asks whether the goal can be reached at all; when it cannot, the search
ends there without a plan. (Run first, it cost 0.77 s of a 1-3 s search on the 2-core CPU,
seeds 1-3 at ratio 0.50, while nearly every search finds its first candidate within a few
iterations.)

Shape legend: ``M`` successors, ``T`` transitions, ``K`` candidates per call, ``4`` feet.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, Generator

import jax
import numpy as np

from mjxplan.search.config import SearchConfig
from mjxplan.search.kinematics import pad_plan
from mjxplan.verify import CAUSES, Verification


@dataclasses.dataclass
class Node:
    """One search state.

    Attributes:
      stones: the stone of each foot (FL, FR, RL, RR).
      parent: the parent's index in the tree (-1 for the root and simulation nodes).
      h: the heuristic of the transition into this state.
      visits, value: backup statistics (N and W of UCB).
      children: child indices, best first; None until expanded.
      state: [22] predicted robot state (own heading frame); pos: [3] base position (world);
        yaw: heading (rad). Without learned scoring, the parent's.
      dead: no live successor below (selection skips it).
      depth: transitions from the root.
    """

    stones: tuple
    parent: int
    h: float = 0.0
    visits: int = 0
    value: float = 0.0
    children: list | None = None
    state: Any = None
    pos: Any = None
    yaw: float = 0.0
    dead: bool = False
    depth: int = 0


@dataclasses.dataclass
class Expansion:
    """The successors of one node, best first (the goal state, then by decreasing h).

    Attributes:
      stones: [M, 4] successor states.
      h: [M] their heuristic.
      predicted: with learned scoring, ``next_state`` [M, 22], ``next_pos`` [M, 3] and
        ``next_yaw`` [M] (``scoring.score_successors``); None without.
    """

    stones: np.ndarray
    h: np.ndarray
    predicted: dict[str, np.ndarray] | None = None

    @functools.cached_property
    def rows(self) -> tuple[list, list, list | None]:
        """(stones, h, next_yaw) as Python lists, converted once for a whole expansion:
        per-element conversions took much of a search's host time (profiled, trot, 1 500
        iterations)."""
        yaws = None if self.predicted is None else self.predicted["next_yaw"].tolist()
        return self.stones.tolist(), self.h.tolist(), yaws

    def row(self, k: int) -> tuple[list, float, float | None]:
        """Successor ``k``'s (stones, h, next_yaw) as Python values (from ``rows`` when it is
        converted already, else that row alone: a simulation step takes only the first)."""
        if "rows" in self.__dict__:
            stones, h, yaws = self.rows
            return stones[k], h[k], None if yaws is None else yaws[k]
        yaw = None if self.predicted is None else self.predicted["next_yaw"][k].item()
        return self.stones[k].tolist(), self.h[k].item(), yaw


#: ``node -> Expansion``: kinematic successors, learned pruning and heuristics.
EvaluateFn = Callable[[Node], Expansion]


@dataclasses.dataclass
class VerifyRequest:
    """Candidate plans for one batched verification call.

    Attributes:
      footholds: [K, T, 4, 3] world contact points (K = max_candidates, repeats fill the
        batch; T = max_transitions, shorter plans stand on their goal stones).
      num_transitions: transitions to simulate (the longest candidate's).
    """

    footholds: np.ndarray
    num_transitions: int


@dataclasses.dataclass
class SearchResult:
    """The outcome of one search.

    Attributes:
      success: a verified plan was found.
      plan: [T, 4] stone indices of the verified plan, or None.
      footholds: [T, 4, 3] its targets (stone centres, world).
      iterations: MCTS iterations run.
      verification_rollouts: plans simulated in MJX.
      verification_calls: batched verify calls.
      wall_seconds: search time, compile of the jitted functions excluded (set by the caller).
      contact_error: mean contact error of the verified plan (m), NaN without one.
      candidates_rejected: candidate plans that failed verification.
      tree_size: nodes in the tree at the end.
      verification: the verified plan's ``Verification`` (its records from the first of the
        plants it was verified on), or None.
      plant_success: the fraction of its plants the verified plan succeeded on (robust
        verification, ``PlannerConfig.plants``), NaN without a plan.
      first_candidate_iteration: the iteration that produced the first candidate plan, None
        when none did.
      rejected_plant_causes: [R, k] int, for the R rejected candidates (in verification
        order) on each of their k plants, the ``verify.failure_cause`` code (0 where the
        candidate passed that plant; plant 0 the first, e.g. the nominal one); None when the
        verification gave no causes (``Verification.plant_cause``) or nothing was rejected.
        Recorded only: the search reads it only with ``SearchConfig.prune_failed_prefix``.
      rejected_plant_transitions: [R, k] int the transition where that rule first broke (-1
        where it passed, or for "settle" and "goal_not_held"; a candidate shorter than the
        call's ``num_transitions`` stands on its goal stones in the transitions past its own).
      rejected_lengths: [R] int the transitions of each rejected candidate (its last one,
        ``rejected_lengths - 1``, lands on the goal); None with ``rejected_plant_causes``.
      prefix_rejections: candidates rejected without a rollout because they start with a
        rejected candidate's failing transitions (``SearchConfig.prune_failed_prefix``).
    """

    success: bool
    plan: np.ndarray | None
    footholds: np.ndarray | None
    iterations: int
    verification_rollouts: int
    verification_calls: int
    wall_seconds: float
    contact_error: float
    candidates_rejected: int
    tree_size: int = 0
    verification: Any = None
    plant_success: float = float("nan")
    first_candidate_iteration: int | None = None
    rejected_plant_causes: np.ndarray | None = None
    rejected_plant_transitions: np.ndarray | None = None
    rejected_lengths: np.ndarray | None = None
    prefix_rejections: int = 0

    @property
    def rejection_causes(self) -> dict[str, int]:
        """How often each ``verify.CAUSES`` name was the cause over the (rejected candidate,
        plant) pairs, "ok" counting the plants they passed; names that never occurred are
        left out (empty without ``rejected_plant_causes``)."""
        if self.rejected_plant_causes is None:
            return {}
        return {CAUSES[c]: n for c, n in _histogram(self.rejected_plant_causes).items()}

    @property
    def rejection_transitions(self) -> dict[int, int]:
        """The first failing transition over the failed (rejected candidate, plant) pairs:
        transition index (-1: the settle period or the goal check) -> pairs (empty without
        ``rejected_plant_causes``)."""
        if self.rejected_plant_causes is None:
            return {}
        return _histogram(self.rejected_plant_transitions[self.rejected_plant_causes != 0])

    @property
    def rejected_plants_passed(self) -> dict[int, int]:
        """Histogram of the plants each rejected candidate passed: plants passed -> rejected
        candidates (empty without ``rejected_plant_causes``)."""
        if self.rejected_plant_causes is None:
            return {}
        return _histogram((self.rejected_plant_causes == 0).sum(-1))


def _histogram(values: np.ndarray) -> dict[int, int]:
    """value -> how often it occurs in ``values`` (ints, ascending)."""
    v, counts = np.unique(values, return_counts=True)
    return {int(a): int(n) for a, n in zip(v.tolist(), counts.tolist())}


# --------------------------------------------------------------------------------------------
# The four steps, over a list of nodes (index 0 is the root).


def child(expansion: Expansion, k: int, parent: Node, parent_index: int) -> Node:
    """Successor ``k`` of ``expansion`` as a node under ``parent`` (``parent_index`` -1 for a
    simulation node outside the tree)."""
    stones, h, yaw = expansion.row(k)
    node = Node(stones=tuple(stones), parent=parent_index, h=h, depth=parent.depth + 1)
    if expansion.predicted is not None:
        node.state = expansion.predicted["next_state"][k]
        node.pos = expansion.predicted["next_pos"][k]
        node.yaw = yaw
    else:
        node.state, node.pos, node.yaw = parent.state, parent.pos, parent.yaw
    return node


def select(nodes: list[Node], ucb_c: float) -> int:
    """The leaf to grow: from the root, a fresh child first, else the highest UCB. Marks nodes
    whose children are all dead as dead on the way."""
    i = 0
    while nodes[i].children:
        kids = [c for c in nodes[i].children if not nodes[c].dead]
        if not kids:
            nodes[i].dead = True
            break
        fresh = [c for c in kids if nodes[c].visits == 0]
        if fresh:                         # children are stored best first
            return fresh[0]
        ln = math.log(max(nodes[i].visits, 1))
        i = max(kids, key=lambda c: nodes[c].value / nodes[c].visits
                + ucb_c * math.sqrt(ln / nodes[c].visits))
    return i


def expand(nodes: list[Node], i: int, expansion: Expansion) -> None:
    """Appends ``expansion``'s successors as node ``i``'s children (dead when it has none)."""
    node = nodes[i]
    node.children = []
    expansion.rows                        # converted once for all the children
    for k in range(len(expansion.stones)):
        node.children.append(len(nodes))
        nodes.append(child(expansion, k, node, i))
    if not node.children:
        node.dead = True


def path_nodes(nodes: list[Node], i: int) -> list[int]:
    """The node indices from the root to node ``i``."""
    p = []
    while i >= 0:
        p.append(i)
        i = nodes[i].parent
    return p[::-1]


def path_to(nodes: list[Node], i: int) -> list[tuple]:
    """The stone states from the root to node ``i``."""
    return [nodes[j].stones for j in path_nodes(nodes, i)]


def simulate(nodes: list[Node], i: int, goal: tuple, n_sim: int,
             evaluate: EvaluateFn) -> tuple[list[tuple], float, bool]:
    """Greedy roll-out from node ``i``: the first (best) successor, ``n_sim`` steps at most.

    Returns:
      (the stone states from the root to where it stopped, h* the last step's heuristic,
      whether it reached ``goal``).
    """
    node = nodes[i]
    plan = path_to(nodes, i)
    hstar = node.h
    sim = node
    reached = node.stones == goal
    for _ in range(n_sim):
        if reached:
            break
        if sim is node and node.children is not None:
            kids = [nodes[c] for c in node.children if not nodes[c].dead]
            if not kids:
                break
            best = kids[0]
        else:
            expansion = evaluate(sim)
            if len(expansion.stones) == 0:
                break
            best = child(expansion, 0, sim, -1)
        hstar = best.h
        plan.append(best.stones)
        sim = best
        reached = best.stones == goal
    return plan, hstar, reached


def backup(nodes: list[Node], i: int, reward: float) -> None:
    """Adds one visit and ``reward`` along the path from node ``i`` to the root."""
    while i >= 0:
        nodes[i].visits += 1
        nodes[i].value += reward
        i = nodes[i].parent


# --------------------------------------------------------------------------------------------
# The search loop.

SearchSteps = Generator[VerifyRequest | None, Verification | None, SearchResult]


def run(root: Node, goal: tuple, centers: np.ndarray, config: SearchConfig,
        evaluate: EvaluateFn, reachable: Callable[[], bool], max_transitions: int,
        max_candidates: int, pauses: bool = False) -> SearchSteps:
    """The search as a generator: yields ``VerifyRequest``s, receives their ``Verification``
    [K], returns the ``SearchResult`` (its wall time is set by the caller). With ``pauses``
    it also yields None, to be sent None, every ``iterations_per_round`` iterations without a
    pending candidate (module docstring); the search is the same either way.

    Args:
      root: the start state's node.
      goal: the goal stones.
      centers: [S, 3] stone centres (footholds of a stone plan).
      evaluate: a node's successors (``Expansion``).
      reachable: whether the goal is kinematically reachable (asked once, see the module
        docstring).
      max_transitions, max_candidates: the verification call's shape (``PlannerConfig``).
      pauses: also yield None (to be sent None) every ``iterations_per_round`` iterations
        without a pending candidate.
    """
    cfg = config
    nodes = [root]
    pending: list[tuple[int, tuple, float]] = []      # (leaf node, plan, h*)
    tried: set = set()
    stats = {"rollouts": 0, "calls": 0, "rejected": 0, "prefix_rejected": 0}
    rejections: list[tuple] = []        # per rejected: plant causes [k], where [k], length
    found = None

    def verify_pending():
        nonlocal found
        plans = [p for _, p, _ in pending]
        stones = np.stack([pad_plan(np.asarray(p[1:]), max_transitions) for p in plans])
        # Always max_candidates plans per call (repeats fill the batch): one compiled shape;
        # only the longest candidate's transitions are simulated (shorter ones stand on
        # their goal stones meanwhile).
        fill = np.arange(max_candidates) % len(plans)
        footholds = centers[stones][fill]
        v = yield VerifyRequest(footholds, max(len(p) - 1 for p in plans))
        ok = np.asarray(v.success)
        stats["rollouts"] += len(plans)
        stats["calls"] += 1
        for k, (leaf, plan, hstar) in enumerate(pending):
            if ok[k] and found is None:
                found = (np.asarray(plan[1:]), footholds[k][:len(plan) - 1],
                         float(np.asarray(v.contact_error)[k]),
                         jax.tree.map(lambda x: np.asarray(x)[k], v))
            elif not ok[k]:
                stats["rejected"] += 1
                backup(nodes, leaf, -hstar)
                if v.plant_cause is not None:           # recorded for diagnosis
                    cause = np.asarray(v.plant_cause)[k]
                    where = np.asarray(v.plant_transition)[k]
                    rejections.append((cause, where, len(plan) - 1))
                    if cfg.prune_failed_prefix and cause[0] != 0 and where[0] >= 0:
                        prune_prefix(leaf, plan[:int(where[0]) + 2])
        pending.clear()

    def prune_prefix(leaf: int, prefix: tuple) -> None:
        """``prefix`` (the root's state, then the states up to a failing transition) fails:
        later candidates that start with it are rejected unverified, and its node, where the
        path to ``leaf`` holds it, is dead."""
        failed_prefixes.add(prefix)
        path = path_nodes(nodes, leaf)                 # root first: path[d] at depth d
        if len(prefix) - 1 < len(path):
            nodes[path[len(prefix) - 1]].dead = True

    def failed_before(plan: tuple) -> bool:
        return any(plan[:n] in failed_prefixes for n in range(2, len(plan) + 1))

    failed_prefixes: set = set()
    iteration = 0
    budget = math.inf if cfg.max_rollouts is None else cfg.max_rollouts
    idle = math.inf if cfg.max_idle_iterations is None else cfg.max_idle_iterations
    first_candidate, last_candidate = None, 0
    while iteration < cfg.max_iterations and found is None and stats["rollouts"] < budget:
        if iteration == cfg.iterations_per_round and not tried and not reachable():
            break
        if iteration - last_candidate >= idle:
            break
        iteration += 1
        i = select(nodes, cfg.ucb_c)
        if nodes[0].dead:
            break
        if nodes[i].stones != goal and nodes[i].children is None:
            expand(nodes, i, evaluate(nodes[i]))
        plan, hstar, reached = simulate(nodes, i, goal, cfg.n_sim, evaluate)
        key = tuple(plan)
        candidate = reached and len(plan) - 1 <= max_transitions and key not in tried
        if candidate and failed_before(key):
            tried.add(key)                  # starts with a transition that failed: rejected
            stats["prefix_rejected"] += 1
            backup(nodes, i, -hstar)
        elif candidate:
            tried.add(key)                  # a candidate: its backup waits for verification
            if first_candidate is None:
                first_candidate = iteration
            last_candidate = iteration
            pending.append((i, key, hstar))
            backup(nodes, i, hstar)
        else:
            backup(nodes, i, 0.0 if reached else hstar)
        if pending and (len(pending) >= max_candidates
                        or iteration % cfg.iterations_per_round == 0):
            yield from verify_pending()
        elif pauses and not pending and iteration % cfg.iterations_per_round == 0:
            yield None
    if pending and found is None and stats["rollouts"] < budget:
        yield from verify_pending()
    causes = dict(rejected_plant_causes=np.stack([c for c, _, _ in rejections]),
                  rejected_plant_transitions=np.stack([t for _, t, _ in rejections]),
                  rejected_lengths=np.array([n for _, _, n in rejections])
                  ) if rejections else {}
    causes["prefix_rejections"] = stats["prefix_rejected"]
    if found is not None:
        plan, feet, err, v = found
        fraction = float(v.plant_success) if v.plant_success is not None else 1.0
        return SearchResult(True, plan, feet, iteration, stats["rollouts"], stats["calls"],
                            0.0, err, stats["rejected"], len(nodes), v, fraction,
                            first_candidate, **causes)
    return SearchResult(False, None, None, iteration, stats["rollouts"], stats["calls"],
                        0.0, float("nan"), stats["rejected"], len(nodes),
                        first_candidate_iteration=first_candidate, **causes)
