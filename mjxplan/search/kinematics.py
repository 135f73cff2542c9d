"""Successors of a search state and the kinematic rules that prune them (host numpy, per node).

A search state is the stone under each foot (FL, FR, RL, RR). Its successors are the Cartesian
product of each foot's stones within ``reach`` of its current stone (``neighbour_table``), minus
those the rules of ``kinematic_mask`` reject: two feet on one stone, crossing legs, a stance the
legs cannot span, a transition too long. ``kinematic_depth`` checks by breadth-first search that
the goal can be reached at all.

Shape legend: ``S`` stones, ``M`` successors, ``T`` transitions, ``4`` feet.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib


@dataclasses.dataclass(frozen=True)
class KinematicLimits:
    """The kinematic envelope of a transition.

    Attributes:
      reach_factor: a foot may move to stones within this x the straight-leg reach (0.43 m).
      stance_tolerance: largest horizontal distance (m) of a foot from its nominal place
        relative to the stance centroid.
      min_width: smallest left-right foot separation (m).
      min_length: smallest front-rear foot separation (m).
      max_centroid_step: largest stance-centroid displacement per transition (m).

    The limits are loose on purpose: the learned pruning judges what the controller can do.
    Measured by breadth-first search over kinematic states (``kinematic_depth``), seeds 0-49:
    reach 0.55 (0.23 m) leaves the goal out of reach on seeds 0 and 6 at ratio 0.50 (the
    centre jitter makes one-column moves up to 0.26 m long); reach 0.65 with stance tolerance
    0.12 and centroid step 0.25 left it out of reach on 11 seeds at ratio 0.50 and 10 at 0.70
    (rows of missing stones need a wider stance or a two-column move); 0.80 / 0.16 / 0.35 reach
    it on all 50 at both ratios, and the 10 seeds that had failed at 0.50 were then all solved
    and verified (jump, dyn + adjust).
    """

    reach_factor: float = 0.80
    stance_tolerance: float = 0.16
    min_width: float = 0.08
    min_length: float = 0.20
    max_centroid_step: float = 0.35


def straight_leg_reach(robot: robot_lib.Robot) -> float:
    """Thigh plus shank length (m)."""
    kin = robot.kin
    return float(np.linalg.norm(np.asarray(kin.calf)[0]) + np.linalg.norm(np.asarray(kin.foot)[0]))


def nominal_stance_xy(robot: robot_lib.Robot) -> np.ndarray:
    """[4, 2] the nominal feet (base frame, xy) relative to their centroid."""
    nominal = np.asarray(robot.nominal_feet)[:, :2]
    return nominal - nominal.mean(0)


def neighbour_table(terrain: terrain_lib.Terrain, reach: float) -> list[np.ndarray]:
    """For every stone, the present stones whose centre is within ``reach`` (xy), itself
    included."""
    c = np.asarray(terrain.centers)[:, :2]
    present = np.asarray(terrain.present)
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    return [np.where(present & (d[i] <= reach))[0] for i in range(len(c))]


def kinematic_mask(centers: np.ndarray, current: np.ndarray, successors: np.ndarray,
                   nominal_xy: np.ndarray, limits: KinematicLimits) -> dict[str, np.ndarray]:
    """Kinematic pruning rules for successors [M, 4] of the state ``current`` [4].

    Args:
      centers: [S, 3] stone top centres.
      nominal_xy: [4, 2] ``nominal_stance_xy``.

    Returns:
      A dict of [M] bool arrays, True where the rule *rejects*: ``shared_stone``, ``crossing``,
      ``stance`` (a foot too far from its nominal place around the stance centroid),
      ``too_long`` (the centroid moves more than ``max_centroid_step``), and ``no_move`` (the
      state itself).
    """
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
      successors_of: ``state tuple -> successors [M, 4]``, e.g. ``KinematicGraph.successors``.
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
        self.neighbours = neighbour_table(terrain, limits.reach_factor * straight_leg_reach(robot))
        self.nominal_xy = nominal_stance_xy(robot)
        self.limits = limits
        self._cache: dict[tuple, np.ndarray] = {}

    def successors(self, stones: tuple) -> np.ndarray:
        """[M, 4] kinematically feasible successors of the state ``stones``."""
        if stones not in self._cache:
            self._cache[stones] = successors(self.neighbours, self.centers, np.asarray(stones),
                                             self.nominal_xy, self.limits)
        return self._cache[stones]


def pad_plan(plan: np.ndarray, length: int) -> np.ndarray:
    """Stone plan [T, 4] padded to ``length`` transitions by standing on its last stones."""
    if len(plan) >= length:
        return plan[:length]
    return np.concatenate([plan, np.repeat(plan[-1:], length - len(plan), 0)])
