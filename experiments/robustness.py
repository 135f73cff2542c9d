"""Plan robustness: every found plan of an experiment CSV re-verified on fresh randomized plants.

    python -m experiments.robustness --results experiments/results/realistic/stone_size_sweep.csv
    python -m experiments.robustness --results OUT/heuristics.csv --plants 64 --batch-plans 8

For every successful search row of ``--results`` (a records CSV: ``experiments.sweep``'s, or the
search CLI's), its plan is verified again on ``--plants`` (64) randomized plants
(``plant.PlantRanges``, the same plants for every plan, drawn from ``--plant-seed``, none of
them the ones the search verified on), with the search's own target adjustment and networks,
on its terrain (``terrain.from_seed``); the fraction of plants it succeeds on is the plan's
robustness. Several processes (one per core, say, or one per GPU) share the work without
overlap, into the same file, with the project's multi-process flags (``--coordinator``,
``--num-processes``, ``--process-id`` or ``--distributed auto``; ``mjxplan.distributed``):
process i of N measures the i-th, i + N-th, ... found plan (``distributed.share``).
``--batch-plans`` plans per call (default: 1 on a CPU, 16 on an accelerator), each
on every plant: one batched call of ``batch-plans x plants`` rollouts. Each plan runs its own
transitions then the settle period (verification's test); a search that verified candidates
of several lengths in one call (lock step, ``max_candidates`` > 1) ran its shorter ones with
in-place cycles on the goal stones until the longest ended, so robustness is the plan's own
test, not a replay of that call. Rows of a terrain file (no ``env_seed``) are skipped.

Writes ``RESULTS_robustness.csv`` beside ``--results`` (``robustness_path``): the search's key
fields (``records.KEY_FIELDS``), then ``robustness_plants``, ``succeeded``, ``robustness``,
``plant_seed``, ``device`` and ``commit``; a rerun (with the same plants) skips the plans
already there, so an interrupted run loses
at most its running call. ``experiments.stone_size_sweep`` reads it for the figure's and
table's robustness column (``mean_robustness``).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from mjxplan import cli
from mjxplan import distributed
from mjxplan import records

#: The robustness file's fields after the search's key fields.
FIELDS = records.KEY_FIELDS + ("robustness_plants", "plant_seed", "succeeded", "robustness",
                               "device", "commit")
#: Plants per plan (the issue's 64).
PLANTS = 64
#: Seed of the robustness plants (the search's are ``PlannerConfig.plant_seed``, 0).
PLANT_SEED = 1
#: Plans are padded to at least this many transitions (``PlannerConfig.max_transitions``'s
#: default): one compiled shape whatever the plans.
MAX_TRANSITIONS = 8


def robustness_path(results: str | Path) -> Path:
    """The robustness file of a results CSV: ``NAME_robustness.csv`` beside it."""
    results = Path(results)
    return results.with_name(results.stem + "_robustness.csv")


def read_rows(results: str | Path) -> list[dict[str, str]]:
    """The rows of the robustness file of ``results`` (none when it does not exist)."""
    path = robustness_path(results)
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def read(results: str | Path) -> dict[tuple[str, ...], float]:
    """The robustness of the found plans of ``results`` by search key (``records.key_of``);
    empty when none was measured."""
    return {tuple(r[k] for k in records.KEY_FIELDS): float(r["robustness"])
            for r in read_rows(results)}


def measured_with(results: str | Path) -> set[tuple[int, int]]:
    """The (plants, plant seed) settings the robustness file of ``results`` was measured with."""
    return {(int(r["robustness_plants"]), int(r["plant_seed"])) for r in read_rows(results)}


def measured_on(results: str | Path) -> list[str]:
    """The devices the robustness file of ``results`` was measured on (sorted; none: empty)."""
    return sorted({r["device"] for r in read_rows(results)})


def mean_robustness(rows: list[dict], measured: dict[tuple[str, ...], float]) -> float:
    """The mean robustness of the successful ``rows`` that have a measurement (NaN: none)."""
    vals = [measured[records.key_of(r)] for r in rows
            if r["success"] == "1" and records.key_of(r) in measured]
    return float(np.mean(vals)) if vals else float("nan")


def _groups(rows: list[dict]) -> dict[tuple[str, str, str], list[dict]]:
    """Found plans by (gait, adjust, networks): one compiled verification each."""
    out: dict[tuple[str, str, str], list[dict]] = {}
    for r in rows:
        out.setdefault((r["gait"], r["adjust"], r["networks"]), []).append(r)
    return out


def measure(results: str | Path, plants: int = PLANTS, batch_plans: int | None = None,
            plant_seed: int = PLANT_SEED, progress=print) -> int:
    """Measures every found plan of ``results`` missing from its robustness file (this
    process's share of them, ``distributed.share``, with several processes); returns the
    number this process measured."""
    import jax
    import jax.numpy as jnp

    from mjxplan import controller as ctrl
    from mjxplan import networks as networks_lib
    from mjxplan import robot as robot_lib
    from mjxplan import terrain as terrain_lib
    from mjxplan import verify as verify_lib
    from mjxplan.search import pad_plan

    out = robustness_path(results)
    other = measured_with(results) - {(plants, plant_seed)}
    if other:
        k, seed = sorted(other)[0]
        raise ValueError(f"{out} was measured on {k} plants from seed {seed}; measure these "
                         f"with --plants {k} --plant-seed {seed}, or into another file")
    found = [r for r in records.unique(records.read(results))
             if r["success"] == "1" and r["plan"] and r["env_seed"]]   # terrain files: none
    done = set(read(results))
    # share the whole list, then drop what is done: each plan goes to one process alone
    todo = [r for r in distributed.share(found) if records.key_of(r) not in done]
    if not todo:
        return 0
    if batch_plans is None:
        batch_plans = 1 if jax.default_backend() == "cpu" else 16
    robot = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    params = ctrl.default_params(robot)
    plant_batch, keys = verify_lib.verification_plants(robot, plants, "randomized", plant_seed)
    n_done = 0
    for (gait, adjust, nets), rows in _groups(todo).items():
        residual = None
        if adjust == "True":
            residual = networks_lib.adjustment_fn(networks_lib.load_default(
                gait, "predictor", nets))
        fn = verify_lib.make_robust_verify_fn(robot, verify_lib.default_verify_config(gait),
                                              plants, 1, residual, batched_terrain=True)
        stones = [np.asarray(json.loads(r["plan"])) for r in rows]          # [T, 4] each
        # one compiled shape for every run: the planner's longest plans (8 transitions)
        length = max([MAX_TRANSITIONS] + [len(p) for p in stones])
        order = sorted(range(len(rows)), key=lambda i: len(stones[i]))   # one length a call
        chunks: list[list[int]] = []
        for i in order:
            if chunks and len(chunks[-1]) < batch_plans and \
                    len(stones[chunks[-1][0]]) == len(stones[i]):
                chunks[-1].append(i)
            else:
                chunks.append([i])
        for chunk in chunks:
            fill = [chunk[k % len(chunk)] for k in range(batch_plans)]      # one shape
            terrains = [terrain_lib.from_seed(int(rows[i]["env_seed"]),
                                              float(rows[i]["size_ratio"])) for i in fill]
            tb = jax.tree.map(lambda *x: jnp.stack(x), *terrains)
            feet = np.stack([np.asarray(t.centers)[pad_plan(stones[i], length)]
                             for t, i in zip(terrains, fill)])
            v = fn(params, tb, jnp.asarray(feet, jnp.float32),
                   jnp.int32(len(stones[chunk[0]])), plant_batch, keys)
            frac = np.asarray(v.plant_success)
            for k, i in enumerate(chunk):
                records.append_row(out, FIELDS, [*records.key_of(rows[i]), plants, plant_seed,
                                                 int(round(frac[k] * plants)), f"{frac[k]:.4f}",
                                                 records.device_kind(), records.commit()])
            n_done += len(chunk)
            progress(f"{gait} adjust {adjust}: {n_done} / {len(todo)} plans measured")
    return n_done


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m experiments.robustness", description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, help="a records CSV (experiments or search)")
    p.add_argument("--plants", type=cli.integer("--plants", True), default=PLANTS,
                   help="randomized plants per plan (default %(default)s)")
    p.add_argument("--batch-plans", type=cli.integer("--batch-plans", True), default=None,
                   help="plans per call (default 1 on a CPU, 16 on an accelerator)")
    p.add_argument("--plant-seed", type=cli.integer("--plant-seed", nonnegative=True),
                   default=PLANT_SEED, help="seed of the plants (default %(default)s)")
    cli.add_distributed_arguments(p)
    return p


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    cli.start_distributed(p, args)              # before any JAX computation
    say = print if distributed.is_main() else (lambda *_: None)
    # progress from every process, each line with its process (the shares end apart)
    progress = print if distributed.process_count() == 1 else (
        lambda line: print(f"[process {distributed.process_index()}] {line}"))
    try:
        if not Path(args.results).is_file():
            raise ValueError(f"--results {args.results}: no such file")
        records.read(args.results)                      # a file of another schema: one line
        cli.enable_compilation_cache()
        n = measure(args.results, args.plants, args.batch_plans, args.plant_seed, progress)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    n = int(distributed.allgather(np.array([n])).sum())        # every process is done
    say(f"{n} plans measured; robustness in {robustness_path(args.results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
