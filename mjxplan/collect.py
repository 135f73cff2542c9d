"""``python -m mjxplan.collect``: randomized flat-ground transitions, in parallel, as a dataset.

Every environment walks one long random contact plan (``PlanDistribution``) under the
controller; a cycle that ends in a collision, fall or NaN resets that environment to standing
and its plan goes on from there, inside the compiled rollout (``RolloutConfig.reset_on_failure``),
so no simulated cycle is wasted. One round (``--num-envs`` environments x ``--plan-length``
transitions) is one shard; round ``k`` uses the PRNG key ``fold_in(key(seed), k)``, so a rerun
with the same arguments skips the finished shards and the resumed dataset equals an
uninterrupted one. The batch is sharded across every local device (``jax.sharding`` mesh over
the environment axis); with one device, or on CPU, the same code runs unsharded.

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
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjxplan import cli
from mjxplan import controller as ctrl
from mjxplan import dataset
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
        plants = plant_lib.batch(config.plant, robot, jax.random.fold_in(key, PLANT_KEY),
                                 config.num_envs)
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


class Collector:
    """Compiles one round for the local devices and runs rounds into shards."""

    def __init__(self, config: CollectConfig, devices: list | None = None):
        self.config = config
        self.devices = list(devices or jax.local_devices())
        if config.num_envs % len(self.devices):
            raise ValueError(f"--num-envs {config.num_envs} must be a multiple of the "
                             f"{len(self.devices)} local devices")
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
        return jax.random.fold_in(jax.random.key(self.config.seed), round_index)

    def compile(self) -> float:
        """Compiles the round for the local devices; returns the seconds it took (0 when
        already compiled)."""
        if self._compiled is not None:
            return 0.0
        t0 = time.perf_counter()
        inputs = jax.device_put(self._inputs(self.key(0)), self._sharding)
        self._compiled = self._envs.lower(*inputs).compile()
        self.compile_seconds = time.perf_counter() - t0
        return self.compile_seconds

    def run_round(self, round_index: int) -> dict[str, np.ndarray]:
        """The shard arrays of one round (flattened [B * T, ...], environment-major)."""
        self.compile()
        inputs = jax.device_put(self._inputs(self.key(round_index)), self._sharding)
        return _flatten(jax.device_get(self._compiled(*inputs)))


@functools.lru_cache(maxsize=4)
def _collector(config: CollectConfig, num_devices: int | None = None) -> Collector:
    """Collectors are cached per config: a resumed run in the same process does not recompile."""
    devices = jax.local_devices()
    return Collector(config, devices[:num_devices] if num_devices else devices)


def _existing_shard_ok(path: Path, rows: int) -> bool:
    try:
        return len(dataset.read_shard(path)["label"]) == rows
    except dataset.DatasetError:
        return False


def collect(config: CollectConfig, out: str | Path, progress: bool = True,
            max_rounds: int | None = None, num_devices: int | None = None) -> dict[str, Any]:
    """Collects (or resumes) a dataset into ``out``; returns the summary.

    Args:
      max_rounds: stop after this many new shards (tests use it to simulate an interruption).
      num_devices: shard over the first this many local devices (default: all).

    Raises:
      dataset.DatasetError: ``out`` holds a dataset made with other arguments.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = config.manifest()
    if (out / "manifest.json").exists():
        old = dataset.read_manifest(out)
        mine = {k: old.get(k) for k in manifest}
        if mine != _json_roundtrip(manifest):
            raise dataset.DatasetError(f"{out} holds a dataset made with other arguments; "
                                       "use another --out or the same arguments to resume")
    dataset.write_manifest(out, manifest)
    todo = [k for k in range(config.rounds)
            if not _existing_shard_ok(dataset.shard_path(out, k), config.per_round)]
    if max_rounds is not None:
        todo = todo[:max_rounds]
    t_start = time.perf_counter()
    collector = _collector(config, num_devices) if todo else None
    compile_seconds = collector.compile() if collector else 0.0
    bar = _progress(config, len(todo), progress)
    run_seconds = 0.0
    for k in todo:
        t0 = time.perf_counter()
        arrays = collector.run_round(k)
        dataset.write_shard(dataset.shard_path(out, k), arrays)
        run_seconds += time.perf_counter() - t0
        if bar is not None:
            bar.update(config.per_round)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    summary = summarize(out)
    summary.update(new_shards=len(todo), wall_seconds=wall,
                   compile_seconds=compile_seconds,
                   run_seconds=run_seconds,
                   transitions_per_second=(len(todo) * config.per_round / run_seconds
                                           if run_seconds > 0 else float("nan")),
                   devices=(f"{len(collector.devices)} x {jax.local_devices()[0].device_kind}"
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
    return p


def plans_from_args(args) -> PlanDistribution:
    """The plan distribution of parsed ``args``: ``default_plans(args.gait, args.plant)`` with
    each ``PlanDistribution`` field that was given (not None) replaced."""
    return dataclasses.replace(default_plans(args.gait, args.plant), **{
        f.name: getattr(args, f.name) for f in dataclasses.fields(PlanDistribution)
        if getattr(args, f.name) is not None})


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
