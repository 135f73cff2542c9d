"""Successors of a search state and the kinematic rules that prune them (host numpy, per node).

A search state is the stone under each foot (FL, FR, RL, RR). Its successors are the Cartesian
product of each foot's stones within reach of its current stone (``neighbour_table``), minus
those the rules of ``kinematic_mask`` reject. Two envelopes, by name (``KinematicLimits``,
``--kinematics``):

- ``compact`` (ours, the default): two feet on one stone, crossing legs, a stance the legs
  cannot span, a transition too long.
- ``paper`` (the paper's code): a foot moves less than 0.269 m (3-D, between stone centres),
  legs may not cross (a segment test), and nothing else: two feet may share a stone.

``kinematic_depth`` checks by breadth-first search that the goal can be reached at all (for the
paper envelope over all states at once: ``paper_depth``). ``GoalDistance`` gives, for the paper
envelope, every state's fewest transitions to the goal, which reach pruning
(``SearchConfig.reach_pruning``) compares with the transitions a plan has left.

Shape legend: ``S`` stones, ``M`` successors, ``T`` transitions, ``4`` feet.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib

#: The kinematic envelopes by name (``KinematicLimits.kinematics``).
ENVELOPES = ("paper", "compact")
#: The fields only the compact envelope reads (the paper's reads ``max_step``).
COMPACT_FIELDS = ("reach_factor", "stance_tolerance", "min_width", "min_length",
                  "max_centroid_step")


def check_kinematics(name: str) -> str:
    """``name`` if it is one of ENVELOPES, else a one-line ValueError."""
    if name not in ENVELOPES:
        raise ValueError(f"unknown kinematics {name!r}; expected one of {', '.join(ENVELOPES)}")
    return name


@dataclasses.dataclass(frozen=True)
class KinematicLimits:
    """The kinematic envelope of a transition.

    Attributes:
      kinematics: the envelope: compact (ours: reach_factor and the stance limits) or paper
        (the paper's code: each foot's step, 3-D between stone centres, below max_step;
        crossing legs rejected by a segment test; shared stones allowed; nothing else).
      max_step: paper only: a foot may move to stones whose centre is less than this (m,
        3-D) from its current stone's centre: the paper's 0.55 x 0.489 m, the straight-leg
        foot's distance from the base origin.
      reach_factor: compact only: a foot may move to stones within this x the straight-leg
        reach (thigh plus shank, 0.43 m), in xy.
      stance_tolerance: compact only: largest horizontal distance (m) of a foot from its
        nominal place relative to the stance centroid.
      min_width: compact only: smallest left-right foot separation (m).
      min_length: compact only: smallest front-rear foot separation (m).
      max_centroid_step: compact only: largest stance-centroid displacement per transition
        (m).

    The compact limits are loose on purpose: the learned pruning judges what the controller
    can do. Measured by breadth-first search over kinematic states (``kinematic_depth``),
    seeds 0-49: reach 0.55 x 0.43 m = 0.23 m in xy (the paper's factor, but the paper's reach
    is 0.55 x 0.489 m = 0.269 m in 3-D: the paper envelope) leaves the goal out of reach on
    seeds 0 and 6 at ratio 0.50 (the centre jitter makes one-column moves up to 0.26 m long);
    reach 0.65 with stance tolerance 0.12 and centroid step 0.25 left it out
    of reach on 11 seeds at ratio 0.50 and 10 at 0.70 (rows of missing stones need a wider
    stance or a two-column move); 0.80 / 0.16 / 0.35 reach it on all 50 at both ratios, and
    the 10 seeds that had failed at 0.50 were then all solved and verified (jump, dyn +
    adjust).

    The paper envelope, measured the same way (within 8 transitions, seeds 0-49): the goal is
    out of reach on seed 39 at ratios 0.50 and 0.70 (the RR foot's stones within 0.269 m are
    gone), within 4-7 transitions on the other 49. Successors of the start state, seeds 0-9:
    paper 399-1 860 (median 690) at ratio 0.50 and 287-1 447 (842) at 0.70; compact 86-228
    (177) and 86-226 (160). The nodes a search scores have more: in 200 iterations of a
    search whose candidates all failed (h_goal only, the same 20 terrains), median 1 093
    successors, 54 % of the nodes above 1 024, at most 5 368 (compact: 169, at most 426).
    """

    kinematics: str = "compact"
    max_step: float = 0.269
    reach_factor: float = 0.80
    stance_tolerance: float = 0.16
    min_width: float = 0.08
    min_length: float = 0.20
    max_centroid_step: float = 0.35

    def __post_init__(self):
        check_kinematics(self.kinematics)
        if self.kinematics == "paper":
            unused = [f for f in COMPACT_FIELDS if getattr(self, f) != _DEFAULTS[f]]
        else:
            unused = ["max_step"] if self.max_step != _DEFAULTS["max_step"] else []
        if unused:
            other = "compact" if self.kinematics == "paper" else "paper"
            raise ValueError(f"{', '.join(unused)} applies to the {other} kinematics only, not "
                             f"to {self.kinematics}")
        if self.max_step <= 0:
            raise ValueError(f"max_step must be positive, got {self.max_step}")

    @classmethod
    def named(cls, name: str) -> "KinematicLimits":
        """The envelope ``name`` (paper or compact) with its default limits; an unknown name
        is a one-line ValueError."""
        return cls(kinematics=check_kinematics(name))

    @classmethod
    def paper(cls) -> "KinematicLimits":
        """The paper's envelope."""
        return cls(kinematics="paper")

    @classmethod
    def compact(cls) -> "KinematicLimits":
        """Ours (the default)."""
        return cls(kinematics="compact")


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(KinematicLimits)}


def straight_leg_reach(robot: robot_lib.Robot) -> float:
    """Thigh plus shank length (m)."""
    kin = robot.kin
    return float(np.linalg.norm(np.asarray(kin.calf)[0]) + np.linalg.norm(np.asarray(kin.foot)[0]))


def nominal_stance_xy(robot: robot_lib.Robot) -> np.ndarray:
    """[4, 2] the nominal feet (base frame, xy) relative to their centroid."""
    nominal = np.asarray(robot.nominal_feet)[:, :2]
    return nominal - nominal.mean(0)


def neighbour_table(terrain: terrain_lib.Terrain, reach: float,
                    three_d: bool = False) -> list[np.ndarray]:
    """For every stone, the present stones whose centre is within ``reach`` (xy), itself
    included; with ``three_d``, those less than ``reach`` away in 3-D (the paper's rule)."""
    present = np.asarray(terrain.present)
    if three_d:
        within = paper_reach(np.asarray(terrain.centers), reach)
        return [np.where(present & within[i])[0] for i in range(len(present))]
    c = np.asarray(terrain.centers)[:, :2]
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    return [np.where(present & (d[i] <= reach))[0] for i in range(len(c))]


def paper_reach(centers: np.ndarray, max_step: float) -> np.ndarray:
    """[S, S] bool: stone j's centre lies less than ``max_step`` from stone i's in 3-D (the
    paper's reach rule; ``paper_mask`` rejects the rest)."""
    c = np.asarray(centers)
    return np.linalg.norm(c[None] - c[:, None], axis=-1) < max_step


def _orientation(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """[...] z of (b - a) x (c - a) for points [..., 2]: > 0 when a, b, c turn
    counterclockwise."""
    return ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
            - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))


def segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """[...] whether segment a-b properly crosses segment c-d (points [..., 2], broadcast):
    each segment's ends lie strictly on either side of the other's line. Segments that only
    touch (an end on the other segment, a shared end, collinear overlap) or are points do not
    cross."""
    return ((_orientation(a, b, c) * _orientation(a, b, d) < 0)
            & (_orientation(c, d, a) * _orientation(c, d, b) < 0))


def paper_mask(centers: np.ndarray, current: np.ndarray, successors: np.ndarray,
               max_step: float) -> dict[str, np.ndarray]:
    """The paper's kinematic rules for successors [M, 4] of ``current`` [4] (``kinematic_mask``
    for the paper envelope).

    Returns:
      A dict of [M] bool arrays, True where the rule *rejects*: ``too_far`` (a foot's stone
      centre ``max_step`` or more from its current one, 3-D), ``crossing`` (in xy, the left
      legs' segment FL-RL crosses the right legs' FR-RR, or the front legs' FL-FR crosses the
      rear legs' RL-RR: ``segments_cross``), ``no_move`` (the state itself). Two feet may
      share a stone.
    """
    step = np.linalg.norm(centers[successors] - centers[current][None], axis=-1)   # [M, 4]
    p = centers[successors][..., :2]
    return {"too_far": np.any(step >= max_step, axis=-1),
            "crossing": legs_cross(p[:, 0], p[:, 1], p[:, 2], p[:, 3]),
            "no_move": np.all(successors == current, axis=-1)}


def legs_cross(fl: np.ndarray, fr: np.ndarray, rl: np.ndarray, rr: np.ndarray) -> np.ndarray:
    """[...] the paper's crossing-leg test on feet (xy) [..., 2]: the left legs' segment FL-RL
    crosses the right legs' FR-RR, or the front legs' FL-FR crosses the rear legs' RL-RR."""
    return segments_cross(fl, rl, fr, rr) | segments_cross(fl, fr, rl, rr)


#: ``paper_depth`` searches all states of at most this many present stones at once (their
#: number to the fourth, as float32: 21 MB at 48); larger terrains take the state-by-state BFS.
MAX_DENSE_STONES = 48


def paper_depth(centers: np.ndarray, present: np.ndarray, start: tuple, goal: tuple,
                max_step: float, max_depth: int) -> int | None:
    """``kinematic_depth`` under the paper envelope, over all states at once
    (``GoalDistance``): the same depths as the breadth-first search over ``successors``
    (checked in the tests), which took 33-330 s a terrain here (seeds 0-3 at ratio 0.50: 9 000-
    62 000 states of about 900 successors each); this takes about a second.

    Args:
      centers: [S, 3] stone centres; present: [S] bool.

    Returns:
      The fewest transitions, or None when the goal is not reachable within ``max_depth``
      (or a start or goal stone is absent).
    """
    return GoalDistance(centers, present, goal, max_step, max_depth).depth(start)


class GoalDistance:
    """The fewest transitions from every state to one goal under the paper envelope, within
    ``max_depth`` (a breadth-first search backwards from the goal over all states at once).

    The paper's only rule that couples a state to its successor is each foot's reach, which is
    symmetric, so the states one transition before a set F of states are the product of the
    feet's reach relations applied to F (four tensor contractions of the [n]^4 indicator of F
    with the [n, n] reach matrix of the n present stones). A state is entered only when its
    legs do not cross, so only such states pass the search on; the others (a start, say) still
    get their distance.

    Args:
      centers: [S, 3] stone centres; present: [S] bool; goal: the goal stones.
    """

    def __init__(self, centers: np.ndarray, present: np.ndarray, goal: tuple,
                 max_step: float, max_depth: int):
        self.max_depth = max_depth
        idx = np.flatnonzero(present)
        n = len(idx)
        self._where = np.full(len(present), -1)
        self._where[idx] = np.arange(n)
        #: [n]^4 transitions to the goal; max_depth + 1 where it is farther or out of reach
        self.table = np.full((n,) * 4, max_depth + 1, np.uint8)
        g = tuple(self._where[list(goal)])
        if min(g) < 0:
            return
        c = np.asarray(centers)[idx]
        reach = paper_reach(c, max_step).astype(np.float32)
        xy = c[:, :2]
        valid = np.empty((n,) * 4, bool)
        for i in range(n):                          # FL on stone i; FR, RL, RR broadcast
            valid[i] = ~legs_cross(xy[i], xy[:, None, None], xy[None, :, None],
                                   xy[None, None, :])
        seen = np.zeros((n,) * 4, bool)
        seen[g] = True
        self.table[g] = 0
        frontier = (seen & valid).astype(np.float32)
        for depth in range(1, max_depth + 1):
            if not frontier.any():
                break
            before = frontier
            for _ in range(4):      # contracts the leading (foot) axis, appends its neighbour
                before = np.tensordot(before, reach, axes=([0], [0]))
            before = (before > 0) & ~seen
            self.table[before] = depth
            seen |= before
            frontier = (before & valid).astype(np.float32)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """[M] transitions from states [M, 4] (stone indices) to the goal; ``max_depth`` + 1
        where farther or out of reach (a state on an absent stone too)."""
        w = self._where[np.asarray(states)]
        out = np.full(len(w), self.max_depth + 1, np.uint8)
        ok = np.all(w >= 0, axis=-1)
        out[ok] = self.table[tuple(w[ok].T)]
        return out

    def depth(self, start: tuple) -> int | None:
        """Transitions from ``start`` to the goal, None beyond ``max_depth`` (``kinematic_depth``)."""
        d = int(self(np.asarray([start]))[0])
        return d if d <= self.max_depth else None


def kinematic_mask(centers: np.ndarray, current: np.ndarray, successors: np.ndarray,
                   nominal_xy: np.ndarray, limits: KinematicLimits) -> dict[str, np.ndarray]:
    """Kinematic pruning rules for successors [M, 4] of the state ``current`` [4].

    Args:
      centers: [S, 3] stone top centres.
      nominal_xy: [4, 2] ``nominal_stance_xy`` (compact only).

    Returns:
      A dict of [M] bool arrays, True where the rule *rejects*. Compact: ``shared_stone``,
      ``crossing`` (left-right or front-rear separation below ``min_width`` / ``min_length``),
      ``stance`` (a foot too far from its nominal place around the stance centroid),
      ``too_long`` (the centroid moves more than ``max_centroid_step``), and ``no_move`` (the
      state itself). Paper: ``paper_mask``'s.
    """
    if limits.kinematics == "paper":
        return paper_mask(centers, current, successors, limits.max_step)
    p = centers[successors][..., :2]                                    # [M, 4, 2]
    s = np.sort(successors, axis=-1)
    shared = np.any(s[:, 1:] == s[:, :-1], axis=-1)
    fl, fr, rl, rr = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    crossing = ((fl[:, 1] - fr[:, 1] < limits.min_width) | (rl[:, 1] - rr[:, 1] < limits.min_width)
                | (fl[:, 0] - rl[:, 0] < limits.min_length)
                | (fr[:, 0] - rr[:, 0] < limits.min_length))
    centroid = p.mean(1)
    rel = p - centroid[:, None]
    stance = np.any(np.linalg.norm(rel - nominal_xy, axis=-1) > limits.stance_tolerance, axis=-1)
    c0 = centers[current][:, :2].mean(0)
    too_long = np.linalg.norm(centroid - c0, axis=-1) > limits.max_centroid_step
    no_move = np.all(successors == current, axis=-1)
    return {"shared_stone": shared, "crossing": crossing, "stance": stance,
            "too_long": too_long, "no_move": no_move}


def successors(neighbours: list[np.ndarray], centers: np.ndarray, current: np.ndarray,
               nominal_xy: np.ndarray, limits: KinematicLimits) -> np.ndarray:
    """Kinematically feasible successor states [M, 4] of ``current`` [4]."""
    grids = np.meshgrid(*[neighbours[int(i)] for i in current], indexing="ij")
    cand = np.stack([g.ravel() for g in grids], axis=-1)
    bad = kinematic_mask(centers, current, cand, nominal_xy, limits)
    keep = ~np.any(np.stack(list(bad.values())), axis=0)
    return cand[keep]


def kinematic_depth(successors_of: Callable[[tuple], np.ndarray], start: tuple, goal: tuple,
                    max_depth: int) -> int | None:
    """Fewest transitions from ``start`` to ``goal`` (stone 4-tuples) through kinematically
    feasible states, by breadth-first search over distinct states, or None when the goal is
    not reachable within ``max_depth``. A bound for both methods: learned pruning only removes
    successors. (The MCTS tree does not merge equal states, so on a terrain whose goal is out
    of reach it would spend its whole budget re-expanding a few dozen.)

    Args:
      successors_of: ``state tuple -> successors [M, 4]``, e.g. ``KinematicGraph.successors``
        (of a paper-envelope graph, ``KinematicGraph.depth`` answers the same depth hundreds
        of times faster, through ``paper_depth``).
    """
    if start == goal:
        return 0
    frontier, seen = {start}, {start}
    for depth in range(1, max_depth + 1):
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


class KinematicGraph:
    """The kinematic successors of one terrain's states under ``limits``, computed once per
    state (the MCTS and ``kinematic_depth`` share them)."""

    def __init__(self, robot: robot_lib.Robot, terrain: terrain_lib.Terrain,
                 limits: KinematicLimits):
        self.centers = np.asarray(terrain.centers)
        if limits.kinematics == "paper":
            self.neighbours = neighbour_table(terrain, limits.max_step, three_d=True)
        else:
            self.neighbours = neighbour_table(terrain,
                                              limits.reach_factor * straight_leg_reach(robot))
        self.nominal_xy = nominal_stance_xy(robot)
        self.limits = limits
        self.present = np.asarray(terrain.present)
        #: depths come from ``paper_depth`` (the paper envelope on a terrain small enough)
        self.dense = (limits.kinematics == "paper"
                      and int(self.present.sum()) <= MAX_DENSE_STONES)
        self._cache: dict[tuple, np.ndarray] = {}
        self._distances: dict[tuple, GoalDistance] = {}

    def successors(self, stones: tuple) -> np.ndarray:
        """[M, 4] kinematically feasible successors of the state ``stones``."""
        if stones not in self._cache:
            self._cache[stones] = successors(self.neighbours, self.centers, np.asarray(stones),
                                             self.nominal_xy, self.limits)
        return self._cache[stones]

    def goal_distance(self, goal: tuple, max_depth: int) -> GoalDistance | None:
        """The ``GoalDistance`` table to ``goal`` (computed once), or None where the graph is
        not dense (the compact envelope, or a terrain too large)."""
        if not self.dense:
            return None
        key = (goal, max_depth)
        if key not in self._distances:
            self._distances[key] = GoalDistance(self.centers, self.present, goal,
                                                self.limits.max_step, max_depth)
        return self._distances[key]

    def depth(self, start: tuple, goal: tuple, max_depth: int) -> int | None:
        """``kinematic_depth`` from ``start`` to ``goal`` on this graph."""
        if self.dense:
            return self.goal_distance(goal, max_depth).depth(start)
        return kinematic_depth(self.successors, start, goal, max_depth)


def pad_plan(plan: np.ndarray, length: int) -> np.ndarray:
    """Stone plan [T, 4] padded to ``length`` transitions by standing on its last stones."""
    if len(plan) >= length:
        return plan[:length]
    return np.concatenate([plan, np.repeat(plan[-1:], length - len(plan), 0)])
