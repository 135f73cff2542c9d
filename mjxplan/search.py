"""Monte Carlo tree search over stepping stones with kinematic and learned dynamic pruning, and
batched verification of candidate plans in MJX (DESIGN.md §8; the paper's Algorithms 1-2).

A search state is the stone under each foot (FL, FR, RL, RR). One iteration:

1. Selection: from the root, unvisited children first (the goal state, else the highest
   heuristic), else the highest UCB ``W/N + C sqrt(ln N_parent / N)``.
2. Expansion: the successors are the Cartesian product of each foot's stones within ``reach`` of
   its current stone, minus the kinematically infeasible ones (``kinematic_mask``: two feet on
   one stone, crossing legs, a stance the legs cannot span, a transition too long) and, for the
   ``dyn`` method, the dynamically infeasible ones: the state predictor carries the robot's
   state down the search path and the classifier scores **all surviving successors in one
   jitted batch** (``score_successors``); those with ``sigmoid(logit / 5) < t_feasible`` go.
3. Simulation: ``n_sim`` greedy steps along ``h = h_goal + alpha h_safety + beta h_accuracy``
   (a step onto the goal state is always taken when it is a successor: with alpha, beta > 0 the
   goal's small lead in h_goal was often outweighed, measured on seed 0 at ratio 0.50: no
   candidate in 10 000 iterations); the reward is the last maximum h*. A simulation that
   reaches the goal yields a candidate plan. ``n_sim`` = 5 rather than the paper's ~2: on
   seeds 0-9 (ratio 0.50, jump, alpha 0.2, beta 0.4) the median number of iterations to the
   first candidates fell from 80 to 16.
4. Backup of the reward along the path.

When the first ``iterations_per_round`` iterations gave no candidate, a breadth-first search
over distinct kinematically feasible states (``kinematic_depth``) checks that the goal can be
reached at all within ``max_transitions``; when it cannot, the search ends there without a
plan. (Run first, it cost 0.77 s of a 1-3 s search on the 2-core CPU, seeds 1-3 at ratio
0.50, while nearly every search finds its first candidate within a few iterations.) The
kinematic successors of a state are computed once per search and shared by the two.

Candidates are gathered over ``iterations_per_round`` iterations and verified together in one
batched ``terrain.verify`` call (with learned target adjustment when ``adjust``); a failed plan
backs up -h*, the first verified plan ends the search.

Shape legend: ``S`` stones, ``M`` successors, ``T`` transitions, ``4`` feet.
"""

from __future__ import annotations

import argparse
import collections
import copy
import dataclasses
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import cli
from mjxplan import controller as ctrl
from mjxplan import dataset
from mjxplan import gait as gait_lib
from mjxplan import networks
from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib
from mjxplan import wbc

METHODS = ("kin", "dyn")


def check_method(method: str) -> str:
    """``method`` if it is one of METHODS, else a one-line ValueError."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    return method


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Search settings (the CLI is generated from these fields).

    Attributes:
      gait: "jump" or "trot".
      method: "kin" (kinematic pruning only) or "dyn" (kinematic + learned dynamic pruning).
      adjust: learned target adjustment in the verification rollouts.
      alpha, beta: weights of h_safety and h_accuracy.
      max_iterations: iteration budget.
      max_rollouts: verification budget: the search ends, unsolved, once this many plans
        have been verified (None: no cap, the paper's setting; checked between verification
        calls, so with several candidates per call it may overshoot by fewer than
        ``max_candidates``). Verification is what costs on
        an accelerator (about 2 s a call, whatever its size), so a cap bounds the searches
        that would otherwise verify over a thousand plans in a row and fail.
      ucb_c: UCB exploration constant.
      n_sim: greedy simulation steps (see the module docstring for why 5).
      t_feasible: pruning threshold on sigmoid(logit / 5).
      reach_factor: a foot may move to stones within this x the straight-leg reach (0.43 m).
      stance_tolerance: largest horizontal distance (m) of a foot from its nominal place
        relative to the stance centroid.
      min_width, min_length: smallest left-right and front-rear foot separations (m).
      max_centroid_step: largest stance-centroid displacement per transition (m).
        The three limits above are loose on purpose: the learned pruning judges what the
        controller can do. Measured by breadth-first search over kinematic states
        (``kinematic_depth``), seeds 0-49: the paper's reach 0.55 (0.23 m) leaves the goal
        out of reach on seeds 0 and 6 at ratio 0.50 (the centre jitter makes one-column moves
        up to 0.26 m long); reach 0.65 with stance tolerance 0.12 and centroid step 0.25
        left it out of reach on 11 seeds at ratio 0.50 and 10 at 0.70 (rows of missing stones
        need a wider stance or a two-column move); 0.80 / 0.16 / 0.35 reach it on all 50 at
        both ratios, and the 10 seeds that had failed at 0.50 were then all solved and
        verified (jump, dyn + adjust).
      max_transitions: the longest plan verified; shorter ones are padded (standing on the
        goal) up to the longest plan of their verification call.
      iterations_per_round: iterations between batched verification calls.
      max_candidates: verify at once when this many candidates are pending (plans per
        verification call). None: 1 on a CPU, where a rollout batch costs about its size
        times one plan and the first candidate usually passes (measured, seeds 0-7 at ratio
        0.50: median search 0.5 s with 1, 2.8 s with 8), and 8 on an accelerator, where 8
        plans cost little more than 1 in lock-step batches over environments
        (``search_many``). One environment alone does better with 1 there too (H200, seeds
        0-9: median 2.00 s with 1, 3.01 s with 8: gathering 8 candidates takes about 9
        iterations and an 8-plan call costs 0.3-1 s more); the CLI picks 1 then.
    """

    gait: str = "jump"
    method: str = "dyn"
    adjust: bool = True
    alpha: float = 0.0
    beta: float = 0.0
    max_iterations: int = 10000
    max_rollouts: int | None = None
    ucb_c: float = 0.01
    n_sim: int = 5
    t_feasible: float = 0.65
    reach_factor: float = 0.80
    stance_tolerance: float = 0.16
    min_width: float = 0.08
    min_length: float = 0.20
    max_centroid_step: float = 0.35
    max_transitions: int = 8
    iterations_per_round: int = 16
    max_candidates: int | None = None


# --------------------------------------------------------------------------------------------
# Successors and kinematic pruning (numpy, per node).


def straight_leg_reach(robot: robot_lib.Robot) -> float:
    """Thigh plus shank length (m)."""
    kin = robot.kin
    return float(np.linalg.norm(np.asarray(kin.calf)[0]) + np.linalg.norm(np.asarray(kin.foot)[0]))


def neighbour_table(terrain: terrain_lib.Terrain, reach: float) -> list[np.ndarray]:
    """For every stone, the present stones whose centre is within ``reach`` (xy), itself
    included."""
    c = np.asarray(terrain.centers)[:, :2]
    present = np.asarray(terrain.present)
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    return [np.where(present & (d[i] <= reach))[0] for i in range(len(c))]


def kinematic_mask(centers: np.ndarray, current: np.ndarray, successors: np.ndarray,
                   nominal_xy: np.ndarray, config: SearchConfig) -> dict[str, np.ndarray]:
    """Kinematic pruning rules for successors [M, 4] of the state ``current`` [4].

    Returns a dict of [M] bool arrays, True where the rule *rejects*: ``shared_stone``,
    ``crossing``, ``stance`` (a foot too far from its nominal place around the stance
    centroid), ``too_long`` (the centroid moves more than ``max_centroid_step``), and
    ``no_move`` (the state itself).
    """
    p = centers[successors][..., :2]                                    # [M, 4, 2]
    s = np.sort(successors, axis=-1)
    shared = np.any(s[:, 1:] == s[:, :-1], axis=-1)
    fl, fr, rl, rr = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    crossing = ((fl[:, 1] - fr[:, 1] < config.min_width) | (rl[:, 1] - rr[:, 1] < config.min_width)
                | (fl[:, 0] - rl[:, 0] < config.min_length)
                | (fr[:, 0] - rr[:, 0] < config.min_length))
    centroid = p.mean(1)
    rel = p - centroid[:, None]
    stance = np.any(np.linalg.norm(rel - nominal_xy, axis=-1) > config.stance_tolerance, axis=-1)
    c0 = centers[current][:, :2].mean(0)
    too_long = np.linalg.norm(centroid - c0, axis=-1) > config.max_centroid_step
    no_move = np.all(successors == current, axis=-1)
    return {"shared_stone": shared, "crossing": crossing, "stance": stance,
            "too_long": too_long, "no_move": no_move}


def successors(neighbours: list[np.ndarray], centers: np.ndarray, current: np.ndarray,
               nominal_xy: np.ndarray, config: SearchConfig) -> np.ndarray:
    """Kinematically feasible successor states [M, 4] of ``current`` [4]."""
    grids = np.meshgrid(*[neighbours[int(i)] for i in current], indexing="ij")
    cand = np.stack([g.ravel() for g in grids], axis=-1)
    bad = kinematic_mask(centers, current, cand, nominal_xy, config)
    keep = ~np.any(np.stack(list(bad.values())), axis=0)
    return cand[keep]


def kinematic_depth(neighbours: list[np.ndarray], centers: np.ndarray, start: tuple,
                    goal: tuple, nominal_xy: np.ndarray, config: SearchConfig,
                    successors_of=None) -> int | None:
    """Fewest transitions from ``start`` to ``goal`` (stone 4-tuples) through kinematically
    feasible states, by breadth-first search over distinct states, or None when the goal is
    not reachable within ``config.max_transitions``. A bound for both methods: learned pruning
    only removes successors. (The MCTS tree does not merge equal states, so on a terrain
    whose goal is out of reach it would spend its whole budget re-expanding a few dozen.)

    ``successors_of``: ``state tuple -> successors [M, 4]`` (default: ``successors``), e.g. a
    search's cache."""
    if successors_of is None:
        def successors_of(state):
            return successors(neighbours, centers, np.asarray(state), nominal_xy, config)
    if start == goal:
        return 0
    frontier, seen = {start}, {start}
    for depth in range(1, config.max_transitions + 1):
        nxt = set()
        for state in frontier:
            for succ in successors_of(state):
                key = tuple(int(x) for x in succ)
                if key == goal:
                    return depth
                if key not in seen:
                    seen.add(key)
                    nxt.add(key)
        if not nxt:
            return None
        frontier = nxt
    return None


# --------------------------------------------------------------------------------------------
# Heuristics and the batched learned scoring.


def _xp(x):
    return jnp if isinstance(x, jax.Array) else np


def _sigmoid(x):
    return 1.0 / (1.0 + _xp(x).exp(-x))


def h_goal(centers, succ, goal, d_max: float):
    """sigma(5 * mean_j(1 - |c_s'[j] - c_goal[j]| / d_max)) for successors [..., 4].

    Works on numpy arrays (the search loop) and on JAX arrays (jit / vmap)."""
    xp = _xp(centers)
    d = xp.linalg.norm(centers[succ] - centers[goal], axis=-1)
    return _sigmoid(5.0 * xp.mean(1.0 - d / d_max, axis=-1))


def h_safety(logits):
    """sigma(logit / 5): the classifier's confidence."""
    return _sigmoid(logits / 5.0)


def h_accuracy(residual):
    """sigma((1 / (sum_j |residual_j| + 1e-12)) / 5) for residuals [..., 4, 3] (m)."""
    xp = _xp(residual)
    total = xp.sum(xp.linalg.norm(residual, axis=-1), axis=-1)
    return _sigmoid((1.0 / (total + 1e-12)) / 5.0)


def score_successors(classifier: networks.TrainedModel, predictor: networks.TrainedModel,
                     kin: robot_lib.LegKinematics, foot_radius: float, state: jax.Array,
                     base_pos: jax.Array, yaw: jax.Array, feet: jax.Array,
                     targets: jax.Array) -> dict[str, jax.Array]:
    """Scores M successor transitions from one predicted robot state, in one batch.

    Args:
      state: [22] predicted robot state in its own heading frame.
      base_pos: [3], yaw: [] predicted base position and heading (world).
      feet: [4, 3] current contact points (world).
      targets: [M, 4, 3] successor contact points (world).

    Returns:
      logits [M]; residual [M, 4, 3] (base-frame axes); and each successor's predicted
      ``next_state`` [M, 22] (own frame), ``next_pos`` [M, 3], ``next_yaw`` [M]. The base
      position after a transition is the mean over the feet of target - R FK(q) (paper eq. 1).
    """
    feet_b = dataset.to_frame(feet, base_pos, yaw)
    tgt_b = dataset.to_frame(targets, base_pos, yaw)
    m = targets.shape[0]
    st = jnp.broadcast_to(state, (m, dataset.STATE_DIM))
    fb = jnp.broadcast_to(feet_b, (m, 4, 3))
    logits = networks.score_transitions(classifier, st, fb, tgt_b)
    nxt, residual = networks.predict_transition(predictor, st, fb, tgt_b)

    def pose(ns, tgt):
        own, dyaw = dataset.reframe_state(ns)
        q_rel = ns[:4] / jnp.linalg.norm(ns[:4])
        rot = dataset.rot_z(yaw) @ wbc.quat_to_mat(q_rel)                   # world
        q = ns[4:16].reshape(4, 3)
        centres = tgt + jnp.asarray([0.0, 0.0, foot_radius])
        fk = robot_lib.forward_kinematics(kin, q)                           # [4, 3] base frame
        pos = jnp.mean(centres - fk @ rot.T, axis=0)
        return own, pos, yaw + dyaw

    own, pos, new_yaw = jax.vmap(pose)(nxt, targets)
    return {"logits": logits, "residual": residual, "next_state": own, "next_pos": pos,
            "next_yaw": new_yaw}


# --------------------------------------------------------------------------------------------
# The tree.


@dataclasses.dataclass
class _Node:
    stones: tuple
    parent: int
    h: float = 0.0
    visits: int = 0
    value: float = 0.0
    children: list | None = None          # None: not expanded
    state: Any = None                     # predicted robot state (22), own frame
    pos: Any = None                       # predicted base position (world)
    yaw: float = 0.0
    dead: bool = False


@dataclasses.dataclass
class SearchResult:
    """The outcome of one search.

    Attributes:
      success: a verified plan was found.
      plan: [T, 4] stone indices of the plan (the verified one, else the last candidate), or
        None.
      footholds: [T, 4, 3] its targets (stone centres, world).
      iterations: MCTS iterations run.
      verification_rollouts: plans simulated in MJX.
      verification_calls: batched verify calls.
      wall_seconds: search time, compile of the jitted functions excluded when warm.
      contact_error: mean contact error of the verified plan (m), NaN without one.
      candidates_rejected: candidate plans that failed verification.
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
    verification: Any = None


@dataclasses.dataclass
class _Compiled:
    """A planner's compiled functions (mutable; ``Planner.variant`` copies share it)."""
    verify: Any = None              # fn(terrain, footholds [K, T, 4, 3], n) -> Verification
    # batch size E -> the same over E terrains x K plans
    verify_many: dict = dataclasses.field(default_factory=dict)
    score_ready: bool = False
    seconds: float = 0.0


class Planner:
    """Holds the compiled pieces shared across searches (networks, scoring, verification)."""

    def __init__(self, config: SearchConfig, classifier=None, predictor=None,
                 num_stones: int = 35):
        check_method(config.method)
        if config.max_candidates is None:
            config = dataclasses.replace(
                config, max_candidates=1 if jax.default_backend() == "cpu" else 8)
        self.config = config
        self.robot = robot_lib.load(num_stones=num_stones)
        needs_nets = config.method == "dyn" or config.alpha or config.beta or config.adjust
        if needs_nets:
            classifier = classifier or networks.load_default(config.gait, "classifier")
            predictor = predictor or networks.load_default(config.gait, "predictor")
        self.classifier, self.predictor = classifier, predictor
        self.reach = config.reach_factor * straight_leg_reach(self.robot)
        nominal = np.asarray(self.robot.nominal_feet)[:, :2]
        self.nominal_xy = nominal - nominal.mean(0)
        self.verify_config = terrain_lib.default_verify_config(config.gait)
        residual = networks.adjustment_fn(predictor) if config.adjust else None
        self._residual = residual
        self._compiled = _Compiled()        # shared with variant() copies
        self._start_qpos = jax.jit(lambda t: terrain_lib.start_qpos(self.robot, t)[0])
        self._score = None
        if classifier is not None:
            kin, radius = self.robot.kin, self.robot.foot_radius
            self._score = jax.jit(lambda c, p, *a: score_successors(c, p, kin, radius, *a))

    @property
    def compile_seconds(self) -> float:
        """Seconds spent compiling so far (by this planner and its variants)."""
        return self._compiled.seconds

    #: SearchConfig fields that only steer the Python search loop: ``variant`` may change
    #: them and keep the compiled verification and scoring.
    SEARCH_ONLY_FIELDS = ("method", "alpha", "beta", "max_iterations", "max_rollouts",
                          "ucb_c", "n_sim", "t_feasible", "reach_factor", "stance_tolerance",
                          "min_width", "min_length", "max_centroid_step",
                          "iterations_per_round")

    def variant(self, **changes) -> "Planner":
        """A planner with some search settings changed (``SEARCH_ONLY_FIELDS``: method, alpha,
        beta, limits, budget) that shares this one's networks and compiled functions, so a
        sweep over methods and heuristic weights compiles once per gait and adjustment."""
        bad = sorted(set(changes) - set(self.SEARCH_ONLY_FIELDS))
        if bad:
            raise ValueError(f"variant() cannot change {', '.join(bad)} (they change the "
                             "compiled functions); make a new Planner")
        config = dataclasses.replace(self.config, **changes)
        check_method(config.method)
        if config.method == "dyn" and self.classifier is None:
            raise ValueError("variant(method='dyn') needs a planner built with networks")
        other = copy.copy(self)
        other.config = config
        other.reach = config.reach_factor * straight_leg_reach(self.robot)
        return other

    def compile(self, terrain: terrain_lib.Terrain) -> float:
        """Compiles the batched verification for this planner's shapes (``max_candidates``
        plans of ``max_transitions``, one terrain); returns the seconds (0 when done)."""
        if self._compiled.verify is not None:
            return 0.0
        t0 = time.perf_counter()
        self._compiled.verify = self._compiled_verify(terrain, None)
        return self._compile_rest(t0, terrain)

    def _compiled_verify(self, terrain: terrain_lib.Terrain, num_envs: int | None):
        """AOT-compiled verification of ``max_candidates`` plans on ``terrain`` (``num_envs``
        None) or of ``num_envs`` x ``max_candidates`` plans on as many terrains, as
        ``fn(terrain(s), footholds [B, T, 4, 3], num_transitions)``."""
        cfg = self.config
        batched = num_envs is not None
        fn = terrain_lib.verify_function(self.robot, self.verify_config, self._residual,
                                         batched_terrain=batched)
        params = ctrl.default_params(self.robot)
        b = cfg.max_candidates * (num_envs or 1)
        if batched:
            terrain = jax.tree.map(lambda x: jnp.repeat(jnp.asarray(x)[None], b, axis=0),
                                   terrain)
        plans = jnp.zeros((b, cfg.max_transitions, 4, 3), jnp.float32)
        compiled = fn.lower(params, terrain, plans, jnp.zeros((), jnp.int32)).compile()
        return lambda t, p, n: compiled(params, t, jnp.asarray(p, jnp.float32),
                                        jnp.asarray(n, jnp.int32))

    def _compile_rest(self, t0: float, terrain: terrain_lib.Terrain) -> float:
        """Compiles the start pose and the learned scoring for the usual successor-batch sizes
        (once), adds the seconds since ``t0`` to ``compile_seconds`` and returns them."""
        self.start_state(terrain)
        c = self._compiled
        if self._score is not None and not c.score_ready:
            f32 = np.float32
            for m in (16, 32, 64, 128, 256, 512, 1024):
                self._score(self.classifier, self.predictor, np.zeros(22, f32),
                            np.zeros(3, f32), f32(0), np.zeros((4, 3), f32),
                            np.zeros((m, 4, 3), f32))
            c.score_ready = True
        dt = time.perf_counter() - t0
        c.seconds += dt
        return dt

    # -- learned scoring --------------------------------------------------------------------
    def _bucket(self, m: int) -> int:
        return max(16, 1 << (m - 1).bit_length())

    def score(self, node: _Node, feet: np.ndarray, targets: np.ndarray) -> dict[str, np.ndarray]:
        """``score_successors`` for one node, padded to a bucket size (few compiled shapes).
        Host arrays go in as numpy and come back in one ``device_get``: per-array conversions
        and transfers took most of a search's host time (profiled, trot, 1 500 iterations)."""
        m = len(targets)
        pad = self._bucket(m)
        tg = np.concatenate([targets, np.repeat(targets[-1:], pad - m, 0)]) if pad > m else targets
        f32 = np.float32
        out = jax.device_get(self._score(
            self.classifier, self.predictor, np.asarray(node.state, f32),
            np.asarray(node.pos, f32), f32(node.yaw), np.asarray(feet, f32),
            np.asarray(tg, f32)))
        return {k: v[:m] for k, v in out.items()}

    def start_state(self, terrain: terrain_lib.Terrain):
        """Predicted-state root: standing still on the start stones."""
        qpos = np.asarray(self._start_qpos(terrain))
        b = self.robot.ids.qpos_base
        q = qpos[self.robot.ids.joint_qpos].ravel()
        state = np.concatenate([[1.0, 0, 0, 0], q, np.zeros(6)]).astype(np.float32)
        return state, qpos[b:b + 3].astype(np.float32), 0.0

    # -- the search -------------------------------------------------------------------------
    def search(self, terrain: terrain_lib.Terrain) -> SearchResult:
        """Searches a plan on ``terrain``; the wall time excludes compilation (``compile``)."""
        t0 = time.perf_counter()
        compile_s = self.compile(terrain)
        steps = self._search_steps(terrain)
        try:
            request = next(steps)
            while True:
                request = steps.send(self._compiled.verify(terrain, *request))
        except StopIteration as stop:
            result = stop.value
        result.wall_seconds = time.perf_counter() - t0 - compile_s
        return result

    def search_many(self, terrains: list[terrain_lib.Terrain], on_result=None,
                    variants: list["Planner"] | None = None) -> list[SearchResult]:
        """Searches every terrain of ``terrains`` (same stone count) in lock step, as many at
        once as the largest compiled batch (``compile_many``; compiled for all of them when
        none is): each round, every live search runs until it asks for a verification, and
        all their candidates are verified in one call, of the smallest compiled batch that
        holds them. As a search ends, the next terrain takes its place in the same round.

        ``variants[i]`` (optional) searches terrain i: a ``variant()`` of this planner (its
        method, alpha, beta, budget), so cells of a sweep share the calls. ``on_result(index,
        result)`` is called as each search ends. A result's wall time is its own search time
        plus the whole duration of every verification call it took part in (compilation
        apart).
        """
        variants = variants or [self] * len(terrains)
        if len(variants) != len(terrains) or any(
                v._compiled is not self._compiled for v in variants):
            raise ValueError("search_many needs one variant() of this planner per terrain")
        c = self._compiled
        if not c.verify_many:
            self.compile_many(terrains[0], len(terrains))
        sizes = sorted(c.verify_many)
        k = self.config.max_candidates
        results: list[SearchResult | None] = [None] * len(terrains)
        own = [0.0] * len(terrains)
        steps: dict[int, Any] = {}
        queue = collections.deque(range(len(terrains)))
        replies: dict[int, Any] = {}
        requests: dict[int, tuple] = {}     # this round's, filled by advance

        def advance(i: int, reply) -> None:
            t0 = time.perf_counter()
            try:
                requests[i] = next(steps[i]) if reply is None else steps[i].send(reply)
                own[i] += time.perf_counter() - t0
            except StopIteration as stop:
                own[i] += time.perf_counter() - t0
                results[i] = stop.value
                results[i].wall_seconds = own[i]
                del steps[i]
                if on_result is not None:
                    on_result(i, results[i])

        while True:
            requests.clear()
            for i, reply in replies.items():
                advance(i, reply)
            while queue and len(requests) < sizes[-1]:
                i = queue.popleft()
                steps[i] = variants[i]._search_steps(terrains[i])
                advance(i, None)
            if not requests:
                break
            order = list(requests)
            size = next(s for s in sizes if s >= len(order))
            fill = [order[j % len(order)] for j in range(size)]
            plans = np.concatenate([requests[i][0] for i in fill])          # [E * K, T, 4, 3]
            tb = jax.tree.map(lambda *x: np.repeat(np.stack(x), k, axis=0),
                              *[terrains[i] for i in fill])
            n = max(requests[i][1] for i in order)
            t0 = time.perf_counter()
            v = jax.tree.map(np.asarray, c.verify_many[size](tb, plans, n))
            dt = time.perf_counter() - t0
            replies = {}
            for slot, i in enumerate(order):
                own[i] += dt
                replies[i] = jax.tree.map(lambda x: x[slot * k:(slot + 1) * k], v)
        return results

    def compile_many(self, terrain: terrain_lib.Terrain, num_envs: int) -> float:
        """Compiles the verification of ``num_envs`` terrains x ``max_candidates`` plans, one
        of ``search_many``'s batch sizes (the largest is how many searches run at once);
        returns the seconds (0 when that size is compiled)."""
        c = self._compiled
        if num_envs in c.verify_many:
            return 0.0
        t0 = time.perf_counter()
        c.verify_many[num_envs] = self._compiled_verify(terrain, num_envs)
        return self._compile_rest(t0, terrain)

    def compile_lock_step(self, terrain: terrain_lib.Terrain, num_envs: int) -> float:
        """``compile_many`` for ``num_envs`` searches at once and, from 32 on, for a tail of
        about a sixteenth of them: the last rounds of a lock-step run, when few searches are
        left, then cost a small call rather than a full one. Returns the seconds."""
        sizes = {num_envs} | ({-(-num_envs // 16)} if num_envs >= 32 else set())
        return sum(self.compile_many(terrain, n) for n in sorted(sizes, reverse=True))

    def _search_steps(self, terrain: terrain_lib.Terrain):
        """The search as a generator: yields verification requests (footholds [K, T, 4, 3],
        transitions to simulate), receives their ``Verification`` [K], returns the
        ``SearchResult`` (its wall time is set by the caller)."""
        cfg = self.config
        centers = np.asarray(terrain.centers)
        present = np.asarray(terrain.present)
        goal = tuple(int(i) for i in np.asarray(terrain.goal))
        start = tuple(int(i) for i in np.asarray(terrain.start))
        neighbours = neighbour_table(terrain, self.reach)
        pc = centers[present][:, :2]
        d_max = float(np.max(np.linalg.norm(pc[:, None] - pc[None], axis=-1)))
        goal_idx = np.asarray(goal)

        def goal_h(succ):
            return h_goal(centers, succ, goal_idx, d_max)

        cache: dict[tuple, np.ndarray] = {}

        def successors_of(stones: tuple) -> np.ndarray:
            """Kinematically feasible successors of a stone state (cached per search)."""
            if stones not in cache:
                cache[stones] = successors(neighbours, centers, np.asarray(stones),
                                           self.nominal_xy, cfg)
            return cache[stones]

        def reachable() -> bool:
            return kinematic_depth(neighbours, centers, start, goal, self.nominal_xy, cfg,
                                   successors_of) is not None

        state, pos, yaw = self.start_state(terrain)
        nodes = [_Node(stones=start, parent=-1, state=state, pos=pos, yaw=yaw)]

        def evaluate(node):
            """Successors of a node: stones [M, 4], h [M], and predicted states (dyn), best
            first: the goal state, then by decreasing h (selection and simulation take the
            first)."""
            succ = successors_of(node.stones)
            if len(succ) == 0:
                return succ, np.zeros(0), None
            h = goal_h(succ)
            scored = None
            if self.classifier is not None and (cfg.method == "dyn" or cfg.alpha or cfg.beta):
                scored = self.score(node, centers[np.asarray(node.stones)], centers[succ])
                p = h_safety(scored["logits"])
                h = h + cfg.alpha * p + cfg.beta * h_accuracy(scored["residual"])
                if cfg.method == "dyn":
                    keep = p >= cfg.t_feasible
                    succ, h = succ[keep], h[keep]
                    scored = {k: v[keep] for k, v in scored.items()}
            order = np.lexsort((-h, ~np.all(succ == goal_idx, axis=-1)))     # stable
            succ, h = succ[order], h[order]
            if scored is not None:
                scored = {k: v[order] for k, v in scored.items()}
            return succ, h, scored

        def expand(i):
            node = nodes[i]
            succ, h, scored = evaluate(node)
            node.children = []
            yaws = scored["next_yaw"].tolist() if scored is not None else None
            for k, (stones, hk) in enumerate(zip(succ.tolist(), h.tolist())):
                child = _Node(stones=tuple(stones), parent=i, h=hk)
                if scored is not None:
                    child.state = scored["next_state"][k]
                    child.pos = scored["next_pos"][k]
                    child.yaw = yaws[k]
                else:
                    child.state, child.pos, child.yaw = node.state, node.pos, node.yaw
                node.children.append(len(nodes))
                nodes.append(child)
            if not node.children:
                node.dead = True

        def path_to(i):
            p = []
            while i >= 0:
                p.append(nodes[i].stones)
                i = nodes[i].parent
            return p[::-1]

        def backup(i, r):
            while i >= 0:
                nodes[i].visits += 1
                nodes[i].value += r
                i = nodes[i].parent

        pending: list[tuple[int, tuple, float]] = []      # (leaf node, plan, h*)
        tried: set = set()
        stats = {"rollouts": 0, "calls": 0, "rejected": 0}
        found = None

        def verify_pending():
            nonlocal found
            plans = [p for _, p, _ in pending]
            stones = np.stack([_pad(np.asarray(p[1:]), cfg.max_transitions) for p in plans])
            # Always max_candidates plans per call (repeats fill the batch): one compiled shape;
            # only the longest candidate's transitions are simulated (shorter ones stand on
            # their goal stones meanwhile).
            fill = np.arange(cfg.max_candidates) % len(plans)
            footholds = centers[stones][fill]
            v = yield footholds, max(len(p) - 1 for p in plans)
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
                    backup(leaf, -hstar)
            pending.clear()

        iteration = 0
        budget = math.inf if cfg.max_rollouts is None else cfg.max_rollouts
        while iteration < cfg.max_iterations and found is None and stats["rollouts"] < budget:
            if iteration == cfg.iterations_per_round and not tried and not reachable():
                break
            iteration += 1
            # 1. selection
            i = 0
            while nodes[i].children:
                kids = [c for c in nodes[i].children if not nodes[c].dead]
                if not kids:
                    nodes[i].dead = True
                    break
                fresh = [c for c in kids if nodes[c].visits == 0]
                if fresh:                         # children are stored best first
                    i = fresh[0]
                    break
                ln = math.log(max(nodes[i].visits, 1))
                i = max(kids, key=lambda c: nodes[c].value / nodes[c].visits
                        + cfg.ucb_c * math.sqrt(ln / nodes[c].visits))
            if nodes[0].dead:
                break
            # 2. expansion
            node = nodes[i]
            if node.stones != goal and node.children is None:
                expand(i)
            # 3. simulation
            plan = path_to(i)
            hstar = node.h
            sim = node
            reached = node.stones == goal
            for _ in range(cfg.n_sim):
                if reached:
                    break
                if sim is node and node.children is not None:
                    kids = [nodes[c] for c in node.children if not nodes[c].dead]
                    if not kids:
                        break
                    best = kids[0]
                else:
                    succ, h, scored = evaluate(sim)
                    if len(succ) == 0:
                        break
                    best = _Node(stones=tuple(int(x) for x in succ[0]), parent=-1,
                                 h=float(h[0]))
                    if scored is not None:
                        best.state, best.pos = scored["next_state"][0], scored["next_pos"][0]
                        best.yaw = float(scored["next_yaw"][0])
                    else:
                        best.state, best.pos, best.yaw = sim.state, sim.pos, sim.yaw
                hstar = best.h
                plan.append(best.stones)
                sim = best
                reached = best.stones == goal
            # 4. backup (candidates wait for verification)
            key = tuple(plan)
            if reached and len(plan) - 1 <= cfg.max_transitions and key not in tried:
                tried.add(key)
                pending.append((i, key, hstar))
                backup(i, hstar)
            else:
                backup(i, 0.0 if reached else hstar)
            if pending and (len(pending) >= cfg.max_candidates
                            or iteration % cfg.iterations_per_round == 0):
                yield from verify_pending()
        if pending and found is None and stats["rollouts"] < budget:
            yield from verify_pending()
        wall = 0.0
        if found is not None:
            plan, feet, err, v = found
            return SearchResult(True, plan, feet, iteration, stats["rollouts"], stats["calls"],
                                wall, err, stats["rejected"], v)
        return SearchResult(False, None, None, iteration, stats["rollouts"], stats["calls"],
                            wall, float("nan"), stats["rejected"])


def _pad(plan: np.ndarray, length: int) -> np.ndarray:
    """Stone plan [T, 4] padded to ``length`` transitions by standing on its last stones."""
    if len(plan) >= length:
        return plan[:length]
    return np.concatenate([plan, np.repeat(plan[-1:], length - len(plan), 0)])


# --------------------------------------------------------------------------------------------
# CLI.

CSV_FIELDS = ("env_seed", "gait", "size_ratio", "method", "adjust", "alpha", "beta", "success",
              "iterations", "verification_rollouts", "verification_calls", "wall_seconds",
              "contact_error_cm", "plan")


def parse_seeds(text: str, name: str = "--env-seed") -> list[int]:
    """"7" -> [7]; "0-99" -> [0, ..., 99]; "1,4,9" -> [1, 4, 9] (``name``: the option, for the
    error message)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"{name} must be an integer, a range like 0-99 or a list like "
                         f"1,4,9; got {text!r}") from None
    return seeds


def plan_json(result: SearchResult, terrain: terrain_lib.Terrain, meta: dict) -> dict:
    return {"schema": "mjxplan.plan/1", **meta, "success": result.success,
            "stones": None if result.plan is None else np.asarray(result.plan).tolist(),
            "footholds": None if result.footholds is None else
            np.round(np.asarray(result.footholds), 6).tolist(),
            "iterations": result.iterations,
            "verification_rollouts": result.verification_rollouts,
            "wall_seconds": result.wall_seconds,
            "contact_error_m": None if math.isnan(result.contact_error) else result.contact_error,
            "terrain": terrain_lib.to_json(terrain)}


def _report(out, csv_path, seed, terrain, r, compile_s, meta, picture: bool) -> None:
    """Prints one search's outcome and writes its plan JSON, picture and CSV row."""
    import csv
    import json
    name = "terrain" if seed is None else f"env{seed}"
    (out / f"{name}_plan.json").write_text(
        json.dumps(plan_json(r, terrain, {"env_seed": seed, **meta})) + "\n")
    err = "-" if math.isnan(r.contact_error) else f"{100 * r.contact_error:.2f} cm"
    print(f"{name}: {'plan found and verified' if r.success else 'no plan found'}; "
          f"{r.iterations} iterations, {r.verification_rollouts} verification rollouts "
          f"in {r.verification_calls} calls, {r.wall_seconds:.2f} s"
          + (f" (+ {compile_s:.1f} s compile)" if compile_s else "")
          + f", contact error {err}", flush=True)
    if r.success:
        print("  plan (stones FL FR RL RR): " + " -> ".join(
            "(" + " ".join(str(int(x)) for x in row) + ")" for row in r.plan))
    if picture:
        try:
            from mjxplan import viz
            tr = r.verification.transitions if r.verification is not None else None
            start = np.asarray(terrain.centers)[np.asarray(terrain.start)][None]
            path = None if r.footholds is None else np.concatenate([start, r.footholds])
            got = None if tr is None else np.concatenate(
                [start, np.asarray(tr.achieved)[:len(r.plan)]])
            viz.terrain_png(out / f"{name}.png", terrain, path, got, r.success,
                            title=f"{name} {meta['gait']} {meta['method']}")
        except ImportError:
            pass
    if seed is not None:
        new = not csv_path.exists()
        with csv_path.open("a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(CSV_FIELDS)
            w.writerow([seed, meta["gait"], f"{meta['size_ratio']:g}", meta["method"],
                        meta["adjust"], f"{meta['alpha']:g}", f"{meta['beta']:g}",
                        int(r.success), r.iterations, r.verification_rollouts,
                        r.verification_calls, f"{r.wall_seconds:.3f}",
                        "" if math.isnan(r.contact_error) else f"{100 * r.contact_error:.3f}",
                        "" if r.plan is None else json.dumps(np.asarray(r.plan).tolist())])


def video(planner: Planner, terrain: terrain_lib.Terrain, footholds: np.ndarray,
          path: str, fps: float = 25.0) -> str:
    """Re-simulates a plan's verification (footholds [T, 4, 3], with the planner's target
    adjustment) recording the robot's pose, and renders it to the GIF ``path``."""
    from mjxplan import video as video_lib
    vc = planner.verify_config
    rec = dataclasses.replace(vc, rollout=dataclasses.replace(vc.rollout, record_qpos=True))
    v = terrain_lib.verify(planner.robot, terrain, np.asarray(footholds)[None], rec,
                           residual_fn=planner._residual)
    trace = np.asarray(v.transitions.qpos_trace[0])               # [T + settle, R, nq]
    cc = vc.rollout.controller
    every = max(1, int(round(1.0 / (fps * cc.replan_steps * cc.physics_dt))))
    frames = trace.reshape(-1, trace.shape[-1])[::every]
    fps = 1.0 / (every * cc.replan_steps * cc.physics_dt)
    backend = video_lib.write_gif(path, terrain_lib.to_json(terrain), frames, fps)
    ok = "verified" if bool(np.asarray(v.success)[0]) else "NOT verified on replay"
    return f"{path} ({len(frames)} frames at {fps:.0f} fps, MUJOCO_GL={backend}; plan {ok})"


def parser():
    d = SearchConfig()
    p = cli.Parser(prog="python -m mjxplan.search",
                   description="Search and verify a contact plan across stepping stones.")
    p.add_argument("--env-seed", default="0", help="environment seed, range (0-99) or list")
    p.add_argument("--terrain", help="plan on this terrain JSON file instead of a seed")
    p.add_argument("--gait", default=d.gait, help="jump or trot (default %(default)s)")
    p.add_argument("--size-ratio", type=float, default=0.5,
                   help="stone side / 0.14 m for generated terrains (default %(default)s)")
    p.add_argument("--method", default=d.method, help="kin or dyn (default %(default)s)")
    p.add_argument("--adjust", action=argparse.BooleanOptionalAction,
                   default=d.adjust, help="learned target adjustment (default on)")
    p.add_argument("--alpha", type=float, default=d.alpha)
    p.add_argument("--beta", type=float, default=d.beta)
    p.add_argument("--max-iterations", type=cli.integer("--max-iterations", True),
                   default=d.max_iterations)
    p.add_argument("--max-rollouts", type=cli.integer("--max-rollouts", True),
                   default=d.max_rollouts, help="verification budget: stop, unsolved, after "
                   "this many verified plans (default: no cap)")
    p.add_argument("--max-candidates", type=cli.integer("--max-candidates", True),
                   default=d.max_candidates, help="plans per batched verification call "
                   "(default: 8 for environments searched in lock step on an accelerator, "
                   "else 1)")
    p.add_argument("--batch-envs", type=cli.integer("--batch-envs", True), default=None,
                   help="environments searched in lock step, their candidates verified in one "
                        "batched call (default: 1 on a CPU, 128 on an accelerator)")
    p.add_argument("--out", default="search_out", help="directory for plans, pictures, CSV")
    p.add_argument("--no-picture", action="store_true", help="skip the top-down PNG")
    p.add_argument("--video", metavar="FILE.gif",
                   help="render the verified plan as a GIF (one environment only; MuJoCo's "
                        "offscreen renderer, see mjxplan/video.py for the OpenGL needs)")
    return p


def main(argv: list[str] | None = None, summary: dict | None = None) -> int:
    """The CLI; ``summary`` (a dict), when given, receives ``seconds`` (the whole run, compile
    apart), ``compile_seconds`` and ``searches``."""
    import csv
    import sys
    from pathlib import Path

    args = parser().parse_args(argv)
    try:
        gait_lib.get(args.gait)
        check_method(args.method)
        if args.terrain:
            terrains = [(None, terrain_lib.load(args.terrain))]
        else:
            ratio = terrain_lib.check_ratio(args.size_ratio)
            terrains = [(s, None) for s in parse_seeds(args.env_seed)]
        if args.video and len(terrains) != 1:
            raise ValueError("--video needs a single environment (one --env-seed or --terrain)")
        if args.video and not args.video.lower().endswith(".gif"):
            raise ValueError(f"--video writes a GIF; give a .gif file name, got {args.video!r}")
        batch = args.batch_envs or (1 if jax.default_backend() == "cpu" else 128)
        alone = batch == 1 or len(terrains) == 1
        config = SearchConfig(gait=args.gait, method=args.method, adjust=args.adjust,
                              alpha=args.alpha, beta=args.beta,
                              max_iterations=args.max_iterations,
                              max_rollouts=args.max_rollouts,
                              max_candidates=args.max_candidates or (1 if alone else None))
        cli.enable_compilation_cache()
        num_stones = terrains[0][1].num_stones if args.terrain else 35
        planner = Planner(config, num_stones=num_stones)
    except (ValueError, networks.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    done = set()
    if csv_path.exists() and not args.terrain:
        with csv_path.open() as f:
            for row in csv.DictReader(f):
                done.add((row["env_seed"], row["gait"], row["size_ratio"], row["method"],
                          row["adjust"], row["alpha"], row["beta"]))
    todo = []
    for seed, terrain in terrains:
        key = (str(seed), args.gait, f"{args.size_ratio:g}", args.method, str(args.adjust),
               f"{args.alpha:g}", f"{args.beta:g}")
        if seed is not None and key in done:
            print(f"env {seed}: already in {csv_path}, skipped")
            continue
        todo.append((seed, terrain if terrain is not None else terrain_lib.from_seed(seed, ratio)))
    meta = {"gait": args.gait, "size_ratio": args.size_ratio, "method": args.method,
            "adjust": args.adjust, "alpha": args.alpha, "beta": args.beta}
    results: list[SearchResult] = []

    def report(seed, terrain, r, compile_s):
        results.append(r)
        _report(out, csv_path, seed, terrain, r, compile_s, meta, not args.no_picture)

    t_start = time.perf_counter()
    if batch == 1 or len(todo) == 1:
        for seed, terrain in todo:
            before = planner.compile_seconds
            r = planner.search(terrain)
            report(seed, terrain, r, planner.compile_seconds - before)
    else:
        before = planner.compile_seconds
        planner.compile_lock_step(todo[0][1], min(batch, len(todo)))
        compile_s = planner.compile_seconds - before
        planner.search_many([t for _, t in todo], on_result=lambda i, r: report(
            todo[i][0], todo[i][1], r, compile_s if i == 0 else 0.0))
    total = time.perf_counter() - t_start - planner.compile_seconds
    if summary is not None:
        summary.update(seconds=total, compile_seconds=planner.compile_seconds,
                       searches=len(todo))
    if len(todo) > 1:
        print(f"{sum(r.success for r in results)} / {len(todo)} plans found; {total:.1f} s "
              "in total "
              f"(compile apart: {planner.compile_seconds:.1f} s), {batch} environment(s) per "
              "batch")
    any_found = any(r.success for r in results)
    if args.video and any_found:                    # one environment (checked above)
        try:
            print(f"video: {video(planner, todo[0][1], results[0].footholds, args.video)}")
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    elif args.video:
        print("video: no verified plan to render", file=sys.stderr)
    return 0 if any_found or not todo else 1


if __name__ == "__main__":
    import sys
    sys.exit(main())
