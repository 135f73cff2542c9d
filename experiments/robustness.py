"""Plan robustness: every found plan of an experiment CSV re-verified on fresh randomized plants.

    python -m experiments.robustness --results experiments/results/realistic/stone_size_sweep.csv
    python -m experiments.robustness --results OUT/heuristics.csv --plants 64 --batch-plans 8

For every successful search row of ``--results`` (a records CSV: ``experiments.sweep``'s, or the
search CLI's), its plan is verified again on ``--plants`` (64) randomized plants
(``plant.PlantRanges``, the same plants for every plan, drawn from ``--plant-seed``, none of
them the ones the search verified on), with the search's own target adjustment and networks,
on its terrain (``terrain.from_seed``); the fraction of plants it succeeds on is the plan's
robustness. ``--batch-plans`` plans per call (default: 1 on a CPU, 8 on an accelerator), each
on every plant: one batched call of ``batch-plans x plants`` rollouts.

Writes ``RESULTS_robustness.csv`` beside ``--results`` (``robustness_path``): the search's key
fields (``records.KEY_FIELDS``), then ``robustness_plants``, ``succeeded``, ``robustness``,
``device`` and ``commit``; a rerun skips the plans already there, so an interrupted run loses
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
from mjxplan import records

#: The robustness file's fields after the search's key fields.
FIELDS = records.KEY_FIELDS + ("robustness_plants", "succeeded", "robustness", "device",
                               "commit")
#: Plants per plan (the issue's 64).
PLANTS = 64
#: Seed of the robustness plants (the search's are ``PlannerConfig.plant_seed``, 0).
PLANT_SEED = 1


def robustness_path(results: str | Path) -> Path:
    """The robustness file of a results CSV: ``NAME_robustness.csv`` beside it."""
    results = Path(results)
    return results.with_name(results.stem + "_robustness.csv")


def read(results: str | Path) -> dict[tuple[str, ...], float]:
    """The robustness of the found plans of ``results`` by search key (``records.key_of``);
    empty when none was measured."""
    path = robustness_path(results)
    if not path.exists():
        return {}
    with path.open() as f:
        return {tuple(r[k] for k in records.KEY_FIELDS): float(r["robustness"])
                for r in csv.DictReader(f)}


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
    """Measures every found plan of ``results`` missing from its robustness file; returns the
    number measured."""
    import jax
    import jax.numpy as jnp

    from mjxplan import controller as ctrl
    from mjxplan import networks as networks_lib
    from mjxplan import robot as robot_lib
    from mjxplan import terrain as terrain_lib
    from mjxplan import verify as verify_lib
    from mjxplan.search import pad_plan

    out = robustness_path(results)
    done = set(read(results))
    todo = [r for r in records.unique(records.read(results))
            if r["success"] == "1" and r["plan"] and records.key_of(r) not in done]
    if batch_plans is None:
        batch_plans = 1 if jax.default_backend() == "cpu" else 8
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
        length = max(len(p) for p in stones)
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
                records.append_row(out, FIELDS, [*records.key_of(rows[i]), plants,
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
                   help="plans per call (default 1 on a CPU, 8 on an accelerator)")
    p.add_argument("--plant-seed", type=cli.integer("--plant-seed", nonnegative=True),
                   default=PLANT_SEED, help="seed of the plants (default %(default)s)")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        if not Path(args.results).is_file():
            raise ValueError(f"--results {args.results}: no such file")
        records.read(args.results)                      # a file of another schema: one line
        cli.enable_compilation_cache()
        n = measure(args.results, args.plants, args.batch_plans, args.plant_seed)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{n} plans measured; robustness in {robustness_path(args.results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
