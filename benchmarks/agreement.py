"""MuJoCo C vs MJX agreement: the same plans, controller and plant in ``rollout.rollout`` /
``verify`` (MJX, float32) and in ``mujoco_c.rollout_mujoco`` / ``verify_mujoco`` (C, float64).

    python -m benchmarks.agreement                                  # 20 + 20 plans per gait
    python -m benchmarks.agreement --gaits trot --plans 5 --settings flat
    python -m benchmarks.agreement --state /tmp/agreement.json      # resumable

Settings (one row per setting and gait, appended to BENCHMARKS.md):
- flat: ``--plans`` random ``--transitions``-transition flat-ground plans (``rollout.random_plans``,
  key ``--seed``), rolled out in both.
- stones: ``--plans`` stone plans that MJX verifies on the plant, each on its own terrain
  (ratio ``--ratio``), verified in both (start hold, rollout, plan success test). Candidates,
  in order, one per terrain seed: the straight reference plans (``terrain.straight_plan``) of
  the seeds ``--seeds``, then the found plans of the search results ``--stone-plans`` (the
  planner's output, ``python -m mjxplan.search`` records) at that ratio, then (while too few
  pass) plans the planner finds on ``--search-seeds``; MJX screens them in batches until
  ``--plans`` pass.

A plan agrees when C and MJX give every transition the same success flag (and, on stones, the
same plan verdict). Contact-error differences are over the feet of transitions both succeed in.
With ``--state`` every finished plan (and the screening's progress) is kept in a JSON file and
a rerun goes on from there; a setting run with other arguments starts again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjxplan import controller as ctrl
from mjxplan import mujoco_c
from mjxplan import plant as plant_lib
from mjxplan import records
from mjxplan import robot as robot_lib
from mjxplan import rollout
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.search import pad_plan

GAITS = ("jump", "trot")
SETTINGS = ("flat", "stones")
PLANTS = ("ideal", "nominal")
STONE_PLANS = ("docs/search/cpu_seeds0-49_jump_0.7_dyn_adjust_0.2_0.4.csv",)
#: The longest stone plan screened (stone plans are padded to it; the planner's limit).
MAX_TRANSITIONS = 8
#: Contact errors of C and MJX count as agreeing within this (m; issue 19).
TOLERANCE = 0.005


class State:
    """Finished work, kept in a JSON file (``--state``) or in memory. Each setting and gait
    is a section with the arguments it depends on (``section``): a section written with other
    arguments is started again; the planner's searches are kept apart, by gait, ratio and
    budget, whatever the section."""

    def __init__(self, path: str | None):
        self.path = Path(path) if path else None
        self.data = {}
        if self.path and self.path.exists():
            try:
                self.data = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise SystemExit(f"benchmarks.agreement: error: cannot read --state "
                                 f"{self.path}: {e}") from None
            if not isinstance(self.data, dict):
                raise SystemExit(f"benchmarks.agreement: error: --state {self.path} is not a "
                                 "state file of this benchmark")

    def section(self, name: str, fingerprint: dict) -> None:
        """Keeps section ``name``'s entries if they were made with ``fingerprint``."""
        key = f"{name}/fingerprint"
        if self.data.get(key) != fingerprint:
            stale = [k for k in self.data if k.startswith(name + "/")]
            if stale:
                print(f"--state: {name} was run with other arguments; starting it again",
                      flush=True)
            for k in stale:
                del self.data[k]
            self.put(key, fingerprint)

    def get(self, key: str):
        return self.data.get(key)

    def put(self, key: str, value) -> None:
        self.data[key] = value
        if self.path:
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps(self.data))
            tmp.replace(self.path)


def _outcome(tr, plan_success=None) -> dict:
    """The comparable part of one plan's records (lists, JSON-ready)."""
    success = np.asarray(tr.success, bool)
    return {"success": success.tolist(),
            "plan_success": bool(success.all() if plan_success is None else plan_success),
            "contact_error": np.asarray(tr.contact_error, np.float64).tolist()}


def _plant(robot, name: str):
    return plant_lib.ideal(robot) if name == "ideal" else plant_lib.nominal(robot)


def flat(gait: str, args, state: State) -> list[dict]:
    """MJX and C outcomes of the random flat-ground plans of ``gait``: [{"mjx", "c"}]."""
    go2 = robot_lib.load()
    cfg = rollout.default_rollout_config(gait)
    params = ctrl.default_params(go2)
    plant = _plant(go2, args.plant)
    feet = rollout.start_feet(go2, params)
    plans = np.asarray(rollout.random_plans(jax.random.key(args.seed), feet, args.plans,
                                            args.transitions))
    keys = jax.random.split(jax.random.key(args.seed + 1), args.plans)
    name = f"flat/{gait}"
    state.section(name, {"plant": args.plant, "plans": args.plans,
                         "transitions": args.transitions, "seed": args.seed})
    mjx_out = state.get(f"{name}/mjx")
    if mjx_out is None:
        t0 = time.perf_counter()
        run = jax.jit(jax.vmap(lambda p, k: rollout.rollout(go2, cfg, params, p, plant=plant,
                                                            key=k)))
        tr = jax.tree.map(np.asarray, run(jnp.asarray(plans), keys))
        mjx_out = [_outcome(jax.tree.map(lambda x: x[i], tr)) for i in range(args.plans)]
        state.put(f"{name}/mjx", mjx_out)
        print(f"{name}: MJX {args.plans} plans in {time.perf_counter() - t0:.0f} s", flush=True)
    driver = mujoco_c.Driver(go2, cfg)
    model = mujoco_c.plant_model(go2, plant)
    out = []
    for i in range(args.plans):
        c = state.get(f"{name}/c/{i}")
        if c is None:
            t0 = time.perf_counter()
            tr = mujoco_c.rollout_mujoco(go2, cfg, params, plans[i], plant=plant, key=keys[i],
                                         model=model, driver=driver)
            c = _outcome(tr) | {"seconds": time.perf_counter() - t0}
            state.put(f"{name}/c/{i}", c)
            print(f"{name} plan {i}: MJX {mjx_out[i]['success']} C {c['success']} "
                  f"({c['seconds']:.0f} s)", flush=True)
        out.append({"mjx": mjx_out[i], "c": c})
    return out


def _candidates(gait: str, args) -> list[dict]:
    """Candidate stone plans of ``gait``, one per terrain seed: {"seed", "source", "plan"}."""
    found, seen = [], set()
    for seed in args.seeds:
        plan = terrain_lib.straight_plan(terrain_lib.from_seed(seed, args.ratio))
        if plan is not None:
            found.append({"seed": seed, "source": "straight", "plan": plan.tolist()})
            seen.add(seed)
    for path in args.stone_plans:
        try:
            rows = records.records(path)
        except (OSError, ValueError) as e:
            raise SystemExit(f"benchmarks.agreement: error: --stone-plans {path}: {e}") from None
        for r in rows:
            if (r.success and r.plan and r.gait == gait and r.env_seed is not None
                    and abs(r.size_ratio - args.ratio) < 1e-6 and r.env_seed not in seen):
                found.append({"seed": r.env_seed, "source": "search", "plan": r.plan})
                seen.add(r.env_seed)
    return found


def _key(seed: int) -> jax.Array:
    """The sensing-noise key of the stone plan on terrain ``seed`` (MJX and C alike)."""
    return jax.random.fold_in(jax.random.key(0), seed)


def _planner_candidates(gait: str, args, state: State, skip: set[int]):
    """Yields lists of planner candidates {"seed", "source": "planner", "plan"}: the planner
    (``mjxplan.search.Planner``, kinematic pruning, no adjustment: verification on the ideal
    plant) run on the ``--search-seeds`` not in ``skip``, ``--batch`` seeds at a time; each
    search's outcome is kept in ``state``."""
    from mjxplan import search
    planner = None
    todo = [s for s in args.search_seeds if s not in skip]
    for k in range(0, len(todo), args.batch):
        found = []
        for seed in todo[k:k + args.batch]:
            key = f"planner/{gait}/{args.ratio:g}/{args.max_rollouts}/{seed}"
            if state.get(key) is None:
                if planner is None:
                    planner = search.Planner(search.PlannerConfig(
                        gait=gait, adjust=False, max_transitions=MAX_TRANSITIONS))
                r = planner.search(terrain_lib.from_seed(seed, args.ratio), search.SearchConfig(
                    method="kin", max_rollouts=args.max_rollouts))
                state.put(key, {"plan": None if r.plan is None else np.asarray(r.plan).tolist()})
                print(f"stones/{gait}: planner seed {seed}: "
                      f"{'found' if r.success else 'none'} ({r.wall_seconds:.0f} s)", flush=True)
            plan = state.get(key)["plan"]
            if plan is not None:
                found.append({"seed": seed, "source": "planner", "plan": plan})
        yield found


def stones(gait: str, args, state: State) -> list[dict]:
    """MJX and C verifications of ``--plans`` stone plans that MJX accepts: [{"mjx", "c",
    "seed", "source"}]."""
    robot = robot_lib.load(num_stones=terrain_lib.TerrainConfig().num_stones)
    cfg = verify_lib.default_verify_config(gait)
    params = ctrl.default_params(robot)
    plant = _plant(robot, args.plant)
    name = f"stones/{gait}"
    state.section(name, {"plant": args.plant, "plans": args.plans, "ratio": args.ratio,
                         "seeds": args.seeds, "stone_plans": args.stone_plans,
                         "search_seeds": args.search_seeds, "max_rollouts": args.max_rollouts})
    screen_state = state.get(f"{name}/screen") or {"chosen": [], "counts": {}, "done": []}
    chosen, counts = screen_state["chosen"], screen_state["counts"]
    done = {(src, seed) for src, seed in screen_state["done"]}
    if state.get(f"{name}/mjx") is None:
        fn = verify_lib.make_verify_fn(robot, cfg, batched_terrain=True)
        t0 = time.perf_counter()

        def screen(queue):
            """MJX verification of ``queue`` in order, a batch at a time, each batch of one plan
            length (padded to MAX_TRANSITIONS, the padding not executed: ``num_transitions``)
            and of one size (filled up with repeats): one compilation. Progress is kept."""
            queue = [c for c in queue if len(c["plan"]) <= MAX_TRANSITIONS
                     and (c["source"], c["seed"]) not in done]
            while queue and len(chosen) < args.plans:
                n = len(queue[0]["plan"])
                batch = [c for c in queue if len(c["plan"]) == n][:args.batch]
                queue = [c for c in queue if c not in batch]
                full = batch + [batch[-1]] * (args.batch - len(batch))
                terrains = [terrain_lib.from_seed(c["seed"], args.ratio) for c in full]
                tb = jax.tree.map(lambda *x: jnp.stack(x), *terrains)
                feet = jnp.asarray(np.stack([
                    np.asarray(t.centers)[pad_plan(np.asarray(c["plan"]), MAX_TRANSITIONS)]
                    for t, c in zip(terrains, full)]), jnp.float32)
                keys = jnp.stack([_key(c["seed"]) for c in full])
                v = jax.tree.map(np.asarray, fn(params, tb, feet, np.int32(n), plant, keys))
                for i, c in enumerate(batch):
                    tried, ok = counts.get(c["source"], (0, 0))
                    counts[c["source"]] = (tried + 1, ok + bool(v.success[i]))
                    done.add((c["source"], c["seed"]))
                    if v.success[i] and len(chosen) < args.plans:
                        tr = jax.tree.map(lambda x: x[i, :n], v.transitions)
                        chosen.append(c | {"mjx": _outcome(tr, v.success[i])})
                state.put(f"{name}/screen", {"chosen": chosen, "counts": counts,
                                             "done": sorted(done)})
                print(f"{name}: MJX accepted {len(chosen)} ({counts}, "
                      f"{time.perf_counter() - t0:.0f} s)", flush=True)

        cands = _candidates(gait, args)
        screen(cands)
        if len(chosen) < args.plans:
            for found in _planner_candidates(gait, args, state, {c["seed"] for c in cands}):
                screen(found)
                if len(chosen) >= args.plans:
                    break
        state.put(f"{name}/mjx", chosen)
    chosen = state.get(f"{name}/mjx")
    driver = mujoco_c.Driver(robot, cfg.rollout)
    out = []
    for i, c in enumerate(chosen):
        res = state.get(f"{name}/c/{i}")
        if res is None:
            t = terrain_lib.from_seed(c["seed"], args.ratio)
            plan = np.asarray(t.centers)[np.asarray(c["plan"])]
            t0 = time.perf_counter()
            v = mujoco_c.verify_mujoco(robot, cfg, params, t, plan, plant=plant,
                                       key=_key(c["seed"]), driver=driver)
            res = _outcome(v.transitions, bool(v.success)) | {
                "seconds": time.perf_counter() - t0}
            state.put(f"{name}/c/{i}", res)
            print(f"{name} seed {c['seed']} ({c['source']}): MJX {c['mjx']['plan_success']} "
                  f"C {res['plan_success']} ({res['seconds']:.0f} s)", flush=True)
        out.append({"mjx": c["mjx"], "c": res, "seed": c["seed"], "source": c["source"]})
    return out


def row(setting: str, gait: str, plant: str, results: list[dict]) -> list:
    """One table row from ``flat`` / ``stones`` results."""
    n = len(results)
    agree = 0
    diffs, within, t_mjx, t_c, ok_mjx, ok_c, seconds = [], 0, [], [], 0, 0, []
    for r in results:
        m, c = r["mjx"], r["c"]
        sm, sc = np.asarray(m["success"]), np.asarray(c["success"])
        agree += bool(np.array_equal(sm, sc) and m["plan_success"] == c["plan_success"])
        both = sm & sc
        d = np.abs(np.asarray(m["contact_error"]) - np.asarray(c["contact_error"]))[both]
        diffs.append(d.ravel())
        within += bool(d.size == 0 or d.max() <= TOLERANCE)
        t_mjx.append(sm.mean())
        t_c.append(sc.mean())
        ok_mjx += m["plan_success"]
        ok_c += c["plan_success"]
        seconds.append(c["seconds"])
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    cm = lambda x: f"{100 * x:.3f}" if d.size else "-"  # noqa: E731
    return [setting, gait, plant, n, f"{agree} / {n}", f"{ok_mjx} / {n}", f"{ok_c} / {n}",
            f"{100 * np.mean(t_mjx):.1f}" if n else "-", f"{100 * np.mean(t_c):.1f}" if n else "-",
            cm(d.mean() if d.size else 0), cm(d.max() if d.size else 0), f"{within} / {n}",
            f"{np.mean(seconds):.0f}" if n else "-"]


def _seeds(text: str) -> list[int]:
    """"A-B" (inclusive) or "a,b,c" -> seeds."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            if lo > hi or lo < 0:
                raise ValueError
            return list(range(lo, hi + 1))
        seeds = [int(x) for x in text.split(",") if x]
        if not seeds or min(seeds) < 0:
            raise ValueError
        return seeds
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A-B or a,b,c (non-negative), got {text!r}") \
            from None


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _ratio(text: str) -> float:
    try:
        return terrain_lib.check_ratio(text)
    except terrain_lib.TerrainError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _choices(allowed):
    def parse(text: str) -> list[str]:
        items = [x for x in text.split(",") if x]
        if not items or any(x not in allowed for x in items):
            raise argparse.ArgumentTypeError(f"expected a comma list of {', '.join(allowed)}, "
                                             f"got {text!r}")
        return items
    return parse


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gaits", type=_choices(GAITS), default=list(GAITS),
                   help="comma list (default jump,trot)")
    p.add_argument("--settings", type=_choices(SETTINGS), default=list(SETTINGS),
                   help="comma list of flat, stones (default both)")
    p.add_argument("--plant", choices=PLANTS, default="nominal")
    p.add_argument("--plans", type=_positive, default=20, help="plans per gait and setting")
    p.add_argument("--transitions", type=_positive, default=10,
                   help="transitions of the flat plans")
    p.add_argument("--seed", type=int, default=0, help="key of the flat plans")
    p.add_argument("--seeds", type=_seeds, default=_seeds("0-2999"),
                   help="terrain seeds of the straight reference plans, A-B or a,b,c "
                        "(default 0-2999: about 7 %% of the terrains have one)")
    p.add_argument("--stone-plans", nargs="*", default=list(STONE_PLANS),
                   help="search record CSVs whose found plans are stone candidates")
    p.add_argument("--ratio", type=_ratio, default=0.7,
                   help="stone size ratio of the stone plans")
    p.add_argument("--search-seeds", type=_seeds, default=[],
                   help="when the candidates above give too few plans: run the planner on "
                        "these terrain seeds (A-B or a,b,c) for more")
    p.add_argument("--max-rollouts", type=_positive, default=64,
                   help="the planner's verification budget per search")
    p.add_argument("--batch", type=_positive, default=16, help="MJX screening batch")
    p.add_argument("--state", help="JSON file of finished work (resume)")
    args = p.parse_args(argv)
    for path in args.stone_plans:
        if "stones" in args.settings and not Path(path).is_file():
            p.error(f"--stone-plans: no file {path}")
    if args.state and (Path(args.state).is_dir() or not Path(args.state).parent.is_dir()):
        p.error(f"--state {args.state}: not a file in an existing directory")
    state = State(args.state)
    commits = sorted(set(state.get("commits") or []) | {common.commit()})
    state.put("commits", commits)
    rows, notes = [], []
    for setting in args.settings:
        for gait in args.gaits:
            results = (flat if setting == "flat" else stones)(gait, args, state)
            rows.append(row(setting, gait, args.plant, results))
            if setting == "stones":
                counts = (state.get(f"stones/{gait}/screen") or {}).get("counts", {})
                notes.append(f"{gait}: " + ", ".join(
                    f"{sum(r['source'] == s for r in results)} {s} (MJX accepted {ok} of {n} "
                    f"screened)" for s, (n, ok) in counts.items()))
            print(rows[-1], flush=True)
    text = (f"Plant {args.plant} (mjxplan/plant.py). Flat: random {args.transitions}-transition "
            f"plans (rollout.random_plans, key {args.seed}). Stones: ratio {args.ratio:g}, "
            "plans MJX verifies, each on its own terrain, one per terrain seed; candidates "
            f"in order: straight reference plans (seeds {args.seeds[0]}-{args.seeds[-1]}), "
            f"found plans of {', '.join(args.stone_plans) or '(none)'} (search records: the "
            "planner's output, verified there on the ideal plant), then, while too few, the "
            "planner (kin, no adjustment, ideal plant) on seeds "
            + (f"{args.search_seeds[0]}-{args.search_seeds[-1]}" if args.search_seeds
               else "(none)") + "; MJX re-verifies every candidate on this plant, without "
            "adjustment"
            + ("; " + "; ".join(notes) if notes else "") + ". Agree: every transition the same "
            "success in C as in MJX (on stones also the same plan verdict). Success: plans "
            "with every transition successful (stones: verify's verdict); transitions %. "
            f"|d err|: contact-error difference C - MJX per foot over transitions both "
            f"succeed in; within {100 * TOLERANCE:g} cm: plans whose largest is. C s: wall "
            "seconds per plan of the C run (Python loop, the MJX side batched)."
            + (f" Resumed across commits {', '.join(commits)}." if len(commits) > 1 else ""))
    print(common.append(f"MuJoCo C vs MJX agreement ({args.plant} plant)",
                        ["setting", "gait", "plant", "plans", "agree", "MJX success",
                         "C success", "MJX transitions %", "C transitions %",
                         "|d err| mean cm", "max cm", f"within {100 * TOLERANCE:g} cm",
                         "C s / plan"], rows, notes=text))


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        sys.exit(130)
