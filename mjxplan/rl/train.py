"""PPO training of the stepping-stone policy, resumable across runs (issue 24).

    python -m mjxplan.rl.train --out runs/ppo --steps 20000000 --ratio 0.9 --layout everywhere
    python -m mjxplan.rl.train --out runs/ppo --steps 40000000 --ratio 0.7 --layout experiments

Why not brax's ``ppo.train``: in brax 0.14.2 (the newest release) it saves parameters but not
the optimizer state, restarts its step count and compilation on every call, and calls
``jax.device_put_replicated``, which jax 0.10 (our floor) removed: it stops with an
AttributeError before its first step (with that function put back it runs our environment:
``tests/test_rl.py``, slow). So this module runs brax's PPO pieces, which work with jax 0.10:
its networks (``ppo.networks``), loss (``ppo.losses.compute_ppo_loss``), rollouts
(``acting.generate_unroll``), normaliser (``acme.running_statistics``) and ``ppo.train``'s
update rule (Adam, gradient clipping, minibatch epochs), without ``pmap`` (one device),
compiled once per setting, in **chunks** of ``PPOConfig.steps_per_chunk`` training steps.
After every chunk it writes an Orbax checkpoint (``DIR/checkpoints/STEP``, the newest two
kept) of the parameters, optimizer state, normaliser and training PRNG key with its metadata;
a rerun of the same ``--out`` resumes from the newest, so an interrupted run (a GPU lent for
ten minutes) loses at most its last chunk. The environments' states are not saved: a resumed
run starts fresh episodes.

``--steps`` is the run directory's total budget of environment steps, all stages together: a
rerun continues up to it and stops at the first chunk boundary at or past it (nothing to do if
the newest checkpoint is there already). A **curriculum stage** is a rerun with a larger
``--steps`` and other environment settings (``--ratio``, ``--layout``, ``--plant``...): the
policy, optimizer and normaliser carry over (the observation size and network sizes must
match; ``--reset-normalizer [all|constant]`` re-estimates the normaliser, or its inputs that
were constant so far, in the new stage: ``begin_stage``);
``metrics.json`` lists the stages.

Outputs in ``DIR``: ``checkpoints/`` (Orbax), ``metrics.json`` (rewritten after every chunk:
environment steps, training wall time with compilation apart, machine, the learning curve per
chunk: mean episode return, success and failure rates, episodes ended, losses, and of the
ended episodes the rate of each failure cause, the mean progress toward the goal and each reward
term's mean per action: ``episode_means``; the stages), ``learning_curve.png`` (matplotlib,
optional; also drawn by a rerun with nothing to do). Progress: one line per chunk, with the
failure rate and its causes.

Shape legend: ``B`` environments (``num_envs``), ``U`` unroll length, ``O`` observation size.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from mjxplan import cli
from mjxplan import records
from mjxplan.rl import env as env_lib
from mjxplan.rl import wrappers
from mjxplan.rl.checkpoints import FORMAT, CheckpointError, latest_meta, restore, save
from mjxplan.rl.policy import (PPOConfig, init_state, make_networks, make_optimizer,
                               ppo_losses, ppo_networks, running_statistics)

with contextlib.redirect_stdout(io.StringIO()):
    from brax.training import acting

#: The environment's ``metrics`` summed over a chunk's ended episodes (``episode_means``).
SUMMED_METRICS = ("progress", *(f"fail_{c}" for c in env_lib.FAILURE_CAUSES),
                  *(f"reward_{t}" for t in env_lib.REWARD_TERMS))


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The compiled pieces of one setting (``trainer``).

    Attributes:
      env: the environment.
      training_env: it wrapped for training (``wrappers.wrap_for_training``).
      networks: brax's PPO networks.
      init: ``init(key [2]) -> TrainingState``.
      reset: ``reset(keys [B, 2]) -> env State [B]`` (jitted).
      chunk: ``chunk(TrainingState, env State [B]) -> (TrainingState, env State, stats)``
        (jitted): ``steps_per_chunk`` training steps; ``stats``: losses (means) and episode
        counts (ended, successes, failures, summed returns and lengths of the episodes that
        ended, and their ``SUMMED_METRICS`` as ``NAME_sum``).
      compiled: the chunk compiled ahead of time, once per process (``train``).
    """

    env: env_lib.SteppingStones
    training_env: Any
    networks: ppo_networks.PPONetworks
    init: Callable
    reset: Callable
    chunk: Callable
    compiled: dict = dataclasses.field(default_factory=dict)


@functools.lru_cache(maxsize=4)
def trainer(env_config: env_lib.EnvConfig, ppo: PPOConfig) -> Trainer:
    """The training functions of a setting, built and jitted once per process (cached, so a
    resumed call in the same process reuses the compilation)."""
    env = env_lib.SteppingStones(env_config)
    train_env = wrappers.wrap_for_training(env, ppo.episode_length)
    net = make_networks(env.observation_size, ppo)
    make_policy = ppo_networks.make_inference_fn(net)
    optimizer = make_optimizer(ppo)
    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss, ppo_network=net, entropy_cost=ppo.entropy_cost,
        discounting=ppo.discounting, reward_scaling=ppo.reward_scaling,
        gae_lambda=ppo.gae_lambda, clipping_epsilon=ppo.clipping_epsilon,
        normalize_advantage=True)
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
    unrolls = ppo.batch_size * ppo.num_minibatches // ppo.num_envs

    def init(key):
        return init_state(net, ppo, env.observation_size, key)

    def minibatch(carry, data, normalizer):
        opt_state, params, key = carry
        key, k_loss = jax.random.split(key)
        (_, metrics), grads = grad_fn(params, normalizer, data, k_loss)
        updates, opt_state = optimizer.update(grads, opt_state)
        return (opt_state, optax.apply_updates(params, updates), key), metrics

    def sgd(carry, _, data, normalizer):
        opt_state, params, key = carry
        key, k_perm, k_grad = jax.random.split(key, 3)
        shuffled = jax.tree.map(lambda x: jax.random.permutation(k_perm, x).reshape(
            (ppo.num_minibatches, -1) + x.shape[1:]), data)
        (opt_state, params, _), metrics = jax.lax.scan(
            functools.partial(minibatch, normalizer=normalizer), (opt_state, params, k_grad),
            shuffled)
        return (opt_state, params, key), metrics

    def training_step(carry, _):
        ts, state = carry
        k_sgd, k_unroll, k_next = jax.random.split(ts.key, 3)
        policy = make_policy((ts.normalizer_params, ts.params.policy, ts.params.value))

        def unroll(c, _):
            s, k = c
            k, k_next_unroll = jax.random.split(k)
            s, data = acting.generate_unroll(
                train_env, s, policy, k, ppo.unroll_length,
                extra_fields=("truncation", "episode_done", "episode_metrics"))
            return (s, k_next_unroll), data

        (state, _), data = jax.lax.scan(unroll, (state, k_unroll), None, length=unrolls)
        # [unrolls, U, B, ...] -> [unrolls * B, U, ...], as ppo.train.
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 1, 2), data)
        data = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), data)
        normalizer = running_statistics.update(ts.normalizer_params, data.observation) \
            if ppo.normalize_observations else ts.normalizer_params
        (opt_state, params, _), metrics = jax.lax.scan(
            functools.partial(sgd, data=data, normalizer=normalizer),
            (ts.optimizer_state, ts.params, k_sgd), None, length=ppo.num_updates_per_batch)
        extras = data.extras["state_extras"]
        ended = extras["episode_done"] > 0
        em = extras["episode_metrics"]
        w = ended.astype(jnp.float32)
        stats = {"episodes": w.sum(), "successes": (w * em["success"]).sum(),
                 "failures": (w * em["failure"]).sum(),
                 "return_sum": (w * em["sum_reward"]).sum(),
                 "length_sum": (w * em["length"]).sum(),
                 **{f"{k}_sum": (w * em[k]).sum() for k in SUMMED_METRICS},
                 "reward_mean": data.reward.mean(),
                 **{k: v.mean() for k, v in metrics.items()}}
        ts = ts.replace(params=params, optimizer_state=opt_state, normalizer_params=normalizer,
                        key=k_next)
        return (ts, state), stats

    def chunk(ts, state):
        (ts, state), stats = jax.lax.scan(training_step, (ts, state), None,
                                          length=ppo.steps_per_chunk)
        summed = ("episodes", "successes", "failures", "return_sum", "length_sum",
                  *(f"{k}_sum" for k in SUMMED_METRICS))
        return ts, state, {k: v.sum() if k in summed else v.mean() for k, v in stats.items()}

    return Trainer(env=env, training_env=train_env, networks=net, init=jax.jit(init),
                   reset=jax.jit(train_env.reset), chunk=jax.jit(chunk, donate_argnums=(0, 1)))


def strip_weak_type(tree):
    """Every leaf a strongly typed array (a restored and a fresh state then have the same
    types, so one compiled chunk serves both; brax's ``ppo.train`` does the same)."""
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


# --------------------------------------------------------------------------------------------
# Checkpoints (the Orbax pieces: mjxplan.rl.checkpoints).


def checkpoint_meta(env_steps: int, train_seconds: float, env_config: env_lib.EnvConfig,
                    ppo: PPOConfig, curve: list | None = None,
                    stages: list | None = None) -> dict:
    """A checkpoint's metadata (JSON): what ``load_policy`` and a resumed ``train`` need."""
    return {"format": FORMAT, "env_steps": int(env_steps), "train_seconds": train_seconds,
            "observation_size": env_lib.observation_size(env_config),
            "env": dataclasses.asdict(env_config), "ppo": dataclasses.asdict(ppo),
            "curve": curve or [], "stages": stages or [], **_ran_on()}


# --------------------------------------------------------------------------------------------
# The training run.


@dataclasses.dataclass
class RunResult:
    """What ``train`` did.

    Attributes:
      env_steps: the run directory's environment steps after this call.
      chunks: chunks trained by this call.
      resumed_from: the environment steps it resumed from (None: a fresh run).
      compile_seconds, train_seconds: this call's compilation and training time.
      metrics: the ``metrics.json`` document.
    """

    env_steps: int
    chunks: int
    resumed_from: int | None
    compile_seconds: float
    train_seconds: float
    metrics: dict


def train(out: str | Path, steps: int, env_config: env_lib.EnvConfig = env_lib.EnvConfig(),
          ppo: PPOConfig = PPOConfig(), progress: Callable[[str], None] = print,
          plot: bool = True, reset_normalizer: bool | str = False) -> RunResult:
    """Trains in ``out`` up to ``steps`` environment steps, resuming from its newest
    checkpoint (see the module docstring). ``reset_normalizer``: see ``begin_stage``."""
    out = Path(out)
    t_compile = time.perf_counter()
    tr = trainer(env_config, ppo)
    template = tr.init(jax.random.PRNGKey(ppo.seed))
    got = restore(out, template)
    history: list[dict] = []
    stages: list[dict] = []
    wall = 0.0
    if got is None:
        ts, env_steps, resumed = template, 0, None
    else:
        ts, meta = got
        env_steps, resumed = int(meta["env_steps"]), int(meta["env_steps"])
        history, stages, wall = meta["curve"], meta["stages"], float(meta["train_seconds"])
        if len(stages) == 1:
            # rows written before rows named where they ran: a one-stage run's are taken to
            # have run where its newest checkpoint was written (several stages: left unnamed)
            for row in history:
                row.update({k: row.get(k) or v for k, v in _ran_on(meta).items()})
        if (meta["observation_size"], meta["ppo"]["policy_hidden"], meta["ppo"]["value_hidden"]
                ) != (tr.env.observation_size, ppo.policy_hidden, ppo.value_hidden):
            raise CheckpointError(f"checkpoint in {out} has other networks or observations")
    setting = {"env": dataclasses.asdict(env_config), "ppo": dataclasses.asdict(ppo)}
    if env_steps < steps:                                           # only when it trains
        # Fresh episodes, keyed by where the run is (a resumed run does not repeat them).
        reset_keys = jax.random.split(jax.random.fold_in(
            jax.random.PRNGKey(ppo.seed + 1), env_steps // ppo.env_steps_per_chunk),
            ppo.num_envs)
        state = tr.reset(reset_keys)
        ts, stages = begin_stage(ts, template, stages, env_steps, setting, reset_normalizer,
                                 observations=state.obs)
    if env_steps >= steps:
        progress(f"{out}: {env_steps:,} environment steps already (--steps {steps:,}); "
                 f"nothing to do")
        doc = _metrics_doc(out, env_steps, wall, history, stages, env_config, ppo, tr)
        if plot:
            _plot(out, doc, progress)
        return RunResult(env_steps, 0, resumed, 0.0, 0.0, doc)
    ts = strip_weak_type(ts)
    if "chunk" not in tr.compiled:                  # once per process and setting
        tr.compiled["chunk"] = tr.chunk.lower(ts, state).compile()
    compiled = tr.compiled["chunk"]
    compile_s = time.perf_counter() - t_compile
    how = f"resuming at {env_steps:,}" if resumed else "starting"
    progress(f"compiled in {compile_s:.0f} s; {how} ({ppo.num_envs} environments, "
             f"{ppo.env_steps_per_chunk:,} environment steps per chunk, ratio "
             f"{env_config.ratio:g}, {env_config.layout}, {env_config.plant} plant)")
    chunks, this_wall = 0, 0.0
    here = _ran_on()
    while env_steps < steps:
        t0 = time.perf_counter()
        ts, state, stats = compiled(ts, state)
        stats = {k: float(v) for k, v in jax.device_get(stats).items()}
        dt = time.perf_counter() - t0
        this_wall += dt
        env_steps += ppo.env_steps_per_chunk
        chunks += 1
        n = stats["episodes"]
        per = {k: stats[s] / n if n else None for k, s in (
            ("success_rate", "successes"), ("failure_rate", "failures"),
            ("mean_return", "return_sum"), ("mean_length", "length_sum"))}
        row = {"env_steps": env_steps, "train_seconds": wall + this_wall, "episodes": n,
               **here, **per, **episode_means(stats),
               **{k: stats[k] for k in ("reward_mean", "total_loss", "policy_loss", "v_loss",
                                        "entropy_loss") if k in stats}}
        history.append(row)
        save(out, ts, checkpoint_meta(env_steps, wall + this_wall, env_config, ppo, history,
                                      stages))
        # metrics.json after every chunk too: a run stopped from outside keeps its curve
        doc = _metrics_doc(out, env_steps, wall + this_wall, history, stages, env_config, ppo,
                           tr)
        ret = "-" if row["mean_return"] is None else f"{row['mean_return']:.2f}"
        succ = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f} %"
        progress(f"env steps {env_steps:,}/{steps:,} | {ppo.env_steps_per_chunk / dt:,.0f} "
                 f"steps/s | episodes {int(n)} | return {ret} | success {succ} | "
                 f"{failure_line(row)} | reward/step {row['reward_mean']:.3f} | "
                 f"checkpoint saved")
    if plot:
        _plot(out, doc, progress)
    return RunResult(env_steps, chunks, resumed, compile_s, this_wall, doc)


def begin_stage(ts, fresh, stages: list[dict], env_steps: int, setting: dict,
                reset_normalizer: bool | str = False, observations: jax.Array | None = None
                ) -> tuple[Any, list[dict]]:
    """The training state and stages to train ``setting`` from: a new stage is appended
    when ``setting`` (``{"env": ..., "ppo": ...}``) differs from the last stage's (the first
    stage of a fresh run included); the same setting goes on in its stage.

    ``reset_normalizer``: a new stage of a resumed run (``stages`` not empty) starts with
    ``fresh``'s observation normaliser (brax's initial state, re-estimated from the new
    stage's data from its first training step on), and the stage records
    ``"normalizer_reset": true``; parameters and optimizer state carry over. Why: an input
    that is constant through a stage keeps the normaliser's floor of 1e-6 as its spread, so
    the next stage's values of it normalise to the clip (``PPOConfig.observation_clip``),
    through first-layer weights that never learned. Measured: after the flat stage
    (1.13 M steps) the stone sides and the standing pose's offsets (24 of the 119 inputs)
    had spread 0; on stones everywhere at ratio 1 the policy's raw actions left [-1, 1]
    (``reward_action_bound`` -5 to -12 per action, failures 96-100 %, from the first chunk).
    ``reset_normalizer="constant"`` instead re-seats only the inputs whose spread so far is
    below ``CONSTANT_SPREAD`` from ``observations`` ([N, O], the new stage's first
    observations; ``reseat_constant_inputs``), and the stage records how many: the other
    inputs keep their statistics, so the policy sees them as it was trained to. Why: after
    the full reset (True or "all") the seventh run's policy, which walked 0.68 m per episode
    on the flat field, walked 0.03 m from the first chunk on stones and never again.
    Rerunning a stage that has started (a resumed interruption) resets nothing; a stage
    recorded before a setting existed is taken to have had its default."""
    defaults = {"env": dataclasses.asdict(env_lib.EnvConfig()),
                "ppo": dataclasses.asdict(PPOConfig())}
    last = stages and {k: {f: stages[-1][k].get(f, defaults[k].get(f)) for f in v}
                       for k, v in setting.items()}
    if last and last == setting:
        return ts, stages
    stage = {"from_env_steps": env_steps, **setting}
    if reset_normalizer == "constant" and stages:
        if observations is None:
            raise ValueError("reset_normalizer='constant' needs the stage's observations")
        norm, n = reseat_constant_inputs(ts.normalizer_params, observations)
        ts = ts.replace(normalizer_params=norm)
        stage.update(normalizer_reset="constant", reseated_inputs=n)
    elif reset_normalizer and stages:
        ts = ts.replace(normalizer_params=fresh.normalizer_params)
        stage["normalizer_reset"] = True
    return ts, [*stages, stage]


#: An input whose normaliser spread is below this (the units of the observation) has not
#: moved through the stages so far (brax's floor is 1e-6): ``reseat_constant_inputs``.
CONSTANT_SPREAD = 1e-4


def reseat_constant_inputs(normalizer, observations: jax.Array) -> tuple[Any, int]:
    """``normalizer`` (brax ``running_statistics``, Welford) with the inputs whose spread is
    below ``CONSTANT_SPREAD`` given the mean and spread of ``observations`` [N, O] (their
    summed variance scaled to the normaliser's count, so later updates weigh them as the
    rest), and how many were re-seated. Inputs still constant in ``observations`` normalise
    to 0 with it, as they did."""
    obs = jnp.reshape(jnp.asarray(observations, jnp.float32), (-1, normalizer.mean.shape[-1]))
    const = normalizer.std < CONSTANT_SPREAD
    c = normalizer.count
    count = (jnp.float32(c.hi) * jnp.float32(2.0 ** 32) + jnp.float32(c.lo)
             if hasattr(c, "hi") else jnp.float32(c))
    var = obs.var(0)
    norm = normalizer.replace(
        mean=jnp.where(const, obs.mean(0), normalizer.mean),
        summed_variance=jnp.where(const, var * count, normalizer.summed_variance),
        std=jnp.where(const, jnp.clip(jnp.sqrt(var), 1e-6, 1e6), normalizer.std))
    return norm, int(const.sum())


def episode_means(stats: dict) -> dict:
    """A chunk's per-episode figures of its ended episodes (None without any): the rates of
    each failure cause (``fail_CAUSE_rate``: episodes that ended with it / episodes ended),
    the mean progress toward the goal (``mean_progress``, m) and each reward term's mean per
    action (``reward_TERM_per_action``: summed over the episodes / their actions)."""
    n, length = stats["episodes"], stats["length_sum"]
    row = {f"fail_{c}_rate": stats[f"fail_{c}_sum"] / n if n else None
           for c in env_lib.FAILURE_CAUSES}
    row["mean_progress"] = stats["progress_sum"] / n if n else None
    row.update({f"reward_{t}_per_action": stats[f"reward_{t}_sum"] / length if length else None
                for t in env_lib.REWARD_TERMS})
    return row


def failure_line(row: dict) -> str:
    """The progress line's failures: rate and causes (percent of the episodes ended)."""
    if row.get("failure_rate") is None:
        return "failure -"
    causes = ", ".join(f"{c.replace('_', '-')} {100 * row[f'fail_{c}_rate']:.0f}"
                       for c in env_lib.FAILURE_CAUSES if row.get(f"fail_{c}_rate") is not None)
    return f"failure {100 * row['failure_rate']:.1f} % ({causes})"


def _ran_on(meta: dict | None = None) -> dict[str, str]:
    """Machine, device kind and commit of this process, or of a checkpoint's ``meta``."""
    if meta is not None:               # device: saved since 2026-12-21, else from the machine
        machine = meta.get("machine") or ""
        device = meta.get("device") or ("cpu" if "-core CPU" in machine
                                        else machine.split(" (")[0])
        return {"machine": machine or None, "commit": meta.get("commit"), "device": device or None}
    return {"machine": records.machine(), "device": records.device_kind(),
            "commit": records.commit()}


def _plot(out: Path, doc: dict, progress: Callable[[str], None]) -> None:
    """``out/learning_curve.png`` from a metrics document (nothing without matplotlib)."""
    try:
        from mjxplan import viz
        viz.learning_curve_png(out / "learning_curve.png", doc)
    except ImportError:
        progress("matplotlib is not installed: no learning_curve.png (pip install -e "
                 "'.[viz]')")


def _metrics_doc(out: Path, env_steps: int, wall: float, history: list, stages: list,
                 env_config, ppo, tr: Trainer) -> dict:
    last = next((r for r in reversed(history) if r["episodes"]), None)
    final = {k: (last or {"episodes": 0}).get(k) for k in ("success_rate", "mean_return",
                                                           "episodes")}
    # where the chunks ran (a rerun with nothing to do names those, not itself): machines and
    # devices in order (" + " between them: names hold commas), the newest chunk's commit
    ran = {k: list(dict.fromkeys(r[k] for r in history if r.get(k))) or [v]
           for k, v in _ran_on().items()}
    newest = next((r["commit"] for r in reversed(history) if r.get("commit")), ran["commit"][0])
    doc = {"env_steps": env_steps, "train_seconds": wall,
           "machine": " + ".join(ran["machine"]), "device": " + ".join(ran["device"]),
           "commit": newest,
           "observation_size": tr.env.observation_size, "final": final, "stages": stages,
           "curve": history}
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(out / "metrics.json")
    return doc


# --------------------------------------------------------------------------------------------
# Command line.


def parser() -> cli.Parser:
    p = cli.Parser(prog="python -m mjxplan.rl.train", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, metavar="DIR",
                   help="run directory: checkpoints, metrics.json, learning_curve.png; a "
                        "rerun resumes from its newest checkpoint")
    p.add_argument("--steps", type=cli.integer("--steps", positive=True), required=True,
                   metavar="S", help="the run directory's total environment steps (all "
                                     "stages); a rerun continues up to it")
    p.add_argument("--no-plot", action="store_true", help="skip learning_curve.png")
    p.add_argument("--reset-normalizer", nargs="?", const="all", choices=("all", "constant"),
                   default=False, metavar="all|constant",
                   help="a new curriculum stage starts with a fresh observation normaliser "
                        "(all, the default of the bare flag), re-estimated from its own data, "
                        "or re-seats only the inputs constant so far from its first "
                        "observations (constant); inputs constant in the last stage would "
                        "otherwise normalise to the clip")
    cli.add_config_arguments(p.add_argument_group("environment (mjxplan.rl.env.EnvConfig)"),
                             env_lib.EnvConfig)
    cli.add_config_arguments(p.add_argument_group("PPO"), PPOConfig)
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    try:
        env_config = cli.config_from_args(env_lib.EnvConfig, args)
        ppo = cli.config_from_args(PPOConfig, args)
    except ValueError as e:
        p.error(str(e))
    cli.enable_compilation_cache()
    try:
        latest_meta(args.out)                       # an unreadable checkpoint: one line, now
        r = train(args.out, args.steps, env_config, ppo, plot=not args.no_plot,
                  reset_normalizer=args.reset_normalizer)
    except (CheckpointError, env_lib.EnvError) as e:
        p.error(str(e))
    except OSError as e:
        p.error(f"{args.out}: {e.strerror or e}")
    f = r.metrics["final"]
    sr = "-" if f["success_rate"] is None else f"{100 * f['success_rate']:.1f} %"
    print(f"done: {r.env_steps:,} environment steps in {r.metrics['train_seconds']:.0f} s of "
          f"training ({r.compile_seconds:.0f} s compilation apart) on {r.metrics['machine']}; "
          f"last chunk: success {sr} of {int(f['episodes'])} episodes; {args.out}/metrics.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
