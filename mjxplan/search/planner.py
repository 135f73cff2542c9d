"""The planner: compiled verification and learned scoring, shared by every search it runs.

``Planner(PlannerConfig(...))`` compiles what depends on the gait, the adjustment and the
verification batch shape; ``planner.search(terrain, SearchConfig(...))`` searches one terrain,
``planner.search_many(terrains, configs)`` many in lock step, their candidates verified in one
batched call per round. A sweep over methods and heuristic weights therefore compiles once per
gait and adjustment.

Shape legend: ``E`` environments, ``K`` candidates per search and call, ``T`` transitions,
``4`` feet.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import time
from typing import Callable, Sequence

import jax
import numpy as np

from mjxplan import controller as ctrl
from mjxplan import networks
from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.search import kinematics, scoring, tree
from mjxplan.search.config import PlannerConfig, SearchConfig
from mjxplan.search.tree import SearchResult


def _score_sizes(configs: Sequence[SearchConfig]) -> tuple[int, ...]:
    """The scorer's batch sizes that searches of ``configs`` use (``scoring.BUCKETS``, more
    for the paper's envelope)."""
    paper = any(c.scores and c.kinematics_name == "paper" for c in configs)
    return scoring.PAPER_BUCKETS if paper else scoring.BUCKETS


def _host_values(fn: Callable, *args):
    """``fn(*args)`` as numpy arrays on the host (run in ``search_many``'s worker thread)."""
    return jax.tree.map(np.asarray, fn(*args))


class Planner:
    """Holds the compiled pieces shared across searches (networks, scoring, verification).

    Args:
      config: what is compiled.
      classifier, predictor: the networks (default: those of ``config.networks`` for the gait,
        loaded when first needed: the predictor for the adjustment, both for learned scoring).
      num_stones: stones per terrain (the MJX scene's size).
    """

    def __init__(self, config: PlannerConfig, classifier: networks.TrainedModel | None = None,
                 predictor: networks.TrainedModel | None = None,
                 num_stones: int = terrain_lib.TerrainConfig().num_stones):
        self.config = config
        self.robot = robot_lib.load(num_stones=num_stones)
        if config.adjust and predictor is None:
            predictor = networks.load_default(config.gait, "predictor", config.networks)
        self.classifier, self.predictor = classifier, predictor
        self.verify_config = verify_lib.default_verify_config(config.gait)
        self.residual_fn = networks.adjustment_fn(predictor) if config.adjust else None
        self.params = ctrl.default_params(self.robot)
        self.compile_seconds = 0.0          # spent compiling so far
        self._verify = None                 # fn(terrain, footholds [K, T, 4, 3], n)
        self._verify_many: dict[int, Callable] = {}   # E -> the same over E terrains x K plans
        self._scorer: scoring.Scorer | None = None
        self._start_ready = False
        #: search_many's verification calls: count, seconds from dispatch to results on the
        #: host, seconds of those the host waited with no paused search left to run, chunks of
        #: paused searches run while a call was in flight
        self.lock_step_stats = {"calls": 0, "call_s": 0.0, "wait_s": 0.0,
                                "overlapped_chunks": 0}
        self._start_qpos = jax.jit(lambda t: terrain_lib.start_qpos(self.robot, t)[0])

    # -- compilation ------------------------------------------------------------------------
    def _compiled_verify(self, terrain: terrain_lib.Terrain, num_envs: int | None):
        """AOT-compiled verification of ``max_candidates`` plans on ``terrain`` (``num_envs``
        None) or of ``num_envs`` x ``max_candidates`` plans on as many terrains, each on the
        config's ``plants`` (``verify.robust``), as ``fn(terrain(s), footholds [B, T, 4, 3],
        num_transitions)`` -> ``Verification`` [B]."""
        cfg = self.config
        batched = num_envs is not None
        devices = self.verify_devices()
        # the plant named (nominal) must be among the successes: the plan's record is its run
        fn = verify_lib.make_robust_verify_fn(self.robot, self.verify_config, cfg.plants,
                                              cfg.quorum, self.residual_fn,
                                              batched_terrain=batched,
                                              require_first=cfg.plant != "randomized",
                                              devices=devices)
        b = cfg.max_candidates * (num_envs or 1)
        plants, keys = verify_lib.verification_plants(self.robot, cfg.plants, cfg.plant,
                                                      cfg.plant_seed)
        if batched:
            terrain = jax.tree.map(lambda x: np.repeat(np.asarray(x)[None], b, axis=0),
                                   terrain)
        place = functools.partial(verify_lib.replicated, devices)
        params, plants, keys = place((self.params, plants, keys))
        plans = np.zeros((b, cfg.max_transitions, 4, 3), np.float32)
        compiled = fn.lower(params, place(terrain), place(plans), place(np.zeros((), np.int32)),
                            plants, keys).compile()
        return lambda t, p, n: compiled(params, place(t), place(np.asarray(p, np.float32)),
                                        place(np.asarray(n, np.int32)), plants, keys)

    def verify_devices(self) -> list[jax.Device] | None:
        """The host CPU devices verification runs on (``PlannerConfig.verify_cores``,
        ``verify.host_devices``: None for the default device; a one-line ValueError where
        they cannot be used)."""
        return verify_lib.host_devices(self.config.verify_cores)

    def _timed(self, t0: float) -> float:
        dt = time.perf_counter() - t0
        self.compile_seconds += dt
        return dt

    def compile(self, terrain: terrain_lib.Terrain,
                configs: Sequence[SearchConfig] = ()) -> float:
        """Compiles the verification of ``max_candidates`` plans on one terrain, the start
        pose and, when one of ``configs`` needs it, the learned scoring; returns the seconds
        (0 when all done)."""
        if self._verify is not None and self._prepared(configs):
            return 0.0
        t0 = time.perf_counter()
        if self._verify is None:
            self._verify = self._compiled_verify(terrain, None)
        self._prepare(terrain, configs)
        return self._timed(t0)

    def compile_many(self, terrain: terrain_lib.Terrain, num_envs: int,
                     configs: Sequence[SearchConfig] = ()) -> float:
        """Compiles the verification of ``num_envs`` terrains x ``max_candidates`` plans, one
        of ``search_many``'s batch sizes (the largest is how many searches run at once), and
        what ``configs`` need; returns the seconds (0 when done)."""
        if num_envs in self._verify_many and self._prepared(configs):
            return 0.0
        t0 = time.perf_counter()
        if num_envs not in self._verify_many:
            self._verify_many[num_envs] = self._compiled_verify(terrain, num_envs)
        self._prepare(terrain, configs, lock_step=True)
        return self._timed(t0)

    def compile_lock_step(self, terrain: terrain_lib.Terrain, num_envs: int,
                          configs: Sequence[SearchConfig] = ()) -> float:
        """``compile_many`` for ``num_envs`` searches at once and, from 32 on, for a tail of
        about a sixteenth of them: the last rounds of a lock-step run, when few searches are
        left, then cost a small call rather than a full one. Returns the seconds."""
        sizes = {num_envs} | ({-(-num_envs // 16)} if num_envs >= 32 else set())
        return sum(self.compile_many(terrain, n, configs) for n in sorted(sizes, reverse=True))

    def _prepared(self, configs: Sequence[SearchConfig]) -> bool:
        """The start pose is compiled and so is the scorer, with the batch sizes of their
        envelopes, where ``configs`` need it."""
        return self._start_ready and (not any(c.scores for c in configs) or (
            self._scorer is not None and self._scorer.ready(_score_sizes(configs))))

    def _prepare(self, terrain: terrain_lib.Terrain, configs: Sequence[SearchConfig],
                 lock_step: bool = False) -> None:
        """The start pose's compilation and, for configs with learned scoring, the scorer
        (built for the first searches compiled: on the host CPU for lock step on an
        accelerator, else on the default device)."""
        if not self._start_ready:
            self.start_state(terrain)
            self._start_ready = True
        if any(c.scores for c in configs):
            if self._scorer is None:
                self.load_networks(configs)
                # In lock step on an accelerator the scoring runs on the host CPU: there it
                # does not queue behind the batched verification call on the device, which
                # the tree search of other searches overlaps (search_many). This process's
                # own CPU: under jax.distributed jax.devices("cpu") lists every process's.
                host = (jax.local_devices(backend="cpu")[0]
                        if lock_step and jax.default_backend() != "cpu" else None)
                self._scorer = scoring.Scorer(self.robot, self.classifier, self.predictor,
                                              host)
            self._scorer.compile(_score_sizes(configs))

    def load_networks(self, configs: Sequence[SearchConfig]) -> None:
        """Loads the shipped networks that ``configs`` need and were not given (both for
        learned scoring); a missing or mismatched checkpoint is a ``networks.CheckpointError``.
        Searches load them when first needed; an entry point calls this to fail early."""
        if any(c.scores for c in configs):
            self.classifier = (self.classifier
                               or networks.load_default(self.config.gait, "classifier",
                                                        self.config.networks))
            self.predictor = self.predictor or networks.load_default(
                self.config.gait, "predictor", self.config.networks)

    # -- one search's pieces ----------------------------------------------------------------
    def start_state(self, terrain: terrain_lib.Terrain) -> tuple[np.ndarray, np.ndarray, float]:
        """Predicted-state root: standing still on the start stones, as (state [22], base
        position [3], yaw)."""
        qpos = np.asarray(self._start_qpos(terrain))
        b = self.robot.ids.qpos_base
        q = qpos[self.robot.ids.joint_qpos].ravel()
        state = np.concatenate([[1.0, 0, 0, 0], q, np.zeros(6)]).astype(np.float32)
        return state, qpos[b:b + 3].astype(np.float32), 0.0

    def steps(self, terrain: terrain_lib.Terrain, config: SearchConfig,
              pauses: bool = False) -> tree.SearchSteps:
        """One search as a generator of verification requests (``tree.run``, with its
        ``pauses``); compile first (``compile`` with ``config``)."""
        centers = np.asarray(terrain.centers)
        present = np.asarray(terrain.present)
        goal = tuple(int(i) for i in np.asarray(terrain.goal))
        start = tuple(int(i) for i in np.asarray(terrain.start))
        graph = kinematics.KinematicGraph(self.robot, terrain, config.kinematics)
        pc = centers[present][:, :2]
        d_max = float(np.max(np.linalg.norm(pc[:, None] - pc[None], axis=-1)))
        goal_idx = np.asarray(goal)
        if config.scores and self._scorer is None:
            raise ValueError("this search config needs learned scoring: compile the planner "
                             "with it first (Planner.compile(terrain, [config]))")
        scorer = self._scorer if config.scores else None
        budget = self.config.max_transitions
        to_goal = graph.goal_distance(goal, budget) if config.reach_pruning else None

        def evaluate(node: tree.Node) -> tree.Expansion:
            """Kinematic successors (those within reach of the goal in the transitions left,
            with reach pruning), learned pruning (dyn) and heuristics, best first: the goal
            state, then by decreasing h (selection and simulation take the first)."""
            succ = graph.successors(node.stones)
            if to_goal is not None and len(succ):
                succ = succ[to_goal(succ) <= budget - node.depth - 1]
            if len(succ) == 0:
                return tree.Expansion(succ, np.zeros(0))
            h = scoring.h_goal(centers, succ, goal_idx, d_max)
            scored = None
            if scorer is not None:
                scored = scorer(node.state, node.pos, node.yaw, centers[np.asarray(node.stones)],
                                centers[succ])
                p = scoring.h_safety(scored["logits"])
                h = h + config.alpha * p + config.beta * scoring.h_accuracy(scored["residual"])
                if config.method == "dyn":
                    keep = p >= (self.classifier.config.threshold if config.t_feasible is None
                                 else config.t_feasible)
                    succ, h = succ[keep], h[keep]
                    scored = {k: v[keep] for k, v in scored.items()}
            order = np.lexsort((-h, ~np.all(succ == goal_idx, axis=-1)))     # stable
            succ, h = succ[order], h[order]
            if scored is not None:
                scored = {k: v[order] for k, v in scored.items()}
            return tree.Expansion(succ, h, scored)

        def reachable() -> bool:
            return graph.depth(start, goal, budget) is not None

        state, pos, yaw = self.start_state(terrain)
        root = tree.Node(stones=start, parent=-1, state=state, pos=pos, yaw=yaw)
        return tree.run(root, goal, centers, config, evaluate, reachable,
                        self.config.max_transitions, self.config.max_candidates, pauses)

    # -- searches ---------------------------------------------------------------------------
    def search(self, terrain: terrain_lib.Terrain,
               config: SearchConfig = SearchConfig()) -> SearchResult:
        """Searches a plan on ``terrain``; the wall time excludes compilation."""
        t0 = time.perf_counter()
        compile_s = self.compile(terrain, [config])
        steps = self.steps(terrain, config)
        try:
            request = next(steps)
            while True:
                request = steps.send(self._verify(terrain, request.footholds,
                                                  request.num_transitions))
        except StopIteration as stop:
            result = stop.value
        result.wall_seconds = time.perf_counter() - t0 - compile_s
        return result

    def search_many(self, terrains: Sequence[terrain_lib.Terrain],
                    configs: SearchConfig | Sequence[SearchConfig] = SearchConfig(),
                    on_result: Callable[[int, SearchResult], None] | None = None,
                    overlap: bool = True) -> list[SearchResult]:
        """Searches every terrain of ``terrains`` (same stone count) in lock step, as many at
        once as the largest compiled batch (``compile_lock_step``; compiled for all of them
        when none is). Each round, the candidates of every search that asks for a
        verification are verified in one call, of the smallest compiled batch that holds
        them. The call runs in a worker thread (on an accelerator its dispatch does not
        return before the rollouts' while loops end), and while it is in flight the searches
        that have no candidate yet run on in chunks of ``iterations_per_round`` iterations
        (``tree.run``'s pauses), round robin for as long as the call lasts and each at least
        one chunk per round. As a search ends, the next terrain takes its place. Each search
        is the same as alone (``search``).

        Args:
          configs: one ``SearchConfig`` for all, or one per terrain (so cells of a sweep share
            the calls).
          on_result: ``on_result(index, result)`` as each search ends.
          overlap: run the paused searches while a call is in flight (False: each round's
            due searches run after the call, as before 25aa588; the same results, for
            measuring what the overlap costs or saves).

        Returns:
          The results in the order of ``terrains``. A result's wall time is its own search
          time plus the whole duration of every verification call it took part in, from its
          dispatch to its results on the host (which may include one chunk of another
          search's tree search; compilation apart).
        """
        if isinstance(configs, SearchConfig):
            configs = [configs] * len(terrains)
        if len(configs) != len(terrains):
            raise ValueError(f"search_many needs one config per terrain ({len(terrains)}), "
                             f"got {len(configs)}")
        if not terrains:
            return []
        distinct = list(dict.fromkeys(configs))
        if not self._verify_many:
            self.compile_many(terrains[0], len(terrains), distinct)
        else:
            self.compile_many(terrains[0], max(self._verify_many), distinct)
        sizes = sorted(self._verify_many)
        k = self.config.max_candidates
        results: list[SearchResult | None] = [None] * len(terrains)
        own = [0.0] * len(terrains)
        steps: dict[int, tree.SearchSteps] = {}
        queue = collections.deque(range(len(terrains)))
        requests: dict[int, tree.VerifyRequest] = {}     # for the next call
        searching: collections.deque[int] = collections.deque()   # live, nothing to verify

        def advance(i: int, reply) -> None:
            """Runs search i to its next request, pause or end (``reply`` None to start it or
            after a pause)."""
            t0 = time.perf_counter()
            try:
                request = steps[i].send(reply)
                own[i] += time.perf_counter() - t0
                if request is None:
                    searching.append(i)
                else:
                    requests[i] = request
            except StopIteration as stop:
                own[i] += time.perf_counter() - t0
                results[i] = stop.value
                results[i].wall_seconds = own[i]
                del steps[i]
                if on_result is not None:
                    on_result(i, results[i])

        def refill() -> None:
            while queue and len(steps) < sizes[-1]:
                i = queue.popleft()
                steps[i] = self.steps(terrains[i], configs[i], pauses=True)
                advance(i, None)

        refill()
        stats = self.lock_step_stats
        with concurrent.futures.ThreadPoolExecutor(max_workers=1) as worker:
            while steps:
                due = list(searching)             # each gets a chunk this round
                searching.clear()
                if not requests:
                    for i in due:
                        advance(i, None)
                    refill()
                    continue
                order = list(requests)
                size = next(s for s in sizes if s >= len(order))
                fill = [order[j % len(order)] for j in range(size)]
                plans = np.concatenate([requests[i].footholds for i in fill])  # [E * K, T, 4, 3]
                tb = jax.tree.map(lambda *x: np.repeat(np.stack(x), k, axis=0),
                                  *[terrains[i] for i in fill])
                n = max(requests[i].num_transitions for i in order)
                requests.clear()
                t0 = time.perf_counter()
                call = worker.submit(_host_values, self._verify_many[size], tb, plans, n)
                # while the call is in flight: the round's due searches first, then any
                # search still paused, round robin (its next chunks); new ones take the
                # places of those that end
                while overlap and not call.done() and (due or searching):
                    advance(due.pop(0) if due else searching.popleft(), None)
                    stats["overlapped_chunks"] += 1
                    refill()
                t1 = time.perf_counter()
                v = call.result()
                dt = time.perf_counter() - t0
                stats["calls"] += 1
                stats["call_s"] += dt
                stats["wait_s"] += time.perf_counter() - t1
                for i in due:
                    advance(i, None)
                for slot, i in enumerate(order):
                    own[i] += dt
                    advance(i, jax.tree.map(lambda x: x[slot * k:(slot + 1) * k], v))
                refill()
        return results

    def search_all(self, terrains: Sequence[terrain_lib.Terrain],
                   configs: SearchConfig | Sequence[SearchConfig], batch_envs: int,
                   on_result: Callable[[int, SearchResult], None] | None = None,
                   overlap: bool = True) -> list[SearchResult]:
        """Searches every terrain: one at a time (``batch_envs`` 1, or one terrain) or
        ``batch_envs`` at a time in lock step (``compile_lock_step`` + ``search_many``), as the
        entry points choose with ``cli.default_batching``. ``on_result(index, result)`` as each
        search ends; ``overlap``: as ``search_many``'s."""
        if isinstance(configs, SearchConfig):
            configs = [configs] * len(terrains)
        if batch_envs == 1 or len(terrains) <= 1:
            results = []
            for i, (t, c) in enumerate(zip(terrains, configs)):
                results.append(self.search(t, c))
                if on_result is not None:
                    on_result(i, results[-1])
            return results
        self.compile_lock_step(terrains[0], min(batch_envs, len(terrains)),
                               list(dict.fromkeys(configs)))
        return self.search_many(terrains, configs, on_result, overlap)

