"""What a PPO policy's exploration noise alone does to the stepping-stone robot (issue 24).

    python -m benchmarks.exploration                       # 64 episodes, 200 actions each
    python -m benchmarks.exploration --episodes 16 --actions 50 --noise normal:0.2 tanh:0.5

Every episode starts standing on its start stones (``mjxplan.rl.env.SteppingStones``, the
first curriculum stage by default: ratio 0.9, stones everywhere, randomized plants) and gets
the zero action, the standing pose, plus noise alone, drawn afresh every action as a policy's
sampling draws it. A ``normal:S`` noise is clip(S * e, -1, 1), the ``normal`` policy's
(``PPOConfig.policy_distribution``, S its standard deviation); ``tanh:S`` is tanh(S * e), the
``tanh_normal`` policy's at a zero mean (S its pre-tanh scale: about 0.69 at brax's
initialisation, 0.46-0.52 in the committed runs, measured from their checkpoints); e is
standard normal per joint. Measured per noise: the episodes that end in a failure within
``--actions`` actions (and each failure's causes, ``env.FAILURE_CAUSES``), the mean actions
to the failure, and the torque and action-rate penalties per action while standing
(``reward_torque``, ``reward_action_rate``), which the policy pays for its own noise. A table
is appended to BENCHMARKS.md.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjxplan import cli
from mjxplan.rl import env as env_lib

DEFAULT_NOISES = ("normal:0.05", "normal:0.1", "normal:0.2", "normal:0.3", "tanh:0.5",
                  "tanh:0.69")


def parse_noise(text: str) -> tuple[str, float]:
    """"normal:0.2" -> ("normal", 0.2); a one-line ValueError otherwise."""
    kind, _, scale = text.partition(":")
    try:
        s = float(scale)
    except ValueError:
        s = -1.0
    if kind not in ("normal", "tanh") or not s >= 0:
        raise ValueError(f"noise {text!r}: expected normal:S or tanh:S with S >= 0")
    return kind, s


def measure(env: env_lib.SteppingStones, reset, noise: tuple[str, float], episodes: int,
            actions: int, seed: int) -> dict:
    """The failure statistics of ``episodes`` standing episodes under ``noise`` alone
    (``reset``: ``jax.jit(jax.vmap(env.reset))``, compiled once for every noise)."""
    kind, scale = noise
    step = env.batched_step()
    state = reset(jax.random.split(jax.random.PRNGKey(seed), episodes))
    key = jax.random.PRNGKey(seed + 1)
    ended = np.zeros(episodes, bool)
    failed_at = np.full(episodes, -1)
    causes = {c: 0 for c in env_lib.FAILURE_CAUSES}
    torque, rate, alive_steps = 0.0, 0.0, 0
    for t in range(actions):
        key, k = jax.random.split(key)
        e = jax.random.normal(k, (episodes, env_lib.ACTION_SIZE))
        a = jnp.clip(scale * e, -1.0, 1.0) if kind == "normal" else jnp.tanh(scale * e)
        state = step(state, a)
        m = jax.tree.map(np.asarray, state.metrics)
        alive = ~ended
        torque += float(m["reward_torque"][alive].sum())
        rate += float(m["reward_action_rate"][alive].sum())
        alive_steps += int(alive.sum())
        new_fail = alive & (m["failure"] > 0)
        failed_at[new_fail] = t + 1
        for c in causes:
            causes[c] += int((new_fail & (m[f"fail_{c}"] > 0)).sum())
        ended |= alive & (np.asarray(state.done) > 0)
    failed = failed_at > 0
    return {"failed": int(failed.sum()), "causes": causes,
            "actions_to_failure": float(failed_at[failed].mean()) if failed.any() else
            float("nan"),
            "torque": torque / max(alive_steps, 1), "action_rate": rate / max(alive_steps, 1)}


def main(argv=None) -> int:
    p = cli.Parser(prog="python -m benchmarks.exploration", description=__doc__.split("\n")[0])
    p.add_argument("--noise", nargs="+", default=list(DEFAULT_NOISES),
                   help="normal:S or tanh:S, several (default: %(default)s)")
    p.add_argument("--episodes", type=cli.integer("--episodes", positive=True), default=64)
    p.add_argument("--actions", type=cli.integer("--actions", positive=True), default=200)
    p.add_argument("--seed", type=cli.integer("--seed"), default=12345)
    p.add_argument("--ratio", type=float, default=0.9)
    p.add_argument("--layout", default="everywhere")
    p.add_argument("--off-top-margin", type=float, default=0.0,
                   help="the training's rim allowance (m; 0: verification's rule)")
    args = p.parse_args(argv)
    try:
        noises = [parse_noise(n) for n in args.noise]
        config = env_lib.EnvConfig(ratio=args.ratio, layout=args.layout,
                                   off_top_margin=args.off_top_margin)
    except ValueError as e:
        p.error(str(e))
    env = env_lib.SteppingStones(config)
    reset = jax.jit(jax.vmap(env.reset))
    rows = []
    for noise in noises:
        r = measure(env, reset, noise, args.episodes, args.actions, args.seed)
        share = lambda n: f"{100 * n / args.episodes:.0f}"         # noqa: E731
        rows.append([f"{noise[0]}:{noise[1]:g}", args.episodes,
                     share(r["failed"]), *(share(r["causes"][c]) for c in
                                           env_lib.FAILURE_CAUSES),
                     f"{r['actions_to_failure']:.0f}", f"{r['torque']:.4f}",
                     f"{r['action_rate']:.4f}"])
        print(rows[-1], flush=True)
    print(common.append(
        "PPO exploration noise alone on the stepping stones (python -m benchmarks.exploration)",
        ["noise", "episodes", "failed %", *(f"{c} %" for c in env_lib.FAILURE_CAUSES),
         "actions to failure (mean)", "torque reward / action", "action-rate reward / action"],
        rows,
        f"Zero action (the standing pose) plus the noise, drawn every action; {args.actions} "
        f"actions ({args.actions * config.control_dt:g} s); ratio {config.ratio}, layout "
        f"{config.layout}, {config.plant} plants, off_top_margin {config.off_top_margin}; "
        f"reset keys from seed {args.seed}. Reward terms are the defaults' weights "
        f"(w_torque {config.w_torque:g}, w_action_rate {config.w_action_rate:g}), means over "
        "the actions before an episode ended."))
    return 0


if __name__ == "__main__":
    sys.exit(main())
