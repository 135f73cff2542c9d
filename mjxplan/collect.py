"""``python -m mjxplan.collect``: randomized flat-ground transitions, in parallel, as a dataset.

Every environment walks one long random contact plan (``PlanDistribution``) under the
controller; a cycle that ends in a collision, fall or NaN resets that environment to standing
and its plan goes on from there, inside the compiled rollout (``RolloutConfig.reset_on_failure``),
so no simulated cycle is wasted. One round (``--num-envs`` environments x ``--plan-length``
transitions) is one shard; round ``k`` uses the PRNG key ``fold_in(key(seed), k)``, so a rerun
with the same arguments skips the finished shards and the resumed dataset equals an
uninterrupted one. The batch is sharded across every device (``jax.sharding`` mesh over
the environment axis); with one device, or on CPU, the same code runs unsharded.

Several processes or hosts (``--coordinator HOST:PORT --num-processes N --process-id I``,
``mjxplan.distributed``): the mesh spans every process's devices, so a round is still one
global batch of ``--num-envs`` environments; each process writes the environments it holds as
``shard_0000k.envsA-B.npz`` (``part_path``), and once every process is done process 0 joins
each round's parts into ``shard_0000k.npz`` (``merge_parts``), the file a one-process run
writes. A rerun with any number of processes skips every round whose parts (or whole shard)
are there; a killed process loses only the rounds it had not written. The dataset equals a
one-process run's on the same total number of devices (the per-device batch sets XLA's
vectorisation on a CPU; ``tests/test_distributed.py``).

Plan distribution (why): the search asks the classifier about every stone within reach of each
foot, so transitions must cover forward, backward, lateral and diagonal displacements, with
independent per-foot offsets and stone-height differences, up to and past what the controller
can do (its measured envelope is 100 % up to 0.35 m forward x 0.15 m lateral; failures come
from longer, wider or more scattered steps). Defaults (``PLANS``), jump: a stance step of
U(-0.10, 0.45) m forward and U(-0.25, 0.25) m lateral per transition, per-foot offsets
U(-0.08, 0.08) m per axis, target heights U(-0.04, 0.04) m; trot: wider on the ideal plant (``PLANS``), the jump's
ranges with heights up to 0.05 m on the others (``REALISTIC_PLANS``). The
label balance is printed in the closing summary and measured in BENCHMARKS.md.

The plant (``--plant``, default ``randomized``; DESIGN.md §3b): every environment of a round
simulates its own sample of ``plant.PlantRanges`` for its whole plan (and its own sensing
noise), and a label says whether the transition succeeded on that plant, so the classifier
learns what is feasible for a robot the controller does not know exactly. ``nominal`` and
``ideal`` run one plant everywhere; ``ideal`` reproduces the datasets made before plants
existed (the plans' keys are unchanged; the plants and noise draw from keys folded out of the
round's).

The predictor's data: on flat ground a commanded target height is never reached (the foot
lands on the ground), so the default plans teach the residual of missing a height, which never
happens on stones, where every target lies on a stone top; a level field (``--height 0``:
commanded heights 0, the same other ranges) teaches targets on the ground. A predictor trained
on the +-4 cm data alone raised the contact error on 50 verified stone plans (jump, ratio 0.50,
``benchmarks.terrain --sections adjustment``) to 0.32 cm from 0.24; the shipped jump predictor
learns from both kinds and is told how far a target floats (``networks.predict_transition``),
the trot's from a level field only (README, Results).

    python -m mjxplan.collect --gait jump --transitions 3000 --num-envs 64 --out data/jump_small
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjxplan import cli
from mjxplan import controller as ctrl
from mjxplan import dataset
from mjxplan import distributed
from mjxplan import gait as gait_lib
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import rollout


@dataclasses.dataclass(frozen=True)
class PlanDistribution:
    """Random collection plans (see the module docstring for why these ranges).

    Attributes:
      forward_min, forward_max: stance step forward per transition (m).
      lateral: largest lateral stance step per transition (m, either side).
      perturbation: largest independent per-foot offset of a target (m, per axis).
      height: largest target height (m, either sign; absolute, like stone tops).
    """

    forward_min: float = -0.10
    forward_max: float = 0.45
    lateral: float = 0.25
    perturbation: float = 0.08
    height: float = 0.04


#: Per-gait defaults on the ideal plant: the trot tolerates longer and more scattered steps
#: than the jump there, so its distribution is wider to keep the label balance near the middle
#: (measured: with the jump's ranges the ideal trot succeeded on 96 % of transitions).
PLANS = {
    "jump": PlanDistribution(),
    "trot": PlanDistribution(forward_min=-0.15, forward_max=0.60, lateral=0.35,
                             perturbation=0.12, height=0.05),
}
#: ... and on the nominal and randomized plants, where the trot's wide ranges fail: on
#: randomized plants it succeeded on 5 % of level-field transitions with them (half of them
#: falls) and on 24 % with the jump's ranges, which it takes there (CPU, 2 048 transitions each).
REALISTIC_PLANS = {
    "jump": PlanDistribution(),
    "trot": PlanDistribution(height=0.05),
}


def default_plans(gait: str, plant: str = "ideal") -> PlanDistribution:
    """The plan distribution of ``gait`` on ``plant`` (``PLANS`` on the ideal plant,
    ``REALISTIC_PLANS`` on the others)."""
    table = PLANS if plant == "ideal" else REALISTIC_PLANS
    return table.get(gait, PlanDistribution())


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """What a collection run makes (recorded in the manifest; a resume must match it)."""

    gait: str = "jump"
    transitions: int = 3000
    num_envs: int = 64
    plan_length: int = 16
    seed: int = 0
    plans: PlanDistribution | None = None
    plant: str = "randomized"

    def __post_init__(self):
        plant_lib.check_kind(self.plant)
        if self.plans is None:
            object.__setattr__(self, "plans", default_plans(self.gait, self.plant))

    @property
    def per_round(self) -> int:
        return self.num_envs * self.plan_length

    @property
    def rounds(self) -> int:
        return math.ceil(self.transitions / self.per_round)

    def manifest(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["shards"] = self.rounds
        return d


#: Keys folded out of a round's key for its plants and its sensing noise (the plans use the
#: round's key itself).
PLANT_KEY, NOISE_KEY = 1, 2


def round_key(seed: int, round_index: int) -> jax.Array:
    """The PRNG key of round ``round_index`` of a collection with ``seed``."""
    return jax.random.fold_in(jax.random.key(seed), round_index)


def round_plants(robot: robot_lib.Robot, config: CollectConfig, key: jax.Array) -> plant_lib.Plant:
    """The plants [B] of the round with ``key`` (``round_key``): environment i of the round
    (rows i * T .. (i + 1) * T - 1 of its shard) simulated plant i."""
    return plant_lib.batch(config.plant, robot, jax.random.fold_in(key, PLANT_KEY),
                           config.num_envs)


def make_round_fn(robot: robot_lib.Robot, config: CollectConfig):
    """The jittable functions of one round.

    Returns:
      ``inputs_of(key)``: the round's per-environment inputs (plans [B, T, 4, 3], plants [B],
      noise keys [B]); ``one_env(plan, plant, key)``: one environment's shard arrays
      (``dataset.FIELDS``, [T, ...]), to be vmapped (the caller shards its batch axis).
    """
    cfg = rollout.default_rollout_config(config.gait, reset_on_failure=True)
    params = ctrl.default_params(robot)
    feet0 = rollout.start_feet(robot, params)
    pd = config.plans

    def inputs_of(key):
        plans = rollout.random_plans(key, feet0, config.num_envs, config.plan_length,
                                     forward=(pd.forward_min, pd.forward_max),
                                     lateral=pd.lateral, perturbation=pd.perturbation,
                                     height=pd.height)
        plants = round_plants(robot, config, key)
        keys = jax.random.split(jax.random.fold_in(key, NOISE_KEY), config.num_envs)
        return plans, plants, keys

    def one_env(plan, plant, key):
        tr = rollout.rollout(robot, cfg, params, plan, plant=plant, key=key)
        rec = jax.vmap(dataset.transition_record)(tr.state_before, tr.state_after,
                                                  tr.feet_before, tr.targets, tr.achieved)
        return {**rec, "label": tr.success, "contact_error": tr.contact_error,
                "reset": tr.reset}

    return inputs_of, one_env


def _flatten(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.asarray(v).reshape((-1,) + np.shape(v)[2:]) for k, v in arrays.items()}


def _devices(num_devices: int | None = None) -> list:
    """The devices a round runs on: every process's (one global mesh), or the first
    ``num_devices`` local ones of a single process."""
    if distributed.process_count() > 1:
        if num_devices:
            raise ValueError("num_devices is for one process; several processes use all "
                             "their devices")
        return jax.devices()
    devices = jax.local_devices()
    return devices[:num_devices] if num_devices else devices


def local_envs(num_envs: int, devices: list) -> tuple[int, int]:
    """The environments [start, stop) of a round that this process's devices hold (the mesh
    splits the batch evenly over ``devices`` in their order; a process's devices are
    consecutive in ``jax.devices()``)."""
    if num_envs % len(devices):
        raise ValueError(f"--num-envs {num_envs} must be a multiple of the {len(devices)} "
                         "devices" + (f" of the {distributed.process_count()} processes"
                                      if distributed.process_count() > 1 else ""))
    per = num_envs // len(devices)
    mine = [i for i, d in enumerate(devices) if d.process_index == jax.process_index()]
    if mine != list(range(mine[0], mine[-1] + 1)):
        raise ValueError("this process's devices are not consecutive in the mesh")
    return mine[0] * per, (mine[-1] + 1) * per


class Collector:
    """Compiles one round for ``devices`` (default: every process's) and runs rounds; each
    process gets the environments its devices hold (``local_envs``)."""

    def __init__(self, config: CollectConfig, devices: list | None = None):
        self.config = config
        self.devices = list(devices or _devices())
        self.envs = local_envs(config.num_envs, self.devices)
        robot = robot_lib.load()
        inputs_of, one_env = make_round_fn(robot, config)
        mesh = jax.sharding.Mesh(np.array(self.devices), ("envs",))
        self._sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("envs"))
        self._inputs = jax.jit(inputs_of)
        self._envs = jax.jit(jax.vmap(one_env), in_shardings=self._sharding,
                             out_shardings=self._sharding)
        self.compile_seconds = 0.0
        self._compiled = None

    def key(self, round_index: int) -> jax.Array:
        return round_key(self.config.seed, round_index)

    def _placed(self, round_index: int):
        """The round's inputs ([B, ...] each), computed whole in every process (a few KB) and
        sharded over the mesh (``device_put`` where every device is this process's, else
        each process placing the blocks of its devices)."""
        inputs = self._inputs(self.key(round_index))
        if all(d.process_index == jax.process_index() for d in self.devices):
            return jax.device_put(inputs, self._sharding)

        def place(x):
            if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                data = np.asarray(jax.random.key_data(x))
                return jax.random.wrap_key_data(
                    jax.make_array_from_callback(data.shape, self._sharding, lambda i: data[i]),
                    impl=jax.random.key_impl(x))
            host = np.asarray(x)
            return jax.make_array_from_callback(host.shape, self._sharding, lambda i: host[i])
        return jax.tree.map(place, inputs)

    def compile(self) -> float:
        """Compiles the round for the devices; returns the seconds it took (0 when already
        compiled)."""
        if self._compiled is not None:
            return 0.0
        t0 = time.perf_counter()
        self._compiled = self._envs.lower(*self._placed(0)).compile()
        self.compile_seconds = time.perf_counter() - t0
        # Every process starts the first round together (``distributed.barrier``: its set-up
        # gives up on a process that comes 30 s late, one still compiling).
        distributed.barrier("mjxplan.collect: compiled")
        return self.compile_seconds

    def run_round(self, round_index: int) -> dict[str, np.ndarray]:
        """This process's shard arrays of one round: the environments ``self.envs`` (all of
        them for one process), flattened [(stop - start) * T, ...], environment-major."""
        self.compile()
        out = self._compiled(*self._placed(round_index))

        def local(x):
            shards = sorted(x.addressable_shards, key=lambda s: s.index[0].start or 0)
            return np.concatenate([np.asarray(s.data) for s in shards])
        return _flatten({k: local(v) for k, v in out.items()})


@functools.lru_cache(maxsize=4)
def _collector(config: CollectConfig, num_devices: int | None = None) -> Collector:
    """Collectors are cached per config: a resumed run in the same process does not recompile."""
    return Collector(config, _devices(num_devices))


def _existing_shard_ok(path: Path, rows: int) -> bool:
    try:
        return len(dataset.read_shard(path)["label"]) == rows
    except dataset.DatasetError:
        return False


def part_path(out: str | Path, round_index: int, start: int, stop: int) -> Path:
    """The file of environments [start, stop) of a round, written by the process that holds
    them (a one-process run writes ``dataset.shard_path`` instead)."""
    return Path(out) / f"shard_{round_index:05d}.envs{start}-{stop}.npz"


_PART = re.compile(r"shard_(\d{5})\.envs(\d+)-(\d+)\.npz")


def _parts(out: Path) -> dict[int, dict[tuple[int, int], Path]]:
    """Round -> {(start, stop): part file} of the part files in ``out``."""
    found: dict[int, dict[tuple[int, int], Path]] = {}
    for p in out.glob("shard_*.envs*.npz"):
        m = _PART.fullmatch(p.name)
        if m:
            found.setdefault(int(m[1]), {})[(int(m[2]), int(m[3]))] = p
    return found


def round_files(out: Path, config: CollectConfig, round_index: int,
                parts: dict[tuple[int, int], Path] | None = None) -> list[Path] | None:
    """The files that make a round, in environment order: its whole shard, or part files
    that tile environments 0 .. num_envs - 1, every one whole (None: the round is not done)."""
    whole = dataset.shard_path(out, round_index)
    if _existing_shard_ok(whole, config.per_round):
        return [whole]
    parts = _parts(out).get(round_index, {}) if parts is None else parts
    ok = {r: p for r, p in parts.items()
          if _existing_shard_ok(p, (r[1] - r[0]) * config.plan_length)}

    def tile(start: int) -> list[Path] | None:         # parts from ``start`` to the end
        if start == config.num_envs:
            return []
        for (a, b), p in sorted(ok.items()):
            if a == start and b > a and (rest := tile(b)) is not None:
                return [p] + rest
        return None
    return tile(0)


def merge_parts(out: str | Path, config: CollectConfig) -> int:
    """Joins the part files of every round they complete into its whole shard (atomically)
    and removes the parts of rounds whose whole shard is there; returns the shards written.
    Run by process 0 once every process has written its parts."""
    out, merged = Path(out), 0
    for k, parts in sorted(_parts(out).items()):
        if k >= config.rounds:
            continue
        files = round_files(out, config, k, parts)
        if files is None:
            continue                                 # not every part is here yet
        if files != [dataset.shard_path(out, k)]:
            arrays = [dataset.read_shard(p) for p in files]
            dataset.write_shard(dataset.shard_path(out, k),
                                {f: np.concatenate([a[f] for a in arrays]) for f in dataset.FIELDS})
            merged += 1
        for p in parts.values():
            p.unlink(missing_ok=True)
    return merged


def collect(config: CollectConfig, out: str | Path, progress: bool = True,
            max_rounds: int | None = None, num_devices: int | None = None) -> dict[str, Any]:
    """Collects (or resumes) a dataset into ``out``; returns the summary. With several
    processes (``distributed``) every process calls it with the same arguments: each writes
    the part of every round its devices hold, and process 0 joins the parts at the end (and
    alone returns the dataset's statistics; the others, the run's counts).

    Args:
      max_rounds: stop after this many new rounds (tests use it to simulate an interruption).
      num_devices: shard over the first this many local devices (default: all; one process).

    Raises:
      dataset.DatasetError: ``out`` holds a dataset made with other arguments (in any
        process: every process raises).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = config.manifest()
    problem = ""                         # agreed on below: every process raises, or none
    try:
        if (out / "manifest.json").exists():
            old = dataset.read_manifest(out)
            if {k: old.get(k) for k in manifest} != _json_roundtrip(manifest):
                problem = (f"{out} holds a dataset made with other arguments; use another "
                           "--out or the same arguments to resume")
    except dataset.DatasetError as e:
        problem = str(e)
    devices = _devices(num_devices)
    start, stop = local_envs(config.num_envs, devices)
    whole = (start, stop) == (0, config.num_envs)
    parts = _parts(out)
    # Done here: the round is complete, or this process's part of it is written. Every
    # process must run the same rounds (one global program), so the flags are gathered.
    done = np.array([not problem] + [
        round_files(out, config, k, parts.get(k, {})) is not None
        or (not whole and _existing_shard_ok(part_path(out, k, start, stop),
                                             (stop - start) * config.plan_length))
        for k in range(config.rounds)])
    everyone = distributed.allgather(done)
    if not everyone[:, 0].all():
        who = ", ".join(str(i) for i in np.flatnonzero(~everyone[:, 0]))
        raise dataset.DatasetError(problem or f"process(es) {who} refused their --out: "
                                   "see their error")
    mine_done = done[1:]
    todo = [k for k in range(config.rounds) if not everyone[:, 1 + k].all()]
    if max_rounds is not None:
        todo = todo[:max_rounds]
    if distributed.is_main():
        dataset.write_manifest(out, manifest)
    t_start = time.perf_counter()
    collector = _collector(config, num_devices) if todo else None
    compile_seconds = collector.compile() if collector else 0.0
    bar = _progress(config, len(todo), progress and distributed.is_main())
    run_seconds = 0.0
    for k in todo:
        t0 = time.perf_counter()
        arrays = collector.run_round(k)
        if not mine_done[k]:
            dataset.write_shard(dataset.shard_path(out, k) if whole
                                else part_path(out, k, start, stop), arrays)
        run_seconds += time.perf_counter() - t0
        if bar is not None:
            bar.update(config.per_round)
    if bar is not None:
        bar.close()
    distributed.barrier("mjxplan.collect: parts written")
    if distributed.is_main():
        merge_parts(out, config)
    distributed.barrier("mjxplan.collect: parts merged")
    wall = time.perf_counter() - t_start
    # Process 0's: the others' --out may be their own disks, holding parts and no manifest.
    summary = summarize(out) if distributed.is_main() else {}
    kind = devices[0].device_kind
    summary.update(new_shards=len(todo), wall_seconds=wall,
                   compile_seconds=compile_seconds,
                   run_seconds=run_seconds,
                   transitions_per_second=(len(todo) * config.per_round / run_seconds
                                           if run_seconds > 0 else float("nan")),
                   devices=(f"{len(devices)} x {kind}" + (
                       f" ({distributed.process_count()} processes)"
                       if distributed.process_count() > 1 else "")
                            if collector else "none (nothing to do)"))
    summary["complete"] = summary.get("shards_done") == config.rounds
    return summary


def _json_roundtrip(x):
    return json.loads(json.dumps(x))


def _progress(config: CollectConfig, rounds: int, enabled: bool):
    if not enabled or rounds == 0:
        return None
    from tqdm import tqdm
    return tqdm(total=rounds * config.per_round, unit="tr", unit_scale=True,
                desc=f"collect {config.gait}", file=sys.stderr, smoothing=0.3)


def summarize(out: str | Path) -> dict[str, Any]:
    """Count, label balance and contact-error statistics of the finished shards in ``out``."""
    manifest = dataset.read_manifest(out)
    labels, errs, resets = [], [], []
    for k in range(int(manifest["shards"])):
        p = dataset.shard_path(out, k)
        if p.exists():
            a = dataset.read_shard(p)
            labels.append(a["label"])
            errs.append(a["contact_error"])
            resets.append(a["reset"])
    if not labels:
        return {"transitions": 0}
    n = int(manifest["transitions"])                 # the last round's extra rows are dropped
    y = np.concatenate(labels)[:n]
    e = np.concatenate(errs)[:n][y].ravel() * 100
    resets = [np.concatenate(resets)[:n]]
    return {"transitions": int(len(y)), "shards_done": len(labels),
            "positive_fraction": float(y.mean()),
            "reset_fraction": float(np.concatenate(resets).mean()),
            "contact_error_cm": {"mean": float(e.mean()) if e.size else float("nan"),
                                 "median": float(np.median(e)) if e.size else float("nan"),
                                 "p95": float(np.percentile(e, 95)) if e.size else float("nan")}}


# --------------------------------------------------------------------------------------------
# CLI.


def parser() -> argparse.ArgumentParser:
    d = CollectConfig()
    p = cli.Parser(prog="python -m mjxplan.collect",
                                description="Collect randomized flat-ground transitions.")
    p.add_argument("--gait", default=d.gait, help="jump or trot (default %(default)s)")
    p.add_argument("--transitions", type=cli.integer("--transitions", True), default=d.transitions,
                   help="transitions to record (default %(default)s)")
    p.add_argument("--num-envs", type=cli.integer("--num-envs", True), default=d.num_envs,
                   help="parallel environments per round (default %(default)s)")
    p.add_argument("--plan-length", type=cli.integer("--plan-length", True), default=d.plan_length,
                   help="transitions per environment per round (default %(default)s)")
    p.add_argument("--seed", type=cli.integer("--seed"), default=d.seed)
    p.add_argument("--plant", default=d.plant, help=f"the simulated robot: "
                   f"{', '.join(plant_lib.KINDS)} (default %(default)s: each environment its own "
                   "sample of plant.PlantRanges)")
    p.add_argument("--out", required=True, help="dataset directory (created; resumed if it "
                                                 "holds a partial run with the same arguments)")
    for f in dataclasses.fields(PlanDistribution):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=float, default=None,
                       help=f"plan distribution: {f.name} (default: the gait's, "
                            f"jump {getattr(PLANS['jump'], f.name)}, trot "
                            f"{getattr(REALISTIC_PLANS['trot'], f.name)}; on the ideal plant "
                            f"trot {getattr(PLANS['trot'], f.name)})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    cli.add_distributed_arguments(p)
    return p


def plans_from_args(args) -> PlanDistribution:
    """The plan distribution of parsed ``args``: ``default_plans(args.gait, args.plant)`` with
    each ``PlanDistribution`` field that was given (not None) replaced."""
    return dataclasses.replace(default_plans(args.gait, args.plant), **{
        f.name: getattr(args, f.name) for f in dataclasses.fields(PlanDistribution)
        if getattr(args, f.name) is not None})


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    try:
        gait_lib.get(args.gait)
        plant_lib.check_kind(args.plant)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    plans = plans_from_args(args)
    config = CollectConfig(gait=args.gait, transitions=args.transitions,
                           num_envs=args.num_envs, plan_length=args.plan_length,
                           seed=args.seed, plans=plans, plant=args.plant)
    cli.start_distributed(p, args)
    cli.enable_compilation_cache()
    try:
        s = collect(config, args.out, progress=not args.no_progress)
    except (dataset.DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished shards in {args.out} are kept; rerun the same "
              "command to resume", file=sys.stderr)
        return 130
    except jax.errors.JaxRuntimeError as e:
        if distributed.process_count() == 1:
            raise
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: the collection across {distributed.process_count()} processes "
              f"stopped, another process failed or was killed? ({first[:300]}); the parts "
              f"written in {args.out} are kept: rerun the same command on every process to "
              "resume", file=sys.stderr)
        distributed.abandon(1)
    if not distributed.is_main():
        return 0                                   # process 0 reports
    if s["new_shards"] == 0 and s["complete"]:
        # A rerun of a finished collection: no rate or device to report (nothing ran).
        print(f"{args.out}: all {s['shards_done']} shards already present "
              f"({s['transitions']:,} transitions); nothing to do")
        return 0
    err = s.get("contact_error_cm", {})
    rows = [("transitions", f"{s['transitions']:,}"),
            ("positive (success) fraction", f"{s.get('positive_fraction', float('nan')):.3f}"),
            ("reset after failure", f"{s.get('reset_fraction', float('nan')):.3f}"),
            ("contact error cm mean / median / p95",
             f"{err.get('mean', float('nan')):.2f} / {err.get('median', float('nan')):.2f} / "
             f"{err.get('p95', float('nan')):.2f}"),
            ("new shards", str(s["new_shards"])),
            ("wall time s", f"{s['wall_seconds']:.1f}"),
            ("compile time s", f"{s['compile_seconds']:.1f}"),
            ("transitions/s (compile apart)", f"{s['transitions_per_second']:,.0f}"),
            ("devices", s["devices"])]
    width = max(len(a) for a, _ in rows)
    print(f"dataset {args.out} ({args.gait}, {args.plant} plant)")
    for a, b in rows:
        print(f"  {a:<{width}}  {b}")
    if distributed.process_count() > 1 and not s["complete"]:
        print(f"  {s.get('shards_done', 0)} of {config.rounds} shards whole in {args.out}: the "
              "other processes' parts are on their own disks (no shared --out); copy every "
              "shard_* file into one directory and run this command there, one process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
