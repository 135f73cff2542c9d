"""Evaluates a trained stepping-stone policy on the sweep's terrains (issue 24).

    python -m mjxplan.rl.evaluate --policy runs/ppo --seeds 0-99 --ratios 0.7,0.65,0.6,0.55,0.5 \\
        --out results/ppo.csv

For every ratio and seed: the experiments' terrain (``terrain.from_seed(seed, ratio)``, 9
stones removed), the nominal plant (``--plant``), the robot standing at rest on the start stones,
the policy's deterministic action (the mean) for up to ``--episode-length`` actions (default:
the training's); success is the environment's test, verification's (``mjxplan.rl.env``: the
goal held at three checks, no body contact, no fall, every foot contact on a stone top).
``--layout everywhere`` runs the curriculum's layout with no stone removed instead
(``env.terrain_config``; same seeds and ratios), to judge a policy on the stones of its
training stage; its rows' ``networks`` label ends in ``@everywhere`` so that they cannot pass
for the sweep's; ``--layout level`` likewise (``@level``; the flat field's stones, ratio x
0.18 m, level). The flat layout has no stone size (its stones tile the field) and is refused.
Environments run ``--batch-envs`` at a time, one compiled call per action (the last batch
padded).

Each episode appends a row in the records schema (``mjxplan/records.py``) so the sweep's figure
and table can draw the policy as one more method: method ``ppo``, adjust False, alpha = beta =
0, ``iterations``, ``verification_rollouts`` and ``verification_calls`` 0 (a policy does not
search), ``contact_error_cm`` and ``plan`` empty, ``plant_success`` 1 or 0, ``kinematics``
``none``, ``networks`` the policy's label (``--label``, default its directory's name),
``networks_hash`` the fingerprint of its newest checkpoint's files,
``wall_seconds`` the batch's simulation time divided by its episodes (compilation apart),
``gait`` the panel it is compared in (``--gait``, default trot: the paper compares its policy
with the trot; the policy picks its own gait). A rerun skips the rows already in ``--out``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import cli
from mjxplan import networks as networks_lib
from mjxplan import plant as plant_lib
from mjxplan import records
from mjxplan import terrain as terrain_lib
from mjxplan.rl import env as env_lib
from mjxplan.rl import policy as policy_lib
from mjxplan.rl.checkpoints import CheckpointError, checkpoint_dir

#: The records' method of the policy's rows.
METHOD = "ppo"
#: The records' kinematic envelope of the policy's rows (it has none).
KINEMATICS = "none"
#: Layouts an evaluation runs on (``--layout``): the sweep's, and the curriculum's with every
#: stone present.
LAYOUTS = ("experiments", "everywhere", "level")


@dataclasses.dataclass(frozen=True)
class Episode:
    """One evaluated episode.

    Attributes:
      env_seed: the terrain's seed.
      size_ratio: its stone size ratio.
      success: the environment's success test passed.
      failure: it ended in a failure (fall, body contact, foot off the stone tops).
      actions: actions taken until the episode ended (or the episode length).
      wall_seconds: the batch's simulation time divided by its episodes.
    """

    env_seed: int
    size_ratio: float
    success: bool
    failure: bool
    actions: int
    wall_seconds: float


def make_runner(env: env_lib.SteppingStones, policy, episode_length: int):
    """``run(terrains [B], plants [B], keys [B, 2], actions=episode_length) -> (success [B],
    failure [B], actions [B])`` (numpy): every episode to its first end or ``actions``, stopping
    when all have ended. One action per call of the environment's shared compiled step
    (``SteppingStones.batched_step``) and the jitted policy."""
    reset = jax.jit(jax.vmap(env.reset_to))
    step = env.batched_step()
    act = jax.jit(lambda obs: policy(obs, jax.random.PRNGKey(0))[0])

    def run(terrains, plants, keys, actions: int = episode_length):
        s = reset(terrains, plants, keys)
        b = keys.shape[0]
        finished, success, failure = (np.zeros(b, bool) for _ in range(3))
        length = np.full(b, actions, np.int32)
        for t in range(actions):
            s = step(s, act(s.obs))
            done, ok, bad = jax.device_get((s.done > 0, s.metrics["success"] > 0,
                                            s.metrics["failure"] > 0))
            ended = done & ~finished
            success |= ended & ok
            failure |= ended & bad
            length[ended] = t + 1
            finished |= ended
            if finished.all():
                break
        return success, failure, length

    return run


def evaluate(policy_dir: str | Path, seeds: list[int], ratios: list[float],
             out: str | Path | None = None, plant: str = "nominal", gait: str = "trot",
             label: str | None = None, episode_length: int | None = None,
             batch_envs: int | None = None, layout: str = "experiments",
             progress: Callable[[str], None] = print) -> list[Episode]:
    """Runs the policy of ``policy_dir`` on seeds x ratios of ``layout`` (``LAYOUTS``);
    appends a records row per episode to ``out`` (skipping those it holds). Returns the
    episodes run now."""
    if layout not in LAYOUTS:
        raise env_lib.EnvError(f"layout must be one of {', '.join(LAYOUTS)} (the flat layout "
                               f"has no stone size), got {layout!r}")
    policy, meta = policy_lib.load_policy(policy_dir, deterministic=True)
    plant_lib.check_kind(plant)
    label = label or Path(policy_dir).resolve().name + (
        "" if layout == "experiments" else f"@{layout}")
    # Verification's foot rule whatever the training's (off_top_margin 0: no rim allowance).
    env_config = dataclasses.replace(env_lib.EnvConfig(**meta["env"]), plant=plant,
                                     layout=layout, off_top_margin=0.0)
    env = env_lib.SteppingStones(env_config)
    length = episode_length or int(meta["ppo"]["episode_length"])
    # The policy's fingerprint: its newest checkpoint's files (another after more training).
    policy_hash = networks_lib.digest(networks_lib.checkpoint_files(
        checkpoint_dir(policy_dir) / str(meta["env_steps"]), "policy"))
    setting = records.Setting(gait, 0.0, METHOD, False, plant=plant, plants=1, plant_quorum=1,
                              kinematics=KINEMATICS, networks=label, networks_hash=policy_hash)
    done = records.done_keys(out) if out is not None else set()
    todo = [(r, s) for r in ratios for s in seeds
            if dataclasses.replace(setting, size_ratio=r).key(s) not in done]
    if not todo:
        progress(f"{out}: every episode is there already; nothing to do")
        return []
    backend = jax.default_backend()
    b = batch_envs or min(len(todo), 16 if backend == "cpu" else 1024)
    run = make_runner(env, policy, length)
    plants_of = jax.jit(jax.vmap(env.plant))
    batches = [todo[i:i + b] for i in range(0, len(todo), b)]

    def inputs(batch):
        padded = batch + [batch[-1]] * (b - len(batch))
        terrains = [terrain_lib.from_seed(s, r, env.terrain_config) for r, s in padded]
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *terrains)
        keys = jnp.stack([jax.random.PRNGKey(s) for _, s in padded])
        # Randomized: each seed its own plant (the same at every ratio); else one, repeated.
        plants = plants_of(jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys))
        return stacked, plants, keys

    t0 = time.perf_counter()
    run(*inputs(batches[0]), actions=1)                # compiles its functions
    progress(f"compiled in {time.perf_counter() - t0:.0f} s; {len(todo)} episodes, "
             f"{b} at a time, {plant} plant, up to {length} actions each")
    episodes: list[Episode] = []
    for batch in batches:
        args = inputs(batch)
        t0 = time.perf_counter()
        success, failure, actions = run(*args)
        wall = (time.perf_counter() - t0) / len(batch)
        for i, (r, s) in enumerate(batch):
            ep = Episode(s, r, bool(success[i]), bool(failure[i]), int(actions[i]), wall)
            episodes.append(ep)
            if out is not None:
                records.append(out, records.SearchRecord(
                    env_seed=s, gait=gait, size_ratio=float(r), method=METHOD, adjust=False,
                    alpha=0.0, beta=0.0, success=ep.success, iterations=0,
                    verification_rollouts=0, verification_calls=0, wall_seconds=wall,
                    contact_error_cm=math.nan, plan=None, device=records.device_kind(),
                    commit=records.commit(), plant=plant, plants=1, plant_quorum=1,
                    kinematics=KINEMATICS, plant_success=float(ep.success), networks=label,
                    networks_hash=policy_hash))
        n_ok = int(np.sum(success[:len(batch)]))
        progress(f"ratio {batch[0][0]:g}..{batch[-1][0]:g}: {n_ok}/{len(batch)} succeeded "
                 f"({wall:.2f} s per episode)")
    return episodes


def summary(episodes: list[Episode], layout: str = "experiments") -> str:
    """A markdown table: success per ratio (stone sides those of ``layout``)."""
    lines = ["| ratio | stone side cm | episodes | success % | failures % |",
             "|---|---|---|---|---|"]
    for r in sorted({e.size_ratio for e in episodes}, reverse=True):
        eps = [e for e in episodes if e.size_ratio == r]
        side = 100 * r * env_lib.terrain_config(env_lib.EnvConfig(layout=layout)).base_side
        lines.append(f"| {r:g} | {side:.1f} | {len(eps)} | "
                     f"{100 * np.mean([e.success for e in eps]):.0f} | "
                     f"{100 * np.mean([e.failure for e in eps]):.0f} |")
    return "\n".join(lines)


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m mjxplan.rl.evaluate", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, metavar="DIR",
                   help="a run directory of python -m mjxplan.rl.train (its newest checkpoint)")
    p.add_argument("--seeds", default="0-99", help="terrain seeds: 7, 0-99 or 1,4,9 "
                                                   "(default %(default)s)")
    p.add_argument("--ratios", default="0.70,0.65,0.60,0.55,0.50",
                   help="stone size ratios, comma-separated (default %(default)s)")
    p.add_argument("--out", required=True, metavar="CSV", help="records CSV to append to")
    p.add_argument("--layout", choices=LAYOUTS, default="experiments",
                   help="the sweep's terrains (default) or the curriculum's with every stone "
                        "present (everywhere, level; rows labelled NAME@LAYOUT)")
    p.add_argument("--plant", choices=plant_lib.KINDS, default="nominal",
                   help="the simulated robot (default %(default)s)")
    p.add_argument("--gait", choices=("jump", "trot"), default="trot",
                   help="the records' gait: the sweep panel it is compared in (default "
                        "%(default)s)")
    p.add_argument("--label", default=None,
                   help="the records' networks field (default: the policy directory's name)")
    p.add_argument("--episode-length", type=cli.integer("--episode-length", positive=True),
                   default=None, help="actions per episode (default: the training's)")
    p.add_argument("--batch-envs", type=cli.integer("--batch-envs", positive=True),
                   default=None, help="episodes per compiled call (default 16 on a CPU, up "
                                      "to 1024 on an accelerator)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    try:
        seeds = cli.parse_seeds(args.seeds, "--seeds")
        ratios = [terrain_lib.check_ratio(r) for r in cli.parse_floats(args.ratios, "--ratios")]
        records.read(args.out)                          # a CSV of another schema: one line
    except (ValueError, OSError) as e:
        p.error(str(e))
    cli.enable_compilation_cache()
    try:
        episodes = evaluate(args.policy, seeds, ratios, args.out, args.plant, args.gait,
                            args.label, args.episode_length, args.batch_envs, args.layout)
    except (CheckpointError, env_lib.EnvError, terrain_lib.TerrainError) as e:
        p.error(str(e))
    if episodes:
        print(summary(episodes, args.layout))
        print(f"{len(episodes)} rows appended to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
