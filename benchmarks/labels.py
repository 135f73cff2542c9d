"""How noisy the classifier's labels are on randomized plants, and what more data buys.

Sections (each appends a table to BENCHMARKS.md):

- agreement: the same first transition from standing (one random collection plan, the
  collection's plan ranges for the gait on randomized plants) run on ``--plants`` randomized
  plants, for ``--plans`` plans per gait: the share of plans on which every plant agrees, and
  the ROC AUC of a score that knows the transition but not the plant, each run scored by the
  success rate of the same transition on the other plants (leave one out). That AUC estimates
  what a classifier that does not see the plant can reach on such transitions (from below: the
  rate is estimated from ``--plants`` - 1 runs).
  A second row per gait varies the sensing noise alone: each plan runs ``--plants`` times on
  one randomized plant of its own, each run its own noise key; what the plant explains of the
  disagreement is the gap between the rows.
- curve: ROC AUC and accuracy of the classifier (``train.fit``, the shipped training settings)
  on one fixed held-out set, trained on 1/8, 1/4, 1/2 and all of the rest of ``--data``.
- plant: the classifier on ``--data`` (the shipped settings, its default held-out split)
  trained without and with the plant it ran on as 10 more inputs (``plant_features``; the
  plants are rebuilt from the manifest's seed, ``collect.round_plants``): how much of the
  label noise a classifier that knew the robot would remove.

    python -m benchmarks.labels --sections agreement --gaits trot,jump --plans 32 --plants 32
    python -m benchmarks.labels --sections curve --data /tmp/rdata/trot
    python -m benchmarks.labels --sections plant --data /tmp/rdata/trot
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjxplan import collect
from mjxplan import dataset as dataset_lib
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import train


def agreement(gaits: list[str], n_plans: int, n_plants: int) -> None:
    robot = robot_lib.load()
    rows = []
    for gait in gaits:
        cfg = collect.CollectConfig(gait=gait, num_envs=n_plans, plan_length=1, seed=11)
        inputs_of, one_env = collect.make_round_fn(robot, cfg)
        plans = inputs_of(jax.random.key(3))[0]                            # [P, 1, 4, 3]
        plants = plant_lib.batch("randomized", robot, jax.random.key(99), n_plans * n_plants)
        one_each = plant_lib.batch("randomized", robot, jax.random.key(99), n_plans)
        keys = jax.random.split(jax.random.key(5), n_plans * n_plants)
        run = jax.jit(jax.vmap(one_env))
        for varied, ps in (("plant and noise", plants),
                           ("noise only", jax.tree.map(
                               lambda x: jnp.repeat(x, n_plants, axis=0), one_each))):
            out = run(jnp.repeat(plans, n_plants, axis=0), ps, keys)
            ok = np.asarray(out["label"]).reshape(n_plans, n_plants).astype(float)  # [P, K]
            others = (ok.sum(1, keepdims=True) - ok) / (n_plants - 1)
            rate = ok.mean(1)
            rows.append([gait, varied, n_plans, n_plants, f"{100 * ok.mean():.1f}",
                         f"{100 * np.mean((rate == 0) | (rate == 1)):.0f}",
                         f"{100 * np.mean((rate > 0) & (rate < 1)):.0f}",
                         f"{train.roc_auc(ok.ravel().astype(bool), others.ravel()):.3f}"])
            print(rows[-1], flush=True)
    print(common.append("Label agreement across randomized plants (same transition)",
                        ["gait", "varied", "plans", "runs each", "successful %",
                         "plans all runs agree on %", "plans split %",
                         "ROC AUC, score = other runs' success rate"], rows,
                        notes="First transition from standing of random collection plans "
                              "(collect.default_plans(gait, 'randomized')), flat ground; plant "
                              "and noise: each plan on randomized plants of its own (plant."
                              "PlantRanges, keys from seed 99), each run its own sensing noise; "
                              "noise only: each plan on one randomized plant of its own, each "
                              "run its own sensing noise."))


#: Names of ``plant_features``' columns.
PLANT_FEATURES = ("damping", "frictionloss", "mass_scale", "payload", "com_x", "com_y",
                  "friction", "torque_limit", "knee_speed", "delay_steps")


def plant_features(p: plant_lib.Plant) -> np.ndarray:
    """[N, 10] a batch of plants as numbers (per-joint fields averaged; ``PLANT_FEATURES``)."""
    cols = (p.damping.mean((1, 2)), p.frictionloss.mean((1, 2)), p.mass_scale.mean(1),
            p.payload, p.com_offset, p.friction, p.torque_limit.mean((1, 2)),
            p.knee_speed.mean((1, 2)), p.delay_steps.astype(jnp.float32))
    n = p.payload.shape[0]
    return np.concatenate([np.asarray(c, np.float32).reshape(n, -1) for c in cols], 1)


def plant_inputs(data: str) -> None:
    """How the classifier does on ``data`` without and with its plants as inputs."""
    arrays, manifest = dataset_lib.load(data)
    robot = robot_lib.load()
    cfg = collect.CollectConfig(gait=manifest["gait"], num_envs=manifest["num_envs"],
                                plan_length=manifest["plan_length"], seed=manifest["seed"],
                                plant=manifest.get("plant", "ideal"))
    feats = np.concatenate([
        np.repeat(plant_features(collect.round_plants(robot, cfg, collect.round_key(cfg.seed, r))),
                  cfg.plan_length, axis=0) for r in range(manifest["shards"])])
    n = len(arrays["label"])
    if len(feats) != n:
        raise ValueError(f"{data}: {n} rows but {len(feats)} from its manifest's rounds")
    n_val = train.default_val_transitions(n)
    tcfg = train.TrainConfig(epochs=15, threshold=0.57)
    rows = []
    for inputs, x in (("transition", arrays["features"]),
                      ("transition + plant", np.concatenate([arrays["features"], feats], 1))):
        model, _ = train.fit("classifier", x[:-n_val], arrays["label"][:-n_val], x[-n_val:],
                             arrays["label"][-n_val:], tcfg)
        met = train.classifier_metrics(model, x[-n_val:], arrays["label"][-n_val:], 0.57)
        rows.append([manifest["gait"], inputs, x.shape[1], f"{n - n_val:,}", f"{n_val:,}",
                     f"{met['roc_auc']:.3f}", f"{met['accuracy']:.3f}",
                     f"{met['recall_at_threshold']:.2f}"])
        print(rows[-1], flush=True)
    print(common.append("Classifier with the plant as an input (randomized plants)",
                        ["gait", "inputs", "input size", "training transitions",
                         "held-out transitions", "ROC AUC", "accuracy", "recall at 0.57"],
                        rows, notes=f"Dataset {data} ({cfg.plant} plants); plant inputs: "
                                    f"{', '.join(PLANT_FEATURES)} (benchmarks.labels."
                                    "plant_features, per-joint fields averaged); 15 epochs, the "
                                    "shipped settings otherwise."))


def curve(data: str, val: int = 2048) -> None:
    parts, manifests = train.load_union([data])
    tr, va = train.split_union(parts, val, [data])
    n = len(tr["label"])
    perm = np.random.default_rng(0).permutation(n)
    cfg = train.TrainConfig(epochs=15, threshold=0.57)
    rows = []
    for m in (n // 8, n // 4, n // 2, n):
        idx = perm[:m]
        model, _ = train.fit("classifier", tr["features"][idx], tr["label"][idx],
                             va["features"], va["label"], cfg)
        met = train.classifier_metrics(model, va["features"], va["label"], cfg.threshold)
        rows.append([manifests[0].get("gait"), f"{m:,}", f"{met['roc_auc']:.3f}",
                     f"{met['accuracy']:.3f}"])
        print(rows[-1], flush=True)
    print(common.append("Classifier against training-set size (randomized plants)",
                        ["gait", "training transitions", "ROC AUC", "accuracy"], rows,
                        notes=f"Dataset {data} ({manifests[0].get('plant')} plants, plans "
                              f"{manifests[0].get('plans')}); the same {len(va['label'])} "
                              "held-out transitions for every row; 15 epochs, the shipped "
                              "settings otherwise; subsets drawn at random (seed 0)."))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="agreement")
    p.add_argument("--gaits", default="trot,jump")
    p.add_argument("--plans", type=int, default=32)
    p.add_argument("--plants", type=int, default=32)
    p.add_argument("--data", help="dataset directory of the curve and plant sections")
    args = p.parse_args(argv)
    sections = args.sections.split(",")
    if "agreement" in sections:
        agreement(args.gaits.split(","), args.plans, args.plants)
    if "curve" in sections:
        if not args.data:
            p.error("the curve section needs --data")
        curve(args.data)
    if "plant" in sections:
        if not args.data:
            p.error("the plant section needs --data")
        plant_inputs(args.data)


if __name__ == "__main__":
    main()
