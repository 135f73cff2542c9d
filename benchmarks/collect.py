"""Collection throughput: runs ``mjxplan.collect`` and appends transitions/s to BENCHMARKS.md.

    python -m benchmarks.collect --gait jump --transitions 143000 --num-envs 8192 \\
        --plan-length 18 --out /tmp/data/jump
"""

from __future__ import annotations

import argparse
import dataclasses

from benchmarks import common
from mjxplan import collect
from mjxplan import plant as plant_lib


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gait", default="jump")
    p.add_argument("--transitions", type=int, default=3000)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--plan-length", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    for f in dataclasses.fields(collect.PlanDistribution):
        p.add_argument("--" + f.name.replace("_", "-"), type=float, default=None,
                       help=f"plan distribution: {f.name} (default: the gait's)")
    p.add_argument("--plant", default=collect.CollectConfig().plant,
                   choices=plant_lib.KINDS)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    plans = collect.plans_from_args(args)
    cfg = collect.CollectConfig(gait=args.gait, transitions=args.transitions,
                                num_envs=args.num_envs, plan_length=args.plan_length,
                                seed=args.seed, plans=plans, plant=args.plant)
    s = collect.collect(cfg, args.out, progress=False)
    err = s["contact_error_cm"]
    ranges = (f"{plans.forward_min:g}..{plans.forward_max:g} / {plans.lateral:g} / "
              f"{plans.perturbation:g} / {plans.height:g}")
    row = [args.gait, args.plant, ranges, f"{s['transitions']:,}", args.num_envs, args.plan_length,
           s["new_shards"], f"{s['transitions_per_second']:,.0f}", f"{s['run_seconds']:.1f}",
           f"{s['compile_seconds']:.1f}", f"{s['wall_seconds']:.1f}",
           f"{100 * s['positive_fraction']:.1f}", f"{100 * s['reset_fraction']:.1f}",
           f"{err['mean']:.2f} / {err['median']:.2f}", s["devices"]]
    print(common.append("Flat-ground data collection (python -m mjxplan.collect)",
                        ["gait", "plant", "forward / lateral / perturbation / height m",
                         "transitions", "envs", "plan length", "shards",
                         "transitions/s (compile apart)", "run s", "compile s", "wall s",
                         "positive %", "reset %", "contact err cm mean / median (positive)",
                         "devices"], [row],
                        notes="Plan distribution (mjxplan/collect.py PlanDistribution): "
                              "forward step range, largest lateral step, per-foot perturbation "
                              "and target height; plants: mjxplan/plant.py (randomized: "
                              "each environment its own sample); seed "
                              f"{args.seed}; rows recorded = rounds x envs x plan length, "
                              "truncated to --transitions."))


if __name__ == "__main__":
    main()
