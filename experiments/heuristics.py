"""The paper's Table 2 (safety and accuracy heuristics): an alpha x beta grid at the smallest
stones (ratio 0.50, 7 cm), dyn + adjust, both gaits, seeds 0-99, in an experiment setting
(``--setting realistic|ideal``, ``experiments.sweep``).

    python -m experiments.heuristics                   # the grid, resumable
    python -m experiments.heuristics --table-only      # the table from the CSV

Writes ``OUT/heuristics.csv`` (one row per search; a rerun skips the rows present),
``OUT/heuristics_runs.csv`` and ``OUT/heuristics.md``: the table in the layout of the paper's
Table 2, each of our rows followed, where the paper has the same (alpha, beta), by the paper's.
Means over the successful searches, as the paper's (``experiments.sweep``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import sweep
from mjxplan import cli, distributed, terrain as terrain_lib

GRID = "0,0.2,0.4"


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m experiments.heuristics", description=__doc__.splitlines()[0])
    sweep.add_common_arguments(p)
    p.add_argument("--alphas", default=GRID, help="alpha values (default %(default)s)")
    p.add_argument("--betas", default=GRID, help="beta values (default %(default)s)")
    p.add_argument("--ratio", type=float, default=0.5, help="stone size ratio (default 0.5)")
    p.add_argument("--method", default="dyn+adjust",
                   help=f"one of {', '.join(sweep.METHODS)} (default %(default)s)")
    p.add_argument("--table-only", action="store_true", help="only rewrite the table")
    return p


def _row(name: str, s) -> str:
    n = sweep.number
    return (f"| {name} | {s[0]:.0f}% | {n(s[1], '.2f')} | {n(s[2], '.2f')} | {n(s[3], '.1f')} | "
            f"{n(s[4], '.2f')} |")


def table(csv_path: Path, seeds: set[int], ratio: float, method: str,
          experiment: sweep.ExperimentSetting = sweep.SETTINGS["ideal"]) -> str:
    """The Table 2 layout: per gait, our grid rows (best success first), the paper's beside;
    the rows of ``experiment``."""
    rows = [r for r in sweep.setting_rows(csv_path, experiment)
            if r["size_ratio"] == f"{ratio:g}" and sweep.row_key(r)[2] == method]
    stats = sweep.summarize(rows, seeds)
    lines = [f"Stone side {100 * ratio * terrain_lib.TerrainConfig().base_side:.1f} cm, "
             f"{method}, seeds {min(seeds)}-{max(seeds)}; ours (searches per row in brackets) "
             "and the paper's rows.", "",
             "| Algorithm | Success Rate | #NMPC Calls | Time (s) | Iterations | "
             "Contacts Error (cm) |", "|---|---|---|---|---|---|"]
    for gait, title in (("jump", "Jumping"), ("trot", "Trotting")):
        mine = {(float(k[3]), float(k[4])): s for k, s in stats.items() if k[0] == gait}
        paper = {(a, b): v for (g, a, b), v in sweep.PAPER_TABLE2.items() if g == gait}
        if not mine and not paper:
            continue
        lines.append(f"| **{title}** | | | | | |")
        for ab in sorted(set(mine) | set(paper)):
            name = f"α={ab[0]:g}, β={ab[1]:g}"
            if ab in mine:
                s = mine[ab]
                lines.append(_row(f"{name} (ours, {s.searches})", (
                    s.success_pct, s.rollouts, s.seconds, s.iterations, s.contact_error_cm)))
            if ab in paper:
                lines.append(_row(f"{name} (paper)", paper[ab]))
    lines += ["", f"{experiment.describe()} ({sweep.plants_of(rows)}). "
              + sweep.footer(csv_path, "Grid")]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    cli.use_host_cores(args)                # before JAX's backends start
    try:
        seeds = cli.parse_seeds(args.seeds, "--seeds")
        ratio = terrain_lib.check_ratio(args.ratio)
        alphas = cli.parse_floats(args.alphas, "--alphas")
        betas = cli.parse_floats(args.betas, "--betas")
        gaits = sweep.parse_gaits(args.gaits)
        sweep.check_methods([args.method])
        experiment = sweep.experiment_of(args)
        resolved = experiment.resolved()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "heuristics.csv"
    cli.start_distributed(p, args)
    if not args.table_only:
        cli.enable_compilation_cache()
        sweep.stop_on_sigterm()
        cells = [sweep.Cell(g, ratio, args.method, a, b, experiment=resolved)
                 for g in gaits for a in alphas for b in betas]
        n = sweep.run_share(cells, seeds, csv_path, args)
        if distributed.is_main():
            print(f"{n} searches run; results in {csv_path}")
    if not distributed.is_main():               # process 0 writes the table, once every
        return 0                                # process is done (run_share)
    try:
        text = table(csv_path, set(seeds), ratio, args.method, experiment)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    (out / "heuristics.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
