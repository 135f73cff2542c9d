"""The paper's Figure (search performance against stone size): stone size ratios x methods
{kin, kin+adjust, dyn, dyn+adjust} x gaits x seeds, alpha = beta = 0, in an experiment setting
(``--setting realistic``, the default: nominal plant, robust verification, the paper's
envelope; ``--setting ideal``: the committed ideal-plant results; ``experiments.sweep``).
The ratios: the paper's five (0.70-0.50) and 0.40 and 0.30 (5.6 and 4.2 cm) beyond them.

    python -m experiments.stone_size_sweep                    # the full sweep, resumable
    python -m experiments.stone_size_sweep --plot-only        # figure and table from the CSV

The RL baseline (issue 24): the rows ``python -m mjxplan.rl.evaluate`` writes (method ``ppo``,
the nominal plant), ``--policy CSV`` (default ``OUT/ppo.csv`` when it exists), join the table
(method ``ppo``, success rate and episodes only: a policy does not search) and the figure's
success panel as one more line per gait panel, over the same seeds.

Writes ``OUT/stone_size_sweep.csv`` (one row per search; a rerun skips the rows present),
``OUT/stone_size_sweep_runs.csv`` (process time per run of a gait and adjustment),
``OUT/stone_size_sweep.png`` (success rate, verification rollouts, search time and contact
error against stone side, both gaits; cells with under half of the seeds searched are left
out and counted in the title) and ``OUT/stone_size_sweep.md`` (the table). Rollouts,
time and contact error are means over the successful searches (``experiments.sweep``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from experiments import robustness, sweep
from mjxplan import cli, distributed, records, terrain as terrain_lib

#: The paper's five ratios and two smaller ones (5.6 and 4.2 cm), where methods break.
RATIOS = "0.70,0.65,0.60,0.55,0.50,0.40,0.30"
METRICS = {"success_pct": "success rate (%)", "rollouts": "verification rollouts",
           "seconds": "search time (s)", "iterations": "iterations",
           "contact_error_cm": "contact error (cm)",
           "robustness_pct": "plan robustness (%)"}


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m experiments.stone_size_sweep",
                   description=__doc__.splitlines()[0])
    sweep.add_common_arguments(p)
    p.add_argument("--ratios", default=RATIOS, help="stone size ratios (default %(default)s)")
    p.add_argument("--methods", default=",".join(sweep.METHODS),
                   help="comma-separated subset of %(default)s")
    p.add_argument("--plot-only", action="store_true", help="only redraw figure and table")
    p.add_argument("--policy", help="the policy's evaluation rows (mjxplan.rl.evaluate --out; "
                                    "default OUT/ppo.csv when it exists)")
    return p


def cells(gaits, ratios, methods, experiment: sweep.ExperimentSetting = sweep.SETTINGS["ideal"]
          ) -> list[sweep.Cell]:
    """Ordered so that a partial sweep already covers every method on the smallest stones."""
    return [sweep.Cell(g, r, m, experiment=experiment)
            for r in sorted(ratios) for g in gaits for m in methods]


#: The figure leaves out a cell with fewer searches than this share of the seeds (the table
#: lists every cell), so that the first few searches of a cell draw no point.
FIGURE_MIN_SHARE = 0.5

#: The records' method of a policy's rows (``mjxplan.rl.evaluate.METHOD``; not imported: the
#: RL extra is optional).
POLICY_METHOD = "ppo"


def _order(method: str) -> int:
    """Table order: the search methods as ``sweep.METHODS``, then the policy."""
    return list(sweep.METHODS).index(method) if method in sweep.METHODS else len(sweep.METHODS)


def robustness_table(by_cell: dict[tuple, list[dict]], measured: dict[tuple[str, ...], float],
                     side: dict[str, float]) -> str:
    """Plan robustness as a gait x method by stone side table (markdown): each cell's mean
    robustness in %, with (measured / found) plans where not every found plan is measured.
    ``by_cell``: the rows by ``sweep.row_key`` (those of alpha = beta = 0 are the table's);
    ``measured``: ``robustness.read``'s; ``side``: the stone side (cm) of each size ratio."""
    keys = [k for k in by_cell if k[3:] == ("0", "0")]
    ratios = sorted({k[1] for k in keys}, key=lambda r: side[r])
    head = ("| gait | method | " + " | ".join(f"{side[r]:.1f}" for r in ratios) + " cm |\n"
            + "|---|---|" + "---|" * len(ratios))
    lines = []
    for g, m in sorted({(k[0], k[2]) for k in keys}, key=lambda gm: (gm[0], _order(gm[1]))):
        cells = []
        for r in ratios:
            rows = by_cell.get((g, r, m, "0", "0"), [])
            found = sum(x["success"] == "1" for x in rows)
            n = sum(x["success"] == "1" and records.key_of(x) in measured for x in rows)
            rob = 100 * robustness.mean_robustness(rows, measured)
            cells.append(sweep.number(rob, ".0f") + (f" ({n}/{found})" if n < found else ""))
        lines.append(f"| {g} | {m} | " + " | ".join(cells) + " % |")
    return ("Plan robustness by stone side (mean % of the plants a found plan succeeds on; in "
            "brackets: plans measured / found, where not all):\n\n" + head + "\n"
            + "\n".join(lines))


def report(csv_path: Path, seeds: set[int], out: Path, policy_csv: Path | None = None,
           experiment: sweep.ExperimentSetting = sweep.SETTINGS["ideal"]) -> str:
    """Writes the figure and the markdown table; returns the table. ``policy_csv``: a
    policy's evaluation rows, drawn beside the searches (their ``ppo`` rows over ``seeds``);
    ``experiment``: the setting whose rows are summarised."""
    rows = sweep.setting_rows(csv_path, experiment)
    searched_rows = list(rows)
    stats = sweep.summarize([r for r in rows if r["alpha"] == "0" and r["beta"] == "0"], seeds)
    policy = [r for r in records.read(policy_csv) if r["method"] == POLICY_METHOD] \
        if policy_csv is not None else []
    stats.update(sweep.summarize(policy, seeds))
    rows += policy
    side = {r["size_ratio"]: float(r["stone_side_cm"]) for r in rows}
    measured = robustness.read(csv_path)
    k_rob = "/".join(str(k) for k, _ in sorted(robustness.measured_with(csv_path))) or str(
        robustness.PLANTS)
    by_cell: dict[tuple, list[dict]] = {}
    for r in records.unique(searched_rows):
        if int(r["env_seed"]) in seeds:
            by_cell.setdefault(sweep.row_key(r), []).append(r)
    lines = ["| gait | method | stone side cm | searches | success % | verification rollouts "
             "| search s | iterations | contact error cm | plan robustness % |",
             "|" + "---|" * 10]
    curves: dict[tuple[str, str], dict[str, list]] = {}
    undrawn = 0                                         # cells short of FIGURE_MIN_SHARE
    for key, s in sorted(stats.items(), key=lambda kv: (
            kv[0][0], _order(kv[0][2]), -float(kv[0][1]))):
        g, ratio, m = key[:3]
        searched = m != POLICY_METHOD                  # a policy: success and episodes only
        rob = 100 * robustness.mean_robustness(by_cell.get(key, []), measured)
        n = sweep.number
        lines.append(f"| {g} | {m} | {side[ratio]:.1f} | {s.searches} | {s.success_pct:.0f} | "
                     + (f"{n(s.rollouts, '.2f')} | {n(s.seconds, '.2f')} | "
                        f"{n(s.iterations, '.0f')} | {n(s.contact_error_cm, '.2f')} | "
                        f"{n(rob, '.0f')} |" if searched
                        else "- | - | - | - | - |"))
        if s.searches < FIGURE_MIN_SHARE * len(seeds):
            undrawn += 1
            continue
        c = curves.setdefault((g, m), {"side_cm": [], **{k: [] for k in METRICS}})
        c["side_cm"].append(side[ratio])
        values = {**dataclasses.asdict(s), "robustness_pct": rob}
        for k in METRICS:
            c[k].append(values[k] if searched or k == "success_pct" else float("nan"))
    text = ("\n".join(lines) + f"\n\n{experiment.describe()} ({sweep.plants_of(searched_rows)})."
            f" {sweep.footer(csv_path, 'Sweep')} Plan robustness: the found plans' mean share "
            f"of {k_rob} fresh randomized plants they succeed on, of those measured "
            f"(python -m experiments.robustness --results {csv_path}; measured on "
            f"{', '.join(robustness.measured_on(csv_path)) or 'none so far'}; - where not "
            f"measured).\n")
    if measured:
        text += "\n" + robustness_table(by_cell, measured, side) + "\n"
    if policy:
        text += (f"\nPolicy rows ({POLICY_METHOD}): {policy_csv}, "
                 f"{', '.join(sorted({r['networks'] for r in policy}))}, "
                 f"{', '.join(sorted({r['plant'] for r in policy}))} plant; a row per episode "
                 "(python -m mjxplan.rl.evaluate).\n")
    (out / "stone_size_sweep.md").write_text(text)
    paper = {f"paper {g} dyn+adjust (Table 2)": dict(
        side_cm=[7.0], **dict(zip(("success_pct", "rollouts", "seconds", "iterations",
                                   "contact_error_cm"), ([v] for v in sweep.PAPER_TABLE2[
                                       (g, 0.0, 0.0)])))) for g in ("jump", "trot")}
    try:
        from mjxplan import viz
        labels = dict(METRICS)
        if not measured:                      # no robustness pass yet: no empty panel
            labels.pop("robustness_pct")
        else:
            labels["robustness_pct"] = f"plan robustness (% of {k_rob} plants)"
        if sweep.largest_batch(csv_path) > 1:
            labels["seconds"] = "time to a plan, lock step (s)"
        viz.sweep_png(out / "stone_size_sweep.png", curves, labels, paper,
                      title=f"search against stone size (alpha = beta = 0), {experiment.name} "
                            "setting; solid jump, dashed trot"
                            + (f"; {undrawn} cell{'s' * (undrawn > 1)} with under "
                               f"{FIGURE_MIN_SHARE:.0%} of the seeds not drawn" if undrawn
                               else ""))
    except ImportError as e:
        print(f"no figure: {e}", file=sys.stderr)
    return text


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    cli.use_host_cores(args)                # before JAX's backends start
    try:
        seeds = cli.parse_seeds(args.seeds, "--seeds")
        ratios = [terrain_lib.check_ratio(r) for r in cli.parse_floats(args.ratios, "--ratios")]
        gaits = sweep.parse_gaits(args.gaits)
        methods = sweep.check_methods([m for m in args.methods.split(",") if m])
        experiment = sweep.experiment_of(args)
        resolved = experiment.resolved()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.policy and not Path(args.policy).is_file():
        print(f"error: --policy {args.policy}: no such file", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "stone_size_sweep.csv"
    cli.start_distributed(p, args)
    if not args.plot_only:
        cli.enable_compilation_cache()
        sweep.stop_on_sigterm()
        n = sweep.run_share(cells(gaits, ratios, methods, resolved), seeds, csv_path, args)
        if distributed.is_main():
            print(f"{n} searches run; results in {csv_path}")
    if distributed.is_main():                   # once every process is done (run_share)
        policy = Path(args.policy) if args.policy else out / "ppo.csv"
        try:
            print(report(csv_path, set(seeds), out, policy if policy.exists() else None,
                         experiment))
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
