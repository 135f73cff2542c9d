"""Controller benchmark: accuracy, reliability, envelope and throughput on flat ground.

    python -m benchmarks.controller                       # everything, CPU-sized
    python -m benchmarks.controller --sections accuracy --plans 64 --plants ideal,nominal
    python -m benchmarks.controller --sections throughput --batch 8192 --plants randomized

Sections (each appends its table to BENCHMARKS.md):
- accuracy: per gait and plant (``--plants``: ideal, nominal, randomized: each plan its own
  sample), ``--plans`` random 10-transition plans (forward 0.10-0.20 m, lateral up to +-0.05 m,
  per-foot perturbation up to 3 cm, per-foot target height up to +-2 cm): transition and plan
  success, contact error (mean, median, p95), slip, peak torque / limit; and plans that keep
  the feet in place.
- envelope: success and contact error for constant steps, forward 0-0.35 m x lateral 0-0.15 m,
  per gait; a PNG (``--envelope-png``) and a table.
- pictures: a top-down picture of one random plan per gait (targets, achieved contacts, base
  path) under ``--pictures-dir``.
- throughput: controller-in-the-loop steps/s over physics-only steps/s (a joint PD holding the
  robot up), same plants, batch and run; transitions/s; compile time apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjxplan import controller as ctrl
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import rollout

GAITS = ("jump", "trot")
#: The gaits the accuracy and adjustment sections run (``--gaits``).
GAITS_SELECTED = list(GAITS)


def _batched_rollout(go2, cfg):
    """jit(vmap(rollout)) over plans, controller parameters, plants and noise keys."""
    return jax.jit(jax.vmap(lambda plan, params, plant, key: rollout.rollout(
        go2, cfg, params, plan, plant=plant, key=key)))


PLANTS = plant_lib.KINDS


def _plants(go2, name: str, n: int, seed: int):
    """``n`` plants of kind ``name`` (randomized: each its own sample) and noise keys."""
    k_plant, k_noise = jax.random.split(jax.random.key(1000 + seed))
    return plant_lib.batch(name, go2, k_plant, n), jax.random.split(k_noise, n)


def _tile(params, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), params)


def _summarize(tr) -> dict:
    success = np.asarray(tr.success)                                   # [B, T]
    err = np.asarray(tr.contact_error) * 100                           # cm [B, T, 4]
    slip = np.asarray(tr.slip) * 100
    ok = success[..., None].repeat(4, -1)
    e = err[ok] if ok.any() else err.ravel()
    return dict(transition_success=success.mean(), plan_success=success.all(-1).mean(),
                err_mean=e.mean(), err_median=np.median(e), err_p95=np.percentile(e, 95),
                slip_mean=slip[ok].mean() if ok.any() else np.nan,
                torque=np.asarray(tr.peak_torque_ratio).max(axis=(0, 1, 2)))


#: Controller overrides from the command line (``--replan-steps``, ``--mpc-iterations``).
OVERRIDES: dict = {}


def _config(gait: str) -> rollout.RolloutConfig:
    """The default rollout config of ``gait`` with the command line's overrides applied."""
    cfg = rollout.default_rollout_config(gait)
    c = cfg.controller
    if "replan_steps" in OVERRIDES:
        c = dataclasses.replace(c, replan_steps=OVERRIDES["replan_steps"])
    if "iterations" in OVERRIDES:
        c = dataclasses.replace(c, mpc=dataclasses.replace(c.mpc, iterations=OVERRIDES["iterations"]))
    return dataclasses.replace(cfg, controller=c)


def _config_note() -> str:
    parts = []
    for gait in GAITS:
        c = _config(gait).controller
        parts.append(f"{gait}: MPC re-plans every {c.replan_steps} steps, horizon {c.mpc.horizon} "
                     f"x {c.mpc.dt * 1000:.0f} ms, {c.mpc.iterations} {c.mpc.solver.upper()} "
                     "iterations")
    return "Controller: " + "; ".join(parts) + "."


def accuracy(go2, n_plans: int, n_transitions: int, seed: int, plants: list[str]) -> None:
    rows = []
    for gait in GAITS_SELECTED:
        cfg = _config(gait)
        run = _batched_rollout(go2, cfg)
        params = _tile(ctrl.default_params(go2), n_plans)
        feet = rollout.start_feet(go2, ctrl.default_params(go2))
        plans = rollout.random_plans(jax.random.key(seed), feet, n_plans, n_transitions)
        in_place = jnp.broadcast_to(feet, plans.shape)
        cases = [(kind, "random", plans) for kind in plants]
        cases += [(kind, "feet in place", in_place) for kind in plants if kind != "randomized"]
        for kind, name, p in cases:
            plant, keys = _plants(go2, kind, n_plans, seed)
            t0 = time.perf_counter()
            tr = jax.block_until_ready(run(p, params, plant, keys))
            wall = time.perf_counter() - t0
            s = _summarize(tr)
            rows.append([gait, kind, name, n_plans, f"{100 * s['transition_success']:.1f}",
                         f"{100 * s['plan_success']:.1f}", f"{s['err_mean']:.2f}",
                         f"{s['err_median']:.2f}", f"{s['err_p95']:.2f}", f"{s['slip_mean']:.2f}",
                         "/".join(f"{x:.2f}" for x in s["torque"]), f"{wall:.0f}"])
            print(rows[-1], flush=True)
    print(common.append(
        f"Controller accuracy and reliability ({n_transitions}-transition plans, flat ground)",
        ["gait", "plant", "plans", "n", "transition success %", "plan success %",
         "contact err mean cm",
         "median cm", "p95 cm", "slip cm", "peak torque/limit hip/thigh/calf",
         "wall s (incl. compile)"], rows,
        notes="Plants: mjxplan/plant.py (ideal: the controller's model, exact state; nominal: "
              "joint damping 2, friction loss 0.2 N m, speed envelope, 2 ms delay; randomized: "
              "PlantRanges, each plan its own sample). "
              "Random plans: forward 0.10-0.20 m, lateral +-0.05 m per transition, per-foot "
              "perturbation +-3 cm, target height +-2 cm. Contact error: horizontal distance "
              "target to foot 30 ms after scheduled touch-down, over successful transitions. "
              "Slip: foot motion from then until lift-off. " + _config_note()))


def envelope(go2, png: str | None, n_rep: int, seed: int) -> None:
    """The step envelope on the ideal plant."""
    forward = np.round(np.arange(0.0, 0.351, 0.05), 3)
    lateral = np.round(np.arange(0.0, 0.151, 0.05), 3)
    rows = []
    grids = {}
    for gait in GAITS:
        cfg = rollout.default_rollout_config(gait)
        run = _batched_rollout(go2, cfg)
        params = ctrl.default_params(go2)
        feet = rollout.start_feet(go2, params)
        n_tr = 4
        fx, ly = np.meshgrid(forward, lateral, indexing="ij")
        cells = np.stack([fx.ravel(), ly.ravel()], -1)                   # [C, 2]
        steps = np.repeat(cells, n_rep, axis=0)
        key = jax.random.key(seed)
        noise = rollout.random_plans(key, jnp.zeros((4, 3)), len(steps), n_tr, forward=(0, 0),
                                     lateral=0.0, perturbation=0.01, height=0.0)
        k = np.arange(1, n_tr + 1)[None, :, None]
        base = np.concatenate([steps, np.zeros((len(steps), 1))], -1)[:, None, :] * k
        plans = feet + base[:, :, None, :] + noise
        tr = jax.block_until_ready(run(jnp.asarray(plans, jnp.float32),
                                       _tile(params, len(steps)),
                                       *_plants(go2, "ideal", len(steps), seed)))
        succ = np.asarray(tr.success).reshape(len(cells), n_rep, n_tr)
        err = np.asarray(tr.contact_error).reshape(len(cells), n_rep, n_tr, 4) * 100
        rate = succ.mean(axis=(1, 2)).reshape(fx.shape)
        e = np.where(succ[..., None], err, np.nan)
        mean_err = np.nanmean(e.reshape(len(cells), -1), axis=1).reshape(fx.shape)
        grids[gait] = (rate, mean_err)
        for i, f in enumerate(forward):
            for j, l in enumerate(lateral):
                rows.append([gait, f"{f:.2f}", f"{l:.2f}", f"{100 * rate[i, j]:.0f}",
                             "-" if np.isnan(mean_err[i, j]) else f"{mean_err[i, j]:.2f}"])
    print(common.append("Controller envelope (constant steps, flat ground)",
                        ["gait", "forward m", "lateral m", "transition success %",
                         "contact err cm"], rows,
                        notes=f"{n_rep} plans of 4 transitions per cell, +-1 cm per-foot noise."))
    if png:
        from mjxplan import viz
        viz.envelope_png(png, forward, lateral, grids)
        print(f"wrote {png}")


def throughput(go2, batch: int, gait: str, transitions: int, kind: str) -> None:
    cfg = _config(gait)
    params = ctrl.default_params(go2)
    feet = rollout.start_feet(go2, params)
    plans = rollout.random_plans(jax.random.key(0), feet, batch, transitions)
    run = _batched_rollout(go2, cfg)
    prm = _tile(params, batch)
    plants, keys = _plants(go2, kind, batch, 0)
    compile_s, run_s, _ = common.timed(lambda p: run(p, prm, plants, keys).success, plans,
                                       repeats=2)
    steps = (transitions + cfg.settle_cycles) * cfg.controller.period_steps

    def hold(plant):                     # the same plants under a joint PD, physics alone
        m = plant_lib.base_model(go2, plant)
        m = m if plant.exact else plant_lib.scene_model(go2, plant, m)
        d = rollout.init_data(go2, rollout.settle_qpos(go2), model=m)
        return rollout.pd_hold(go2, d, steps, model=m)[0].qpos

    closed = batch * steps / run_s
    p_compile, p_run, _ = common.timed(jax.jit(jax.vmap(hold)), plants, repeats=2)
    physics = batch * steps / p_run
    row = [gait, kind, batch, f"{closed:,.0f}", f"{physics:,.0f}", f"{closed / physics:.2f}",
           f"{batch * transitions / run_s:,.0f}", f"{compile_s:.0f}", f"{p_compile:.0f}"]
    print(common.append("Controller throughput (closed loop vs physics only)",
                        ["gait", "plant", "batch", "closed-loop steps/s", "physics-only steps/s",
                         "ratio",
                         "transitions/s", "compile s (closed)", "compile s (physics)"], [row],
                        notes=f"{transitions}-transition random plans + {cfg.settle_cycles} "
                              "settle cycle; MPC re-plans every "
                              f"{cfg.controller.replan_steps} steps with "
                              f"{cfg.controller.mpc.iterations} {cfg.controller.mpc.solver.upper()} iterations."))


def adjustment(go2, n_plans: int, n_transitions: int, seed: int, checkpoints: str | None,
               heights: list[float]) -> None:
    """Contact error with and without the learned target adjustment, same plans, one run;
    once per largest target height in ``heights`` (0.02: the accuracy table's plans; 0: level
    targets, which the ground under them meets, as on stones)."""
    from pathlib import Path

    from mjxplan import networks

    def flat_ground(xy):
        return jnp.zeros(xy.shape[:-1])

    rows = []
    for gait in GAITS_SELECTED:
        cfg = _config(gait)
        params = ctrl.default_params(go2)
        feet = rollout.start_feet(go2, params)
        path = (Path(checkpoints) / gait / "predictor" if checkpoints
                else networks.default_checkpoint(gait, "predictor"))
        model = networks.load(path, "predictor")
        for height, (name, fn) in itertools.product(
                heights, (("off", None), ("on", networks.adjustment_fn(model, flat_ground)))):
            plans = rollout.random_plans(jax.random.key(seed), feet, n_plans, n_transitions,
                                         height=height)
            run = jax.jit(jax.vmap(lambda p, prm: rollout.rollout(go2, cfg, prm, p,
                                                                  residual_fn=fn)))
            tr = jax.block_until_ready(run(plans, _tile(params, n_plans)))
            s = _summarize(tr)
            rows.append([gait, f"{100 * height:g}", name, n_plans,
                         f"{100 * s['transition_success']:.1f}",
                         f"{s['err_mean']:.2f}", f"{s['err_median']:.2f}", f"{s['err_p95']:.2f}"])
            print(rows[-1], flush=True)
    print(common.append(
        "Learned target adjustment on flat ground (same random plans, off vs on)",
        ["gait", "target heights +- cm", "adjustment", "plans", "transition success %",
         "contact err mean cm",
         "median cm", "p95 cm"], rows,
        notes=f"Plans as in the accuracy table ({n_transitions} transitions, seed {seed}); "
              "predictor checkpoints: " + (checkpoints or "shipped (assets/checkpoints)") +
              ". " + _config_note()))


def pictures(go2, seed: int, out_dir: str) -> None:
    """Top-down pictures of one random 10-transition plan per gait (docs/controller_GAIT.png)."""
    from mjxplan import viz
    for gait in GAITS:
        cfg = rollout.default_rollout_config(gait)
        params = ctrl.default_params(go2)
        feet = rollout.start_feet(go2, params)
        plan = rollout.random_plans(jax.random.key(seed), feet, 1, 10)[0]
        tr = jax.jit(lambda p: rollout.rollout(go2, cfg, params, p))(plan)
        path = f"{out_dir}/controller_{gait}.png"
        viz.rollout_topdown_png(path, tr, title=f"{gait}, random plan (seed {seed})")
        print(f"wrote {path}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="accuracy,envelope,throughput,pictures")
    p.add_argument("--pictures-dir", default="docs")
    p.add_argument("--plans", type=int, default=256)
    p.add_argument("--transitions", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envelope-reps", type=int, default=4)
    p.add_argument("--envelope-png", default="docs/controller_envelope.png")
    p.add_argument("--batch", type=int, nargs="+", default=[512])
    p.add_argument("--throughput-gaits", default="jump,trot")
    p.add_argument("--throughput-transitions", type=int, default=10,
                   help="transitions per plan in the throughput section (plus one settle cycle)")
    p.add_argument("--replan-steps", type=int, help="override the gaits' MPC re-plan interval")
    p.add_argument("--adjust-heights", type=float, nargs="+", default=[0.02],
                   help="adjustment section: largest target heights of the plans (m)")
    p.add_argument("--checkpoints", help="adjustment section: directory with GAIT/predictor "
                                         "checkpoints (default: the shipped ones)")
    p.add_argument("--gaits", default="jump,trot", help="gaits of the accuracy and "
                                                           "adjustment sections")
    p.add_argument("--mpc-iterations", type=int, help="override the MPC iteration count")
    p.add_argument("--plants", default=",".join(PLANTS),
                   help="plants of the accuracy and throughput sections (default %(default)s)")
    args = p.parse_args(argv)
    plants = [k for k in args.plants.split(",") if k]
    bad = [k for k in plants if k not in PLANTS]
    if bad or not plants:
        p.error(f"unknown plant {bad[0] if bad else '(none)'!r}; expected {', '.join(PLANTS)}")
    if args.replan_steps:
        OVERRIDES["replan_steps"] = args.replan_steps
    if args.mpc_iterations:
        OVERRIDES["iterations"] = args.mpc_iterations
    go2 = robot_lib.load()
    GAITS_SELECTED[:] = args.gaits.split(",")
    sections = args.sections.split(",")
    if "accuracy" in sections:
        accuracy(go2, args.plans, args.transitions, args.seed, plants)
    if "envelope" in sections:
        envelope(go2, args.envelope_png, args.envelope_reps, args.seed)
    if "pictures" in sections:
        pictures(go2, args.seed, args.pictures_dir)
    if "adjustment" in sections:
        adjustment(go2, args.plans, args.transitions, args.seed, args.checkpoints,
                   args.adjust_heights)
    if "throughput" in sections:
        for gait in args.throughput_gaits.split(","):
            for b in args.batch:
                for kind in plants:
                    throughput(go2, b, gait, args.throughput_transitions, kind)


if __name__ == "__main__":
    main()
