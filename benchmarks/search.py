"""Search benchmark: runs ``python -m mjxplan.search`` over a range of seeds for each variant
and appends success rate, verification rollouts, iterations, wall time and contact error to
BENCHMARKS.md.

    python -m benchmarks.search --seeds 0-49 --variants jump:0.5:dyn:adjust:0.2:0.4 \\
        jump:0.7:dyn:adjust:0.2:0.4 trot:0.5:dyn:adjust:0:0 jump:0.5:kin:adjust:0.2:0.4

A variant is ``gait:ratio:method:adjust|noadjust:alpha:beta``. Per-seed rows go to
``--out/VARIANT/results.csv`` (the search CLI's resumable CSV: a rerun skips finished seeds,
and the table is computed from the CSV, so it covers resumed runs too, except "run s", the
last process's search time).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time
from pathlib import Path

from benchmarks import common
from mjxplan import search


def _variant(text: str) -> tuple[list[str], str]:
    gait, ratio, method, adjust, alpha, beta = text.split(":")
    args = ["--gait", gait, "--size-ratio", ratio, "--method", method,
            "--adjust" if adjust == "adjust" else "--no-adjust", "--alpha", alpha, "--beta", beta]
    return args, text.replace(":", "_")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-49")
    p.add_argument("--variants", nargs="+", default=["jump:0.5:dyn:adjust:0.2:0.4"])
    p.add_argument("--batch-envs", type=int, default=None)
    p.add_argument("--max-candidates", type=int, default=None)
    p.add_argument("--out", default="search_bench")
    args = p.parse_args(argv)
    rows = []
    for text in args.variants:
        cli_args, name = _variant(text)
        out = Path(args.out) / name
        extra = ["--batch-envs", str(args.batch_envs)] if args.batch_envs else []
        if args.max_candidates:
            extra += ["--max-candidates", str(args.max_candidates)]
        t0 = time.perf_counter()
        run: dict = {}
        search.main(["--env-seed", args.seeds, *cli_args, "--out", str(out), "--no-picture",
                     *extra], run)
        elapsed = time.perf_counter() - t0
        with (out / "results.csv").open() as f:
            res = list(csv.DictReader(f))
        seeds = set(search.parse_seeds(args.seeds))
        res = [r for r in res if int(r["env_seed"]) in seeds]
        ok = [r for r in res if r["success"] == "1"]
        med = lambda k, rs=res: statistics.median(float(r[k]) for r in rs) if rs else float("nan")  # noqa: E731
        err = [float(r["contact_error_cm"]) for r in ok]
        rows.append([text, len(res), f"{100 * len(ok) / max(len(res), 1):.0f}",
                     f"{statistics.mean(float(r['verification_rollouts']) for r in res):.2f}",
                     f"{med('iterations'):.0f}", f"{med('wall_seconds'):.2f}",
                     f"{sum(float(r['wall_seconds']) for r in res):.1f}",
                     f"{run.get('seconds', float('nan')):.1f}", f"{elapsed:.0f}",
                     f"{statistics.mean(err):.2f}" if err else "-"])
        print(rows[-1], flush=True)
    print(common.append(
        "Search (python -m mjxplan.search over seeds)",
        ["variant gait:ratio:method:adjust:alpha:beta", "seeds", "success %",
         "verification rollouts (mean)", "iterations (median)", "wall s (median, compile apart)",
         "sum of per-seed wall s", "run s (compile apart)", "process s (incl. compile)",
         "contact err cm (mean, found plans)"], rows,
        notes=f"Seeds {args.seeds}; shipped checkpoints; batch-envs "
              f"{args.batch_envs or 'default (1 on CPU, 128 on an accelerator)'}; "
              "max-candidates "
              f"{args.max_candidates or 'default (8 in lock step on an accelerator, else 1)'}"
              "; run s: the whole process's search time without compilation (seeds run in "
              "lock step overlap, so it is less than the sum of per-seed walls); "
              "per-seed CSVs under " + args.out + "."))


if __name__ == "__main__":
    main()
