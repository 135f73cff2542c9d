"""Search benchmark: searches a range of seeds for each variant with the library's ``Planner``
and appends success rate, verification rollouts, iterations, wall time and contact error to
BENCHMARKS.md.

    python -m benchmarks.search --seeds 0-49 --variants jump:0.5:dyn:adjust:0.2:0.4 \\
        jump:0.7:dyn:adjust:0.2:0.4 trot:0.5:dyn:adjust:0:0 jump:0.5:kin:adjust:0.2:0.4

A variant is ``gait:ratio:method:adjust|noadjust:alpha:beta[:kinematics[:K[:plant[:networks]]]]``
(K may be ``KqQ``: K plants, a candidate passing on Q of them)
(defaults: the compact envelope; K from ``cli.default_batching``, 1 on a CPU, 16 on an
accelerator; the nominal plant; the randomized network set), e.g. ``jump:0.5:dyn:adjust:0.2:0.4:paper:8``. Per-seed rows go to
``--out/VARIANT/results.csv`` (``mjxplan.records``, the search CLI's schema: a rerun skips
finished seeds, and the table is computed from the CSV, so it covers resumed runs too, except
"run s", the last process's search time; ``VARIANT/budget.json`` keeps the search budgets, and
resuming under others is an error). Batching follows ``cli.default_batching``, as in the
search CLI. A run stopped by SIGTERM or Ctrl-C (``timeout`` at a device call's deadline) still
appends its table, the stopped variant's row from the seeds its CSV holds, marked partial.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import statistics
import time
from pathlib import Path

from benchmarks import common
from mjxplan import cli, records
from mjxplan import search as search_lib
from mjxplan import terrain as terrain_lib


@dataclasses.dataclass(frozen=True)
class Variant:
    """What a variant's text stands for (``parse_variant``).

    Attributes:
      planner: the planner's settings (with the batching's candidates and plants).
      search: the search settings (with the budgets given).
      setting: the records' description of it (``records.Setting``).
      batching: ``cli.default_batching`` for the searches asked for.
      budget: the budgets given (``max_rollouts``, ...; those left at their default absent)
        and ``prune_failed_prefix`` when on: the search options the resume key lacks.
    """

    planner: search_lib.PlannerConfig
    search: search_lib.SearchConfig
    setting: records.Setting
    batching: cli.Batching
    budget: dict[str, int]


def parse_variant(text: str, num_searches: int, batch_envs: int | None,
                  max_candidates: int | None, max_rollouts: int | None = None,
                  max_iterations: int | None = None,
                  max_idle_iterations: int | None = None,
                  prune_failed_prefix: bool = False) -> Variant:
    """The configs of variant ``text`` (the module docstring's form) for ``num_searches``
    searches; a malformed text is a one-line SystemExit."""
    parts = text.split(":")
    if not 6 <= len(parts) <= 10:
        raise SystemExit(f"error: variant {text!r} is not gait:ratio:method:adjust|noadjust:"
                         "alpha:beta[:kinematics[:K[:plant[:networks]]]]")
    gait, ratio, method, adjust, alpha, beta = parts[:6]
    kinematics = parts[6] if len(parts) > 6 else "compact"
    # K, or KqQ: K plants, a candidate passing on Q of them
    k_text, _, q_text = (parts[7] if len(parts) > 7 else "").partition("q")
    k = int(k_text) if k_text else None
    quorum = int(q_text) if q_text else None
    plant = parts[8] if len(parts) > 8 else "nominal"
    nets = parts[9] if len(parts) > 9 else "randomized"
    batching = cli.default_batching(num_searches, batch_envs, max_candidates, plants=k)
    pc = search_lib.PlannerConfig(gait=gait, adjust=adjust == "adjust",
                                  max_candidates=batching.max_candidates, plant=plant,
                                  plants=batching.plants, plant_quorum=quorum, networks=nets,
                                  verify_cores=batching.verify_cores)
    budget = {k: v for k, v in (("max_rollouts", max_rollouts),
                                ("max_iterations", max_iterations),
                                ("max_idle_iterations", max_idle_iterations)) if v is not None}
    if prune_failed_prefix:                 # not in the resume key either: kept in budget.json
        budget["prune_failed_prefix"] = True
    config = search_lib.SearchConfig(method=method, alpha=float(alpha), beta=float(beta),
                                     kinematics=kinematics, **budget)
    setting = records.Setting(gait, float(ratio), method, pc.adjust, config.alpha, config.beta,
                              pc.plant, pc.plants, pc.quorum, config.kinematics_name,
                              pc.networks).fingerprinted()
    return Variant(pc, config, setting, batching, budget)


def run_variant(text: str, seeds: list[int], out: Path, batch_envs: int | None,
                max_candidates: int | None, max_rollouts: int | None = None,
                max_iterations: int | None = None,
                max_idle_iterations: int | None = None, prune_failed_prefix: bool = False,
                overlap: bool = True) -> tuple[list[records.SearchRecord], float, str]:
    """Searches the seeds of variant ``text`` missing from ``out/results.csv``; returns the
    variant's records over ``seeds``, this process's search time (compilation apart; NaN when
    stopped) and why it stopped early ("" when it did not: a SIGTERM, ``Stopped``, or Ctrl-C
    ends it with the records its CSV holds so far)."""
    var = parse_variant(text, len(seeds), batch_envs, max_candidates, max_rollouts,
                        max_iterations, max_idle_iterations, prune_failed_prefix)
    pc, config, setting, batching, budget = (var.planner, var.search, var.setting,
                                             var.batching, var.budget)
    check_budget(out, budget)
    csv_path = out / "results.csv"
    done = records.done_keys(csv_path)
    todo = [s for s in seeds if setting.key(s) not in done]
    planner = search_lib.Planner(pc)
    terrains = [terrain_lib.from_seed(s, setting.size_ratio) for s in todo]
    t0, stopped = time.perf_counter(), ""
    try:
        planner.search_all(terrains, config, batching.batch_envs,
                           lambda i, r: records.append(csv_path, setting.record(r, todo[i])),
                           overlap)
    except (Stopped, KeyboardInterrupt) as e:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)      # a second one: write the table
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        stopped = f"{type(e).__name__} {e}"
    if planner.lock_step_stats["calls"]:
        print(f"{text}: lock-step verification calls {planner.lock_step_stats}", flush=True)
    seconds = math.nan if stopped else time.perf_counter() - t0 - planner.compile_seconds
    wanted = {setting.key(s) for s in seeds}
    return [r for r in records.records(csv_path) if r.key() in wanted], seconds, stopped


def check_budget(out: Path, budget: dict[str, int]) -> None:
    """Refuses to resume ``out`` under other search budgets than its rows had.

    The budgets (``max_rollouts``, ``max_iterations``, ``max_idle_iterations``; absent: the
    default; and ``prune_failed_prefix`` when on) are not part of a record's resume key, so ``out/budget.json`` states them: it is
    written by the first run into ``out`` and a later run with other budgets is a one-line
    error (SystemExit) naming another ``--out``. A directory filled before the file existed
    takes the first budget that resumes it."""
    path = out / "budget.json"
    if path.exists():
        try:
            held = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise SystemExit(f"error: {path} is unreadable ({e}); remove it or use another --out")
        if held != budget:
            def say(b): return ", ".join(f"{k} {v}" for k, v in sorted(b.items())) or "defaults"
            raise SystemExit(f"error: {out} holds searches of budget ({say(held)}), not "
                             f"({say(budget)}); use another --out")
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(budget, sort_keys=True) + "\n")


class Stopped(Exception):
    """SIGTERM arrived (``timeout`` at a device call's deadline)."""


def _stop(signum, frame):
    raise Stopped(signal.Signals(signum).name)


def summary_row(text: str, res: list[records.SearchRecord], run_s: float,
                elapsed: float) -> list[str]:
    """The table's row of variant ``text`` over its records ``res``."""
    ok = [r for r in res if r.success]
    med = lambda k: statistics.median(getattr(r, k) for r in res) if res else math.nan  # noqa: E731
    r0 = res[0] if res else None
    return [text, r0.plant if r0 else "-",
            f"{r0.plants} (quorum {r0.plant_quorum})" if r0 else "-",
            r0.networks if r0 else "-", r0.kinematics if r0 else "-", len(res),
            f"{100 * len(ok) / max(len(res), 1):.0f}",
            f"{statistics.mean(r.verification_rollouts for r in res):.2f}" if res else "-",
            f"{med('iterations'):.0f}", f"{med('wall_seconds'):.2f}",
            f"{sum(r.wall_seconds for r in res):.1f}", f"{run_s:.1f}", f"{elapsed:.0f}",
            f"{statistics.mean(r.contact_error_cm for r in ok):.2f}" if ok else "-",
            f"{statistics.mean(r.iterations for r in ok):.1f}" if ok else "-"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-49")
    p.add_argument("--variants", nargs="+", default=["jump:0.5:dyn:adjust:0.2:0.4"])
    p.add_argument("--batch-envs", type=int, default=None)
    p.add_argument("--max-candidates", type=int, default=None)
    p.add_argument("--max-rollouts", type=cli.integer("--max-rollouts", True), default=None,
                   help="verification budget per search (default: none, the paper's setting)")
    p.add_argument("--max-iterations", type=cli.integer("--max-iterations", True), default=None,
                   help="iteration budget per search (default: SearchConfig's)")
    p.add_argument("--max-idle-iterations", type=cli.integer("--max-idle-iterations", True),
                   default=None,
                   help="a search ends after this many iterations without a new candidate "
                        "(default: none, the paper's setting)")
    p.add_argument("--prune-failed-prefix", action="store_true",
                   help="after a rejected candidate, prune its plan up to the transition where "
                        "it failed on the first plant (SearchConfig.prune_failed_prefix; "
                        "default: off, the paper's setting)")
    p.add_argument("--no-lock-step-overlap", dest="overlap", action="store_false",
                   help="in lock step, run no search while a verification call is in flight "
                        "(Planner.search_many overlap; the same results, for timing)")
    p.add_argument("--out", default="search_bench")
    args = p.parse_args(argv)
    cli.use_host_cores()                    # before JAX's backends start
    seeds = cli.parse_seeds(args.seeds, "--seeds")
    rows, stopped = [], ""
    signal.signal(signal.SIGTERM, _stop)
    for text in args.variants:
        t0 = time.perf_counter()
        res, run_s, why = run_variant(text, seeds, Path(args.out) / text.replace(":", "_"),
                                      args.batch_envs, args.max_candidates, args.max_rollouts,
                                      args.max_iterations, args.max_idle_iterations,
                                      args.prune_failed_prefix, args.overlap)
        if why:
            stopped = (f"STOPPED ({why}) during {text}: its row holds the {len(res)} of "
                       f"{len(seeds)} seeds its CSV has (partial), later variants did not run; ")
        rows.append(summary_row(text, res, run_s, time.perf_counter() - t0))
        print(rows[-1], flush=True)
        if stopped:
            break
    print(common.append(
        "Search (the library's Planner over seeds)",
        ["variant", "plant", "plants K", "networks", "kinematics", "seeds", "success %",
         "verification rollouts (mean)", "iterations (median)", "wall s (median, compile apart)",
         "sum of per-seed wall s", "run s (compile apart)", "process s (incl. compile)",
         "contact err cm (mean, found plans)", "iterations (mean, found plans)"], rows,
        notes=stopped + f"Seeds {args.seeds}; variant gait:ratio:method:adjust:alpha:beta[:kinematics"
              "[:K[:plant[:networks]]]] (K may be KqQ); plants: mjxplan/plant.py (K of them: the "
              "plant named and K - 1 randomized samples; a candidate passes on its quorum, "
              "default verify.default_quorum); networks: the shipped set named "
              "(mjxplan/networks.py NETWORK_SETS) or a train --out directory; batch-envs "
              f"{args.batch_envs or 'default (cli.default_batching)'}; max-candidates "
              f"{args.max_candidates or 'default (cli.default_batching)'}; max-rollouts "
              f"{args.max_rollouts or 'none'}; max-iterations "
              f"{args.max_iterations or 'default'}; max-idle-iterations "
              f"{args.max_idle_iterations or 'none'}; prune-failed-prefix "
              f"{'on' if args.prune_failed_prefix else 'off'}; lock-step overlap "
              f"{'on' if args.overlap else 'off'}"
              "; run s: the whole process's search time without compilation (seeds run in "
              "lock step overlap, so it is less than the sum of per-seed walls); "
              "per-seed CSVs under " + args.out + "."))
    if stopped:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
