"""Monte Carlo tree search over stepping stones with kinematic and learned dynamic pruning, and
batched verification of candidate plans in MJX (DESIGN.md §8; the paper's Algorithms 1-2).

- ``kinematics``: successors of a state and the kinematic rules (``KinematicLimits``).
- ``scoring``: the heuristics and the batched learned scoring of successors.
- ``tree``: the MCTS steps (select, expand, simulate, backup) and the search loop.
- ``planner``: ``Planner``, the compiled scorer and verifier; ``search`` and ``search_many``.
- ``config``: ``PlannerConfig`` (what is compiled) and ``SearchConfig`` (what steers).
- ``__main__``: the CLI, ``python -m mjxplan.search``.

Example::

    from mjxplan import search, terrain
    planner = search.Planner(search.PlannerConfig(gait="jump"))
    result = planner.search(terrain.from_seed(0, 0.5), search.SearchConfig(method="dyn"))
"""

from mjxplan.search.config import METHODS, PlannerConfig, SearchConfig, check_method
from mjxplan.search.kinematics import (GoalDistance, KinematicGraph, KinematicLimits,
                                       kinematic_depth, kinematic_mask, neighbour_table, pad_plan,
                                       straight_leg_reach, successors)
from mjxplan.search.planner import Planner
from mjxplan.search.scoring import h_accuracy, h_goal, h_safety, score_successors
from mjxplan.search.tree import Node, SearchResult, VerifyRequest

__all__ = ["METHODS", "GoalDistance", "KinematicGraph", "KinematicLimits", "Node", "Planner",
           "PlannerConfig", "SearchConfig", "SearchResult", "VerifyRequest", "check_method", "h_accuracy",
           "h_goal", "h_safety", "kinematic_depth", "kinematic_mask", "neighbour_table",
           "pad_plan", "score_successors", "straight_leg_reach", "successors"]
