"""Stepping-stone benchmark: physics cost on stones, batched verification cost, and how often
``verify`` accepts the straight-ahead reference plan.

    python -m benchmarks.terrain                                   # everything, CPU-sized
    python -m benchmarks.terrain --sections physics --batches 64 512
    python -m benchmarks.terrain --sections verify                 # on a GPU: 1 vs 64 plans
    python -m benchmarks.terrain --sections verify --verify-plants ideal,nominal,randomized
    python -m benchmarks.terrain --sections adjustment --plans docs/search/cpu_seeds0-49_*.csv
    python -m benchmarks.terrain --sections adjustment --plans straight --ratios 0.5

Sections (each appends its table to BENCHMARKS.md):
- physics: physics steps/s of a joint-PD stand on flat ground and on stones (each robot its own
  generated terrain, standing on the start stones), same batch and run; the ratio.
- verify: wall time of one ``verify`` call against its plans (``--verify-sizes``, default 1
  and 64; straight plans, jump), compile apart, the ratio to the first size, on each plant
  kind of ``--verify-plants`` (default ideal; each plan its own plant).
- adjustment: the plans of search result CSVs (``--plans``, the search CLI's results.csv
  format), or with ``--plans straight`` the straight-ahead plans of ``--seeds`` per gait
  (``--gaits``) and ratio (``--ratios``), verified on their terrains without and with the
  learned target adjustment, same plans, one run, on ``--adjust-plant`` (default nominal):
  success and contact error over each plan's own transitions, and over its first transition (from
  the joint-PD hold at rest) and the others apart.
- reference: per gait and stone ratio, the share of seeds (among ``--seeds``) with a
  straight-ahead plan (``terrain.straight_plan``) on which ``verify`` accepts it.
- pieces: each piece of a jump verification rollout's physics step (``mjx.step`` in a stone
  world, the controller's model terms, torque layer, estimator, and a re-plan), vmapped over
  the first of ``--batches``, on this backend: its compiled size (fusions, on a GPU about its
  kernels per call with loop bodies counted once; library calls; while loops; HLO
  instructions) and its time per call, in a loop of ``--steps`` calls whose inputs depend on
  the previous call's outputs (so that nothing is hoisted out of the loop). A GPU call of few
  plans is bound by the kernels it launches one after another, so this says where its time
  goes.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import itertools
import re

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjxplan import cli
from mjxplan import controller as ctrl
from mjxplan import gait as gait_lib
from mjxplan import measurement
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import rollout
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib

RATIOS = (0.70, 0.65, 0.60, 0.55, 0.50)


def _terrains(seeds, ratio):
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    return jax.jit(jax.vmap(lambda k: terrain_lib.make(k, ratio)))(keys)


def physics(batches: list[int], steps: int) -> None:
    flat = robot_lib.load()
    stones = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    rows = []
    for b in batches:
        d0 = rollout.init_data(flat, rollout.settle_qpos(flat))
        data = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), d0)
        run = jax.jit(jax.vmap(lambda d: rollout.pd_hold(flat, d, steps)[0].qpos))
        f_compile, f_run, _ = common.timed(run, data, repeats=2)

        def on_stones(t):
            m = terrain_lib.world_model(stones, t)
            qpos, q = terrain_lib.start_qpos(stones, t)
            d = rollout.init_data(stones, qpos, model=m)
            return rollout.pd_hold(stones, d, steps, q_ref=q, model=m)[0].qpos

        terrains = _terrains(np.arange(b), 0.6)
        s_compile, s_run, qpos = common.timed(jax.jit(jax.vmap(on_stones)), terrains, repeats=2)
        up = float(np.mean(np.asarray(qpos)[:, 2] > 0.15))
        flat_rate, stone_rate = b * steps / f_run, b * steps / s_run
        rows.append([b, steps, f"{flat_rate:,.0f}", f"{stone_rate:,.0f}",
                     f"{stone_rate / flat_rate:.2f}", f"{100 * up:.0f}",
                     f"{f_compile:.0f} / {s_compile:.0f}"])
        print(rows[-1], flush=True)
    print(common.append("Physics on stepping stones vs flat ground (joint PD stand)",
                        ["batch", "steps", "flat steps/s", "stones steps/s", "ratio",
                         "standing after %", "compile s flat / stones"], rows,
                        notes="Ideal plant (the model's own parameters, no plant applied); "
                              "35-stone scene, one generated terrain (ratio 0.60) per robot, "
                              f"feet and shanks collide with stones, broad phase keeps the "
                              f"{robot_lib.STONE_PAIRS} closest pairs per geom-type group."))


def _plans_for(seeds, ratio):
    """Terrains [B] and straight plans [B, T, 4, 3] for the seeds that have one."""
    terrains = _terrains(seeds, ratio)
    plans, keep = [], []
    for i in range(len(seeds)):
        t = jax.tree.map(lambda x: x[i], terrains)
        p = terrain_lib.straight_plan(t)
        if p is not None:
            plans.append(np.asarray(terrain_lib.stone_footholds(t, jnp.asarray(p))))
            keep.append(i)
    keep = np.asarray(keep)
    return jax.tree.map(lambda x: x[keep], terrains), np.stack(plans), np.asarray(seeds)[keep]


def verify_cost(gait: str, sizes: list[int], plants: tuple[str, ...] | list[str] = ("ideal",),
                mpc_unroll: int = 1, cores: list[int] = (0,)) -> None:
    """One verification call's wall time against its number of plans [n], on each plant kind
    of ``plants`` (each plan its own plant: randomized plants are samples from key 7), with
    the MPC's Riccati sweeps unrolled ``mpc_unroll`` knots per loop iteration, on each
    setting of ``cores`` (``PlannerConfig.verify_cores``: 0 the default device, N the call
    split across N of the host's CPU devices)."""
    stones = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    cfg = verify_lib.default_verify_config(gait)
    if mpc_unroll != 1:
        cc = cfg.rollout.controller
        cc = dataclasses.replace(cc, mpc=dataclasses.replace(cc.mpc, unroll=mpc_unroll))
        cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, controller=cc))
    params = ctrl.default_params(stones)
    terrains, plans, seeds = _plans_for(np.arange(400), 0.7)
    rows = []
    for n_cores in cores:
        devices = verify_lib.host_devices(n_cores)
        fn = verify_lib.make_verify_fn(stones, cfg, batched_terrain=True, batched_plant=True,
                                       devices=devices)
        place = functools.partial(verify_lib.replicated, devices)
        where = f"{n_cores} CPU cores" if n_cores else jax.default_backend()
        for kind in plants:
            base = None
            for n in sizes:
                idx = np.arange(n) % len(seeds)
                t = jax.tree.map(lambda x: np.asarray(x)[idx], terrains)
                compile_s, run_s, v = common.timed(
                    lambda *a: fn(*a).success,
                    *place((params, t, plans[idx].astype(np.float32), np.int32(plans.shape[1]),
                            _plants(stones, kind, n))), repeats=3)
                base = base or run_s
                rows.append([gait, kind, where, n, f"{run_s:.2f}", f"{run_s / base:.2f}",
                             f"{100 * np.mean(np.asarray(v)):.0f}", f"{compile_s:.0f}"])
                print(rows[-1], flush=True)
    print(common.append("Batched verification cost (straight plans, ratio 0.70)",
                        ["gait", "plant", "runs on", "plans per call", "wall s", "x one plan",
                         "accepted %", "compile s"], rows,
                        notes=f"Each plan on its own terrain and plant; {plans.shape[1]} "
                              "transitions + settle period + 0.3 s hold; median of 3 calls; "
                              "plants: mjxplan/plant.py (randomized: samples from key 7); "
                              f"MPC unroll {mpc_unroll} (mpc.MPCConfig.unroll)."))


def _chained_loop(f, steps: int):
    """``steps`` calls of ``f`` in one ``lax.scan``, each call's float inputs shifted by a
    number that depends on the previous call's outputs (about 1e-30 times their sum: it
    leaves the values as they are but keeps XLA from hoisting the call out of the loop)."""
    def floating(x):
        return jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)

    def run(args):
        def body(shift, _):
            moved = jax.tree.map(lambda x: x + shift.astype(x.dtype) if floating(x) else x,
                                 args)
            total = sum(jnp.sum(x.astype(jnp.float32))
                        for x in jax.tree.leaves(f(*moved)) if floating(x))
            return shift + 1e-30 * jnp.nan_to_num(total), None
        return jax.lax.scan(body, jnp.float32(0.0), None, length=steps)[0]
    return jax.jit(run)


def pieces(batch: int, steps: int) -> None:
    """Compiled size and time per call of each per-step piece of a jump verification rollout
    on a non-exact plant (the nominal one: its model terms are computed at every
    measurement), for ``batch`` robots on this backend, timed over ``steps`` chained calls.
    The physics step is the stone world's model's; a plant changes that model's numbers, not
    its shapes."""
    stones = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    cc = verify_lib.default_verify_config("jump").rollout.controller
    params = ctrl.default_params(stones)
    terrains, plans, _ = _plans_for(np.arange(40), 0.7)
    t = jax.tree.map(lambda x: x[0], terrains)
    world = terrain_lib.world_model(stones, t)
    qpos, _ = terrain_lib.start_qpos(stones, t)
    d = rollout.init_data(stones, qpos, model=world)
    contact = rollout.geom_touching(stones, d, stones.ids.foot_geom)
    rs = measurement.robot_state(stones, d.qpos, d.qvel, contact,
                                 measurement.model_terms(stones, d.qpos, d.qvel))
    cs = ctrl.init(cc, params, rs, jnp.asarray(plans[0], jnp.float32), plans.shape[1])
    parts = [
        ("mjx.step, stone world", lambda d, tau: rollout.step_with_torques(stones, d, tau, world),
         (d, jnp.zeros((4, 3)))),
        ("model terms (measurement.model_terms)",
         lambda qp, qv: measurement.model_terms(stones, qp, qv), (d.qpos, d.qvel)),
        ("torque layer (controller.torques)", lambda c, r: ctrl.torques(cc, params, c, r),
         (cs, rs)),
        ("estimator (controller.estimate)", lambda c, r: ctrl.estimate(cc, params, c, r),
         (cs, rs)),
        ("re-plan (controller.replan)", lambda c, r: ctrl.replan(cc, params, c, r), (cs, rs)),
    ]
    rows = []
    with jax.default_matmul_precision("highest"):        # as ``rollout.rollout`` runs them
        for name, f, args in parts:
            batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), args)
            text = re.sub(r"/\*.*?\*/", "", jax.jit(jax.vmap(f)).lower(*batched).compile().as_text())
            ops = collections.Counter(m.group(1) for m in
                                      re.finditer(r"= [^=\n]*? ([a-z][\w-]*)\(", text))
            compile_s, run_s, _ = common.timed(_chained_loop(jax.vmap(f), steps), batched)
            rows.append([name, batch, ops["fusion"], ops["custom-call"], ops["while"],
                         sum(ops.values()), f"{1e3 * run_s / steps:.3f}", f"{compile_s:.0f}"])
            print(rows[-1], flush=True)
    print(common.append("Compiled size and time of a verification rollout's per-step pieces",
                        ["piece", "batch", "fusions", "library calls", "while loops",
                         "HLO instructions", "ms per call", "compile s"], rows,
                        notes=f"jump, the nominal plant's pieces (a non-exact plant: model terms "
                              f"every step; the step sized with the model's own parameters), "
                              f"the stone world of seed 0 (ratio 0.70); "
                              f"per call of each piece (a re-plan runs every "
                              f"{cc.replan_steps} physics steps); loop bodies counted once; "
                              f"library calls: custom calls (LAPACK on a CPU, cuBLAS / cuSOLVER "
                              f"on a GPU); time: median of 3 loops of {steps} chained calls "
                              f"(benchmarks.terrain._chained_loop), float32 products at "
                              f"'highest' precision as in rollouts."))


PLANTS = plant_lib.KINDS


def _plants(robot, kind: str, n: int):
    """``n`` plants of ``kind`` (randomized: each its own sample, keys from seed 7)."""
    return plant_lib.batch(kind, robot, jax.random.key(7), n)


def reference(n_seeds: int, plants: list[str], gaits=("jump", "trot"), ratios=RATIOS) -> None:
    stones = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    rows = []
    for gait, kind in itertools.product(gaits, plants):
        cfg = verify_lib.default_verify_config(gait)
        for ratio in ratios:
            terrains, plans, seeds = _plans_for(np.arange(n_seeds), ratio)
            v = jax.tree.map(np.asarray, verify_lib.verify(
                stones, terrains, plans, cfg, plant=_plants(stones, kind, len(seeds))))
            err = v.contact_error[v.success] * 100
            rows.append([gait, kind, f"{ratio:.2f}", f"{0.14 * ratio * 100:.1f}", len(seeds),
                         f"{100 * v.success.mean():.0f}", f"{100 * v.on_goal.mean():.0f}",
                         f"{100 * v.transitions.collision.any(-1).mean():.0f}",
                         f"{err.mean():.2f}" if err.size else "-"])
            print(rows[-1], flush=True)
    print(common.append("Straight-ahead reference plans verified on stones",
                        ["gait", "plant", "ratio", "side cm", "seeds with a plan", "accepted %",
                         "on goal %", "with a collision %", "contact err cm (accepted)"], rows,
                        notes=f"Seeds 0-{n_seeds - 1}; plants: mjxplan/plant.py (randomized: "
                              "each plan its own sample); a straight plan exists when the six "
                              "intermediate stones of rows 1 and 3 are present; every foot "
                              "steps one column (0.18 m) per transition."))


def _search_plan_sets(csv_paths: list[str]):
    """(source, gait, ratio, terrains [B], footholds [B, T, 4, 3], own [B, T]) of the found
    plans of each search result CSV (padded to its longest plan; ``own``: a plan's own
    transitions)."""
    from mjxplan import records
    from mjxplan.search import pad_plan
    for path in csv_paths:
        found = [r for r in records.records(path) if r.success]
        if not found:
            continue
        plans = [np.asarray(r.plan) for r in found]
        length = max(len(p) for p in plans)
        terrains = [terrain_lib.from_seed(r.env_seed, found[0].size_ratio) for r in found]
        feet = np.stack([np.asarray(t.centers)[pad_plan(p, length)]
                         for t, p in zip(terrains, plans)])
        own = np.arange(length)[None] < np.asarray([len(p) for p in plans])[:, None]
        yield (path, found[0].gait, found[0].size_ratio,
               jax.tree.map(lambda *x: np.stack(x), *terrains), feet, own)


def _straight_plan_sets(gaits, ratios, n_seeds: int):
    """The same for the straight-ahead plans of seeds 0 .. n_seeds - 1 (``_plans_for``),
    per gait and ratio: plans no search chose, so neither setting is favoured."""
    for ratio in ratios:
        terrains, feet, seeds = _plans_for(np.arange(n_seeds), ratio)
        for gait in gaits:
            yield (f"straight plans, seeds 0-{n_seeds - 1}", gait, ratio, terrains, feet,
                   np.ones(feet.shape[:2], bool))


def adjustment(plan_sets, checkpoints: str | None, plant: str = "nominal") -> None:
    """The adjustment section on the ``plant`` (``_plants``: randomized, each plan its own
    sample; noise keys from seed 8) for ``plan_sets`` (``_search_plan_sets`` or
    ``_straight_plan_sets``)."""
    from pathlib import Path

    from mjxplan import networks
    stones = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    rows, sources = [], []
    for source, gait, ratio, terrains, feet, own in plan_sets:
        if source not in sources:
            sources.append(source)
        n = feet.shape[0]
        model = networks.load(Path(checkpoints) / gait / "predictor" if checkpoints
                              else networks.default_checkpoint(gait, "predictor"), "predictor")
        cfg = verify_lib.default_verify_config(gait)
        plants = _plants(stones, plant, n)
        keys = jax.random.split(jax.random.key(8), n)
        for name, fn in (("off", None), ("on", networks.adjustment_fn(model))):
            v = jax.tree.map(np.asarray, verify_lib.verify(stones, terrains, feet, cfg,
                                                             residual_fn=fn, plant=plants,
                                                             keys=keys))
            per = 100 * v.transitions.contact_error.mean(-1)               # [n, T]
            err = per[own]                                                 # per transition
            # the first transition starts from the joint-PD hold at rest, the others in stride
            first, later = per[:, 0][own[:, 0]], per[:, 1:][own[:, 1:]]
            rows.append([gait, plant, f"{ratio:g}", name, n,
                         f"{100 * v.success.mean():.0f}",
                         f"{err.mean():.3f}", f"{np.median(err):.3f}",
                         f"{np.percentile(err, 95):.3f}",
                         f"{first.mean():.3f}" if first.size else "-",
                         f"{later.mean():.3f}" if later.size else "-"])
            print(rows[-1], flush=True)
    print(common.append("Learned target adjustment on stepping stones (plans off vs on)",
                        ["gait", "plant", "ratio", "adjustment", "plans", "accepted %",
                         "contact err mean cm", "median cm", "p95 cm",
                         "first transition mean cm", "later transitions mean cm"], rows,
                        notes="Plans: " + ", ".join(
                            s if s.startswith("straight") else "the found plans of " + s
                            for s in sources) + "; each "
                              "verified on its own terrain; error over each plan's own "
                              "transitions; predictor checkpoints: "
                              + (checkpoints or "shipped (assets/checkpoints)") + "; plants: "
                              "mjxplan/plant.py (randomized: each plan its own sample)."))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="physics,verify,reference")
    p.add_argument("--batches", type=cli.integer("--batches", True), nargs="+", default=[64])
    p.add_argument("--steps", type=cli.integer("--steps", True), default=500)
    p.add_argument("--verify-sizes", type=int, nargs="+", default=[1, 64])
    p.add_argument("--verify-plants", default="ideal",
                   help="verify section: the plant kinds timed (default %(default)s; "
                        f"of {', '.join(PLANTS)})")
    p.add_argument("--mpc-unroll", type=cli.integer("--mpc-unroll", True), default=1,
                   help="verify section: knots per loop iteration of the MPC's Riccati sweeps "
                        "(mpc.MPCConfig.unroll; default %(default)s)")
    p.add_argument("--verify-cores", default="0",
                   help="verify section: comma-separated settings of where the call runs, 0 "
                        "the default device, N split across N of the host's CPU cores "
                        "(PlannerConfig.verify_cores; default %(default)s)")
    p.add_argument("--seeds", type=cli.integer("--seeds", True), default=400)
    p.add_argument("--plants", default=",".join(PLANTS),
                   help="plants of the reference section (default %(default)s)")
    p.add_argument("--gaits", default="jump,trot", help="gaits of the reference section")
    p.add_argument("--ratios", type=float, nargs="+", default=list(RATIOS),
                   help="stone size ratios of the reference section")
    p.add_argument("--plans", nargs="+", default=[
        "docs/search/cpu_seeds0-49_jump_0.5_dyn_adjust_0.2_0.4.csv",
        "docs/search/cpu_seeds0-49_trot_0.5_dyn_adjust_0.2_0.4.csv"],
        help="adjustment section: search result CSVs whose found plans are verified, or "
             "'straight': the straight-ahead plans of --seeds, --gaits and --ratios")
    p.add_argument("--checkpoints", help="adjustment section: directory with GAIT/predictor "
                                         "checkpoints (default: the shipped ones)")
    p.add_argument("--adjust-plant", default="nominal",
                   help="adjustment section: the plant the plans are verified on (default "
                        "%(default)s)")
    args = p.parse_args(argv)
    cli.use_host_cores()                        # before JAX's backends start

    def gaits_of(text):
        gaits = [g for g in text.split(",") if g]
        if not gaits or any(g not in gait_lib.GAITS for g in gaits):
            p.error(f"--gaits takes {', '.join(gait_lib.GAITS)}; got {text!r}")
        return gaits

    def ratios_of(values):
        try:
            return [terrain_lib.check_ratio(r) for r in values]
        except terrain_lib.TerrainError as e:
            p.error(str(e))

    def plants_of(text, option):
        plants = [k for k in text.split(",") if k]
        if not plants or any(k not in PLANTS for k in plants):
            p.error(f"{option} takes {', '.join(PLANTS)}; got {text!r}")
        return plants

    # every option checked before any section runs, so a bad value costs no benchmark time
    verify_plants = plants_of(args.verify_plants, "--verify-plants")
    reference_plants = plants_of(args.plants, "--plants")
    gaits, ratios = gaits_of(args.gaits), ratios_of(args.ratios)
    try:
        verify_cores = [int(c) for c in args.verify_cores.split(",") if c]
    except ValueError:
        p.error(f"--verify-cores takes comma-separated integers; got {args.verify_cores!r}")
    if not verify_cores or min(verify_cores) < 0:
        p.error(f"--verify-cores takes 0 or more cores; got {args.verify_cores!r}")
    try:
        for c in verify_cores:
            verify_lib.host_devices(c)
    except ValueError as e:
        p.error(str(e))
    if args.adjust_plant not in PLANTS:
        p.error(f"--adjust-plant takes {', '.join(PLANTS)}; got {args.adjust_plant!r}")
    sections = args.sections.split(",")
    if "physics" in sections:
        physics(args.batches, args.steps)
    if "verify" in sections:
        verify_cost("jump", args.verify_sizes, verify_plants, args.mpc_unroll, verify_cores)
    if "reference" in sections:
        reference(args.seeds, reference_plants, gaits, ratios)
    if "pieces" in sections:
        pieces(args.batches[0], args.steps)
    if "adjustment" in sections:
        if args.plans == ["straight"]:
            sets = _straight_plan_sets(gaits, ratios, args.seeds)
        else:
            sets = _search_plan_sets(args.plans)
        adjustment(sets, args.checkpoints, args.adjust_plant)


if __name__ == "__main__":
    main()
