"""``python -m mjxplan.search``: search and verify contact plans on stepping-stone terrains.

Its flags are generated from ``PlannerConfig``, ``SearchConfig`` and ``KinematicLimits`` (help
from their docstrings), plus what only the CLI has: which terrains, the batching, the output.
Per terrain it prints the outcome, writes ``envN_plan.json`` (``records.plan_json``), a top-down
PNG (viz extra) and a row of ``results.csv`` (``records``; a rerun skips finished seeds);
``--video`` renders the verified plan as a GIF.

Several processes (``--coordinator HOST:PORT --num-processes N --process-id I``,
``mjxplan.distributed``): the seed list is partitioned (``distributed.share``), every process
appends its rows to the same ``results.csv`` (a shared ``--out``; ``records.append`` locks) or
to its own (``python -m mjxplan.records merge`` joins them); process 0 prints its own searches
and, once every process is done (``distributed.barrier``), the summary over all of them.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from mjxplan import cli
from mjxplan import distributed
from mjxplan import gait as gait_lib
from mjxplan import networks
from mjxplan import records
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.search.config import PlannerConfig, SearchConfig
from mjxplan.search.planner import Planner
from mjxplan.search.tree import SearchResult


def video(planner: Planner, terrain: terrain_lib.Terrain, footholds: np.ndarray,
          path: str, fps: float = 25.0) -> str:
    """Re-simulates a plan's verification (footholds [T, 4, 3], with the planner's target
    adjustment) recording the robot's pose, and renders it to the GIF ``path``."""
    from mjxplan import video as video_lib
    vc = planner.verify_config
    rec = dataclasses.replace(vc, rollout=dataclasses.replace(vc.rollout, record_qpos=True))
    cfg = planner.config                           # on the first of the planner's plants
    plant, keys = verify_lib.verification_plants(planner.robot, 1, cfg.plant, cfg.plant_seed)
    v = verify_lib.verify(planner.robot, terrain, np.asarray(footholds)[None], rec,
                          residual_fn=planner.residual_fn, plant=plant, keys=keys)
    trace = np.asarray(v.transitions.qpos_trace[0])               # [T + settle, R, nq]
    cc = vc.rollout.controller
    every = max(1, int(round(1.0 / (fps * cc.replan_steps * cc.physics_dt))))
    frames = trace.reshape(-1, trace.shape[-1])[::every]
    fps = 1.0 / (every * cc.replan_steps * cc.physics_dt)
    backend = video_lib.write_gif(path, terrain_lib.to_json(terrain), frames, fps)
    ok = "verified" if bool(np.asarray(v.success)[0]) else "NOT verified on replay"
    return f"{path} ({len(frames)} frames at {fps:.0f} fps, MUJOCO_GL={backend}; plan {ok})"


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m mjxplan.search",
                   description="Search and verify a contact plan across stepping stones.")
    p.add_argument("--env-seed", default="0", help="environment seed, range (0-99) or list")
    p.add_argument("--terrain", help="plan on this terrain JSON file instead of a seed")
    p.add_argument("--size-ratio", type=cli.real("--size-ratio"), default=0.5,
                   help="stone side / 0.14 m for generated terrains (default %(default)s)")
    cli.add_config_arguments(p, PlannerConfig, defaults={"max_candidates": None, "plants": None,
                                                         "verify_cores": None},
                             helps={"max_candidates": "Default: decided by the backend "
                                                      "(cli.default_batching).",
                                    "plants": "Default: decided by the backend "
                                              "(cli.default_batching: 1 on a CPU, "
                                              f"{cli.ACCELERATOR_PLANTS} on an accelerator).",
                                    "verify_cores": "Default: decided by the backend "
                                                    "(cli.default_batching: on a CPU as many "
                                                    "as a call has rollouts, up to the cores; "
                                                    "0 on an accelerator)."})
    cli.add_config_arguments(p, SearchConfig)
    p.add_argument("--batch-envs", type=cli.integer("--batch-envs", True), default=None,
                   help="environments searched in lock step, their candidates verified in one "
                        "batched call (default: 1 on a CPU; on an accelerator, "
                        f"{cli.ACCELERATOR_PLANS_PER_CALL} plans per call: 128 environments of "
                        "8 candidates)")
    p.add_argument("--out", default="search_out", help="directory for plans, pictures, CSV")
    p.add_argument("--no-picture", action="store_true", help="skip the top-down PNG")
    p.add_argument("--video", metavar="FILE.gif",
                   help="render the verified plan as a GIF (one environment only; MuJoCo's "
                        "offscreen renderer, see mjxplan/video.py for the OpenGL needs)")
    cli.add_distributed_arguments(p)
    return p


def picture(out: Path, name: str, terrain: terrain_lib.Terrain, r: SearchResult,
            title: str) -> None:
    """The top-down PNG of a search's plan (nothing without the viz extra: matplotlib)."""
    from mjxplan import viz
    tr = r.verification.transitions if r.verification is not None else None
    start = np.asarray(terrain.centers)[np.asarray(terrain.start)][None]
    path = None if r.footholds is None else np.concatenate([start, r.footholds])
    got = None if tr is None else np.concatenate([start, np.asarray(tr.achieved)[:len(r.plan)]])
    try:
        viz.terrain_png(out / f"{name}.png", terrain, path, got, r.success, title=title)
    except ImportError:
        pass


def _quiet(*args, **kwargs) -> None:
    """``print`` on the processes other than 0."""


def report(out: Path, seed: int | None, terrain: terrain_lib.Terrain, r: SearchResult,
           setting: records.Setting, compile_s: float, draw: bool, say=print) -> None:
    """Prints (``say``) one search's outcome and writes its CSV row, plan JSON and picture."""
    import json
    name = "terrain" if seed is None else f"env{seed}"
    if seed is not None:
        records.append(out / "results.csv", setting.record(r, seed))
    (out / f"{name}_plan.json").write_text(
        json.dumps(records.plan_json(r, terrain_lib.to_json(terrain), setting.meta(seed)))
        + "\n")
    err = "-" if math.isnan(r.contact_error) else f"{100 * r.contact_error:.2f} cm"
    say(f"{name}: {'plan found and verified' if r.success else 'no plan found'}; "
          f"{r.iterations} iterations, {r.verification_rollouts} verification rollouts "
          f"in {r.verification_calls} calls, {r.wall_seconds:.2f} s"
          + (f" (+ {compile_s:.1f} s compile)" if compile_s else "")
          + f", contact error {err}"
          + (f", succeeded on {r.plant_success * setting.plants:.0f} of {setting.plants} plants"
             if r.success and setting.plants > 1 else ""), flush=True)
    if r.success:
        say("  plan (stones FL FR RL RR): " + " -> ".join(
            "(" + " ".join(str(int(x)) for x in row) + ")" for row in r.plan))
    if draw:
        picture(out, name, terrain, r, f"{name} {setting.gait} {setting.method}")


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    cli.use_host_cores(args)                # before JAX's backends start
    cli.start_distributed(p, args)          # before any JAX computation (terrain files too)
    say = print if distributed.is_main() else _quiet
    try:
        search_config = cli.config_from_args(SearchConfig, args)
        gait_lib.get(args.gait)
        if args.terrain:
            terrains = [(None, terrain_lib.load(args.terrain))]
        else:
            ratio = terrain_lib.check_ratio(args.size_ratio)
            seeds = cli.parse_seeds(args.env_seed)
            terrains = [(s, None) for s in seeds]
        if args.video and len(terrains) != 1:
            raise ValueError("--video needs a single environment (one --env-seed or --terrain)")
        if args.video and not args.video.lower().endswith(".gif"):
            raise ValueError(f"--video writes a GIF; give a .gif file name, got {args.video!r}")
        terrains = distributed.share(terrains)       # this process's seeds
        out = Path(args.out)
        csv_path = out / "results.csv"
        done = records.done_keys(csv_path) if not args.terrain else set()
        batching = cli.default_batching(len(terrains), args.batch_envs, args.max_candidates,
                                        plants=args.plants, verify_cores=args.verify_cores)
        config = cli.config_from_args(PlannerConfig, args, max_candidates=batching.max_candidates,
                                      plants=batching.plants,
                                      verify_cores=batching.verify_cores)
        setting = records.Setting(args.gait, args.size_ratio, args.method, args.adjust,
                                  args.alpha, args.beta, config.plant, config.plants,
                                  config.quorum, search_config.kinematics_name,
                                  config.networks).fingerprinted()
        todo = []
        for seed, terrain in terrains:
            if seed is not None and setting.key(seed) in done:
                say(f"env {seed}: already in {csv_path}, skipped")
                continue
            todo.append((seed, terrain if terrain is not None
                         else terrain_lib.from_seed(seed, ratio)))
        say(f"verification: {config.plant} plant"
            + (f" + {config.plants - 1} randomized (seed {config.plant_seed}), a candidate "
               f"passes on {config.quorum} of {config.plants}" if config.plants > 1 else "")
            + (f", split across {config.verify_cores} CPU cores" if config.verify_cores else "")
            + f"; {search_config.kinematics_name} kinematic envelope; {config.networks} "
              "networks", flush=True)
        cli.enable_compilation_cache()
        num_stones = (terrains[0][1].num_stones if args.terrain and terrains
                      else terrain_lib.TerrainConfig().num_stones)
        planner = Planner(config, num_stones=num_stones)
        planner.verify_devices()                    # enough CPU devices, or one line
        planner.load_networks([search_config])
    except (ValueError, networks.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    results: list[SearchResult] = []

    reported = [0.0]                     # compile seconds already reported

    def done_one(i, r):
        results.append(r)
        seed, terrain = todo[i]
        report(out, seed, terrain, r, setting, planner.compile_seconds - reported[0],
               not args.no_picture, say)
        reported[0] = planner.compile_seconds

    t_start = time.perf_counter()
    planner.search_all([t for _, t in todo], search_config, batching.batch_envs, done_one)
    total = time.perf_counter() - t_start - planner.compile_seconds
    if distributed.process_count() > 1:
        distributed.barrier("mjxplan.search: every share searched")
        if not args.terrain:
            summary(csv_path, setting, seeds, say)
    elif len(todo) > 1:
        print(f"{sum(r.success for r in results)} / {len(todo)} plans found; {total:.1f} s "
              f"in total (compile apart: {planner.compile_seconds:.1f} s), "
              f"{batching.batch_envs} environment(s) per batch")
    any_found = any(r.success for r in results)
    if args.video and any_found:                    # one environment (checked above)
        try:
            print(f"video: {video(planner, todo[0][1], results[0].footholds, args.video)}")
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    elif args.video and todo:
        print("video: no verified plan to render", file=sys.stderr)
    return 0 if any_found or not todo else 1


def summary(csv_path: Path, setting: records.Setting, seeds: list[int], say=print) -> None:
    """Process 0's closing line over every process's searches of ``seeds`` in ``csv_path``
    (the shared results file; rows of processes writing elsewhere are not counted)."""
    keys = {setting.key(s) for s in seeds}
    rows = [r for r in records.unique(records.read(csv_path)) if records.key_of(r) in keys]
    say(f"{sum(r['success'] == '1' for r in rows)} / {len(rows)} plans found over "
        f"{distributed.process_count()} processes; {len(rows)} of the {len(seeds)} seeds in "
        f"{csv_path}" + ("" if len(rows) == len(seeds) else
                         " (the others' rows are in their own --out: python -m "
                         "mjxplan.records merge)"))


if __name__ == "__main__":
    sys.exit(main())
