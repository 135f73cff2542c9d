"""Why robust verification rejects a search's candidates: searches seeds of one variant with
the library's ``Planner`` (as ``benchmarks.search`` does: same variant form, batching and
budgets) and appends, per seed, the rejection causes to BENCHMARKS.md.

    python -m benchmarks.rejections --seeds 21,41,63 \\
        --variant jump:0.5:dyn:adjust:0.2:0.4:paper:8q6 --max-rollouts 32

Per seed: success, iterations and rollouts (to compare with the search benchmark's CSV: the
diagnosis changes no search decision), candidates rejected, and over the (rejected candidate,
plant) pairs the first rule broken (``verify.failure_cause``, "ok" for the plants a rejected
candidate passed), the same on the first plant alone (the nominal one unless the variant's
plant is "randomized"), the first failing transition (-1: the settle period or the goal
check; also counted from the candidate's last transition), how many plants each rejected
candidate passed (the quorum is the variant's), and
how often each plant passed. Each finished seed's raw codes go to
``--out/VARIANT/seed_N.json``; a rerun with the same variant and budgets skips those seeds
and the table covers them too.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks import common
from benchmarks import search as search_bench
from mjxplan import cli
from mjxplan import search as search_lib
from mjxplan import terrain as terrain_lib
from mjxplan.verify import CAUSES


def seed_doc(text: str, budget: dict, seed: int, r: search_lib.SearchResult) -> dict:
    """The JSON of one search's rejections (codes index ``verify.CAUSES``)."""
    def rows(a):
        return [] if a is None else np.asarray(a).tolist()
    return {"variant": text, "budget": budget, "seed": seed, "success": bool(r.success),
            "iterations": int(r.iterations), "verification_rollouts": int(r.verification_rollouts),
            "candidates_rejected": int(r.candidates_rejected), "causes_names": list(CAUSES),
            "plant_causes": rows(r.rejected_plant_causes),
            "plant_transitions": rows(r.rejected_plant_transitions),
            "lengths": rows(r.rejected_lengths),
            "wall_seconds": float(r.wall_seconds), "commit": common.commit()}


def counts(items) -> str:
    """"a 3, b 1" from an iterable, most frequent first."""
    c = collections.Counter(items)
    return ", ".join(f"{k} {n}" for k, n in sorted(c.items(), key=lambda kv: (-kv[1], str(kv[0])))
                     ) or "-"


def row(label: str, docs: list[dict], k: int) -> list[str]:
    """The table's row over ``docs`` (one seed's, or all of them; ``k`` plants each)."""
    c = np.concatenate([np.asarray(d["plant_causes"], int).reshape(-1, k) for d in docs])
    w = np.concatenate([np.asarray(d["plant_transitions"], int).reshape(-1, k) for d in docs])
    n = np.concatenate([np.asarray(d.get("lengths", []), int) for d in docs])
    if len(n) == len(c):            # each failed pair's transition counted from the plan's end
        n_k = np.broadcast_to(n[:, None], c.shape)
        in_plan = (c != 0) & (w >= 0)
        from_end = counts("last" if e == 0 else f"last-{e}"
                          for e in (n_k - 1 - w)[in_plan].tolist())
        lengths = counts(n.tolist())
    else:
        from_end = lengths = "?"
    ok = sum(d["success"] for d in docs)
    return [label, f"{ok}/{len(docs)}" if len(docs) > 1 else ("yes" if ok else "no"),
            str(docs[0]["iterations"]) if len(docs) == 1 else "-",
            str(sum(d["verification_rollouts"] for d in docs)),
            str(sum(d["candidates_rejected"] for d in docs)), lengths,
            counts(CAUSES[x] for x in c.ravel().tolist()),
            counts(CAUSES[x] for x in c[:, 0].tolist()),
            counts(w[c != 0].tolist()), from_end, counts((c == 0).sum(-1).tolist()),
            " ".join(str(n) for n in (c == 0).sum(0).tolist()) if len(c) else "-"]


HEADER = ["seed", "success", "iterations", "rollouts", "candidates rejected",
          "rejected candidates' transitions (length: candidates)",
          "causes over (rejected candidate, plant) pairs", "first plant's causes",
          "first failing transition (failed pairs; -1 settle/goal)",
          "the same from the plan's end (last: the landing on the goal)",
          "plants passed per rejected candidate (passed: candidates)",
          "passes per plant over rejected candidates (plant 0 first)"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="21,41,63")
    p.add_argument("--variant", default="jump:0.5:dyn:adjust:0.2:0.4:paper:8q6")
    p.add_argument("--batch-envs", type=int, default=None)
    p.add_argument("--max-candidates", type=int, default=None)
    p.add_argument("--max-rollouts", type=cli.integer("--max-rollouts", True), default=None,
                   help="verification budget per search (default: none)")
    p.add_argument("--max-iterations", type=cli.integer("--max-iterations", True), default=None)
    p.add_argument("--max-idle-iterations", type=cli.integer("--max-idle-iterations", True),
                   default=None)
    p.add_argument("--out", default="runs/rejections")
    args = p.parse_args(argv)
    seeds = cli.parse_seeds(args.seeds, "--seeds")
    var = search_bench.parse_variant(args.variant, len(seeds), args.batch_envs,
                                     args.max_candidates, args.max_rollouts,
                                     args.max_iterations, args.max_idle_iterations)
    out = Path(args.out) / args.variant.replace(":", "_")
    out.mkdir(parents=True, exist_ok=True)
    pc, k = var.planner, var.planner.plants
    docs: dict[int, dict] = {}
    for s in seeds:
        path = out / f"seed_{s}.json"
        if path.exists():
            d = json.loads(path.read_text())
            if d.get("variant") == args.variant and d.get("budget") == var.budget:
                docs[s] = d
    todo = [s for s in seeds if s not in docs]
    t0 = time.perf_counter()
    planner = search_lib.Planner(var.planner)
    terrains = [terrain_lib.from_seed(s, var.setting.size_ratio) for s in todo]

    def done(i: int, r: search_lib.SearchResult) -> None:
        d = seed_doc(args.variant, var.budget, todo[i], r)
        (out / f"seed_{todo[i]}.json").write_text(json.dumps(d) + "\n")
        docs[todo[i]] = d
        print(row(str(todo[i]), [d], k), flush=True)

    if todo:
        planner.search_all(terrains, var.search, var.batching.batch_envs, done)
    replayed = collections.defaultdict(list)      # lengths added to a JSON after its run
    for s in seeds:
        if "lengths_from" in docs[s]:
            replayed[docs[s]["lengths_from"]].append(s)
    rows = [row(str(s), [docs[s]], k) for s in seeds]
    rows.append(row("all", [docs[s] for s in seeds], k))
    print(common.append(
        "Rejection causes (robust verification of a search's candidates)", HEADER, rows,
        notes=f"`python -m benchmarks.rejections {' '.join(argv if argv is not None else sys.argv[1:])}`; "
              f"{pc.plants} plants (the "
              f"{pc.plant} one first, then randomized samples), quorum {pc.quorum}"
              f"{', the first plant required' if pc.plant != 'randomized' else ''}. Causes: "
              "verify.failure_cause, the first rule broken at the first failing transition "
              "(collision, fall, nonfinite, contact_error: a foot beyond e_max of its target "
              "in 3-D, slip, off_top: not on its target stone's top face), else settle (a "
              "collision, fall or NaN in the settle cycles), goal_not_held; ok: a plant the "
              "rejected candidate passed. Transitions count from 0 (the first jump from the "
              "start stones). Search wall s (compile apart, summed over the seeds): "
              f"{sum(docs[s]['wall_seconds'] for s in seeds):.0f}; this process "
              f"{time.perf_counter() - t0:.0f} s incl. compile ({planner.compile_seconds:.0f} s)"
              f", searching {len(todo)} of the {len(seeds)} seeds (the others read from "
              f"{out}/seed_N.json)." + "".join(
                  f" Candidate lengths of seeds {', '.join(map(str, ss))}: {why}."
                  for why, ss in replayed.items())))


if __name__ == "__main__":
    main()
