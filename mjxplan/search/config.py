"""The planner's two configs: what is compiled (``PlannerConfig``) and what steers one search
(``SearchConfig``, with its ``KinematicLimits``). The search CLI's flags are generated from
their fields (``mjxplan.cli.add_config_arguments``)."""

from __future__ import annotations

import dataclasses

from mjxplan import gait as gait_lib
from mjxplan import verify as verify_lib
from mjxplan.search.kinematics import KinematicLimits

METHODS = ("kin", "dyn")


def check_method(method: str) -> str:
    """``method`` if it is one of METHODS, else a one-line ValueError."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    return method


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """What a ``Planner`` compiles: the verification rollout and its batch shape.

    Attributes:
      gait: jump or trot.
      adjust: learned target adjustment in the verification rollouts.
      max_transitions: the longest plan verified; shorter ones are padded (standing on the
        goal) up to the longest plan of their verification call.
      max_candidates: plans per search in one batched verification call: a search verifies
        at once when this many candidates are pending. The entry points choose it per backend
        (``cli.default_batching``: 1 on a CPU and for one search alone, 8 in lock step on an
        accelerator).
      plant: the simulated robot a candidate is verified on first: nominal (the paper's
        simulator), ideal (the controller's own model, plants 1 only) or randomized.
      plants: robust verification: each candidate is verified on this many plants in the
        same call, the first plant and plants - 1 randomized samples (the same for every
        candidate); the entry points choose it per backend (``cli.default_batching``).
      plant_quorum: a candidate passes when it succeeds on this many of its plants (None:
        ``verify.default_quorum``, three quarters of them rounded up).
      plant_seed: the key of the randomized plants.
      networks: the classifier and predictor: a shipped set (randomized, trained on
        randomized plants; ideal, trained on the ideal plant) or a directory of
        ``python -m mjxplan.train --out``.
      verify_cores: where verification runs: 0 on the default device (the accelerator, or
        the CPU as one device); N >= 1 on N of the host's CPU devices, each call's rollouts
        split across them, one core each (``verify.split_across``; the process must have
        them, ``jax_num_cpu_devices``, which the search CLI sets; on a CPU backend only:
        beside an accelerator it crashed, ``Planner.verify_devices``). The entry points
        choose it per backend (``cli.default_batching``).
    """

    gait: str = "jump"
    adjust: bool = True
    max_transitions: int = 8
    max_candidates: int = 1
    plant: str = "nominal"
    plants: int = 1
    plant_quorum: int | None = None
    plant_seed: int = 0
    networks: str = "randomized"
    verify_cores: int = 0

    def __post_init__(self):
        gait_lib.get(self.gait)
        for name in ("max_transitions", "max_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.verify_cores < 0:
            raise ValueError(f"verify_cores must be 0 or positive, got {self.verify_cores}")
        verify_lib.check_plants(self.plant, self.plants, self.plant_quorum)

    @property
    def quorum(self) -> int:
        """The plants a candidate must succeed on."""
        return verify_lib.check_plants(self.plant, self.plants, self.plant_quorum)


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """What steers one search (``Planner.search(terrain, config)``); changing it recompiles
    nothing.

    Attributes:
      method: kin (kinematic pruning only) or dyn (kinematic + learned dynamic pruning).
      alpha: weight of h_safety in the heuristic.
      beta: weight of h_accuracy in the heuristic.
      max_iterations: iteration budget.
      max_rollouts: verification budget: the search ends, unsolved, once this many plans
        have been verified (None: no cap, the paper's setting). Checked between verification
        calls, so with several candidates per call it may overshoot by fewer than
        max_candidates. Verification is what costs on an accelerator (about 2 s a call,
        whatever its size), so a cap bounds the searches that would otherwise verify over a
        thousand plans in a row and fail.
      max_idle_iterations: the search ends, unsolved, once this many iterations in a row have
        produced no new candidate plan (counted from the start or the last new candidate;
        None: no such budget, the paper's setting). Searches that find no candidate at all
        otherwise run all ``max_iterations`` (not in the paper).
      ucb_c: UCB exploration constant.
      n_sim: greedy simulation steps (see mjxplan.search.tree for why 5).
      t_feasible: pruning threshold on the feasibility score sigmoid(logit / 5) (None: the
        classifier's operating point, ``NetworkConfig.threshold``: the paper's 0.65 for the
        ideal set, 0.57, a success probability of 0.8, for the randomized one).
      iterations_per_round: iterations between batched verification calls.
      kinematics: the kinematic envelope (``KinematicLimits``), or its name (paper or
        compact: ``KinematicLimits.named``).
      reach_pruning: also prune successors from which the goal is out of kinematic reach
        within the plan's remaining transitions (``PlannerConfig.max_transitions`` less the
        depth; ``kinematics.GoalDistance``, the paper envelope only; not in the paper). It
        removes only successors no candidate can pass through, and keeps the greedy
        simulation out of dead ends around missing stones (see mjxplan.search.tree).
      prune_failed_prefix: after a rejected candidate, prune its plan up to the transition
        where it first failed on the first of its plants (``verify.failure_cause``): the tree
        node there is marked dead, and a later candidate that starts with the same
        transitions is rejected without a rollout (``SearchResult.prefix_rejections``). With
        the first plant required (the planner's default, ``PlannerConfig.plant`` nominal or
        ideal) such a plan would fail there on that plant again, up to the controller's
        preview of the footholds after it (off by default: not in the paper, which only
        backs the rejection's penalty up the path). Measured (README, jump, 7 cm, K = 8, 24
        seeds): 21 searches unchanged, no seed gained.
    """

    method: str = "dyn"
    alpha: float = 0.0
    beta: float = 0.0
    max_iterations: int = 10000
    max_rollouts: int | None = None
    max_idle_iterations: int | None = None
    ucb_c: float = 0.01
    n_sim: int = 5
    t_feasible: float | None = None
    iterations_per_round: int = 16
    kinematics: KinematicLimits = KinematicLimits()
    reach_pruning: bool = True
    prune_failed_prefix: bool = False

    def __post_init__(self):
        check_method(self.method)
        if isinstance(self.kinematics, str):
            object.__setattr__(self, "kinematics", KinematicLimits.named(self.kinematics))
        for name in ("max_iterations", "iterations_per_round"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.max_rollouts is not None and self.max_rollouts < 1:
            raise ValueError(f"max_rollouts must be positive, got {self.max_rollouts}")
        if self.max_idle_iterations is not None and self.max_idle_iterations < 1:
            raise ValueError(f"max_idle_iterations must be positive, got "
                             f"{self.max_idle_iterations}")
        if self.n_sim < 0:
            raise ValueError(f"n_sim must not be negative, got {self.n_sim}")

    @property
    def scores(self) -> bool:
        """The search runs the learned scoring (dyn pruning, or a learned heuristic term)."""
        return self.method == "dyn" or bool(self.alpha) or bool(self.beta)

    @property
    def kinematics_name(self) -> str:
        """The kinematic envelope's name (paper or compact)."""
        return self.kinematics.kinematics
