"""The PPO policy and value networks of the stepping-stone baseline, their settings and their
checkpoints' loading (issue 24; ``train`` trains them, ``evaluate`` runs them).

brax's PPO networks (``brax.training.agents.ppo.networks``) with our initialisation of the
policy's output layer (``PPOConfig.policy_init_scale``) and a clip on the normalised
observations (``PPOConfig.observation_clip``); ``TrainingState`` is what a checkpoint holds.

Shape legend: ``B`` environments, ``O`` observation size.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjxplan.rl import env as env_lib
from mjxplan.rl.checkpoints import CheckpointError, checkpoint_dir, latest_meta, restore

with contextlib.redirect_stdout(io.StringIO()):
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import losses as ppo_losses
    from brax.training.agents.ppo import networks as ppo_networks


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO settings (brax's ``ppo.train`` arguments of the same names; defaults for a GPU).

    Attributes:
      num_envs: environments stepped in parallel.
      episode_length: actions per episode before a time-out.
      unroll_length: actions per rollout segment.
      batch_size: segments per minibatch.
      num_minibatches: minibatches per training step (batch_size * num_minibatches segments
        per step, a multiple of num_envs).
      num_updates_per_batch: passes over a training step's data.
      learning_rate: Adam's step size.
      entropy_cost: weight of the policy entropy bonus.
      discounting: reward discount per action.
      gae_lambda: GAE's lambda.
      clipping_epsilon: PPO's ratio clip.
      reward_scaling: factor on rewards in the loss.
      max_grad_norm: gradient clipping by global norm (0: none).
      normalize_observations: running mean / std normalisation of observations.
      observation_clip: normalised observations are clipped to [-clip, clip] (0: not
        clipped). Some of ours barely move at first (the gravity direction's vertical part
        spread 1e-4 over the first resets, so the normaliser's floor of 1e-6 made it 845) and
        others are constant within a curriculum stage (the stone side), so unclipped they
        reach the hundreds.
      policy_hidden: policy MLP layer sizes, comma-separated.
      value_hidden: value MLP layer sizes, comma-separated.
      policy_distribution: ``tanh_normal`` (brax's default: the network outputs each joint's
        mean and scale, the scale softplus(raw) starting near 0.69 before the tanh) or
        ``normal`` (a Gaussian whose standard deviation is a learned parameter per joint,
        state-independent, starting at ``init_noise_std``; actions clipped to [-1, 1] by the
        environment).
      init_noise_std: the ``normal`` policy's initial standard deviation (in action units,
        times ``action_scale`` rad); unused by ``tanh_normal``.
      policy_init_scale: factor on the policy network's initial output layer (brax's
        initialisation otherwise). Small, so that the untrained policy's mean action is near
        the standing pose once the observation normaliser has seen data: at 1 (brax's own)
        the first normalised update of our observations (their spreads are 0.01-0.3) gave a
        mean |action| of 2.4, half the joints past the clip at 1, and every episode failed
        within 20 actions from the first training step (``tanh_normal``: its scale output
        starts at softplus(0) = 0.69 for every joint).
      steps_per_chunk: training steps between checkpoints (one compiled call).
      seed: PRNG seed of networks, rollouts and episodes.
    """

    num_envs: int = 2048
    episode_length: int = 500
    unroll_length: int = 20
    batch_size: int = 256
    num_minibatches: int = 32
    num_updates_per_batch: int = 4
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    discounting: float = 0.97
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    reward_scaling: float = 1.0
    max_grad_norm: float = 1.0
    normalize_observations: bool = True
    observation_clip: float = 5.0
    policy_hidden: str = "512,256,128"
    value_hidden: str = "512,256,128"
    policy_distribution: str = "tanh_normal"
    init_noise_std: float = 1.0
    policy_init_scale: float = 0.01
    steps_per_chunk: int = 5
    seed: int = 0

    def __post_init__(self):
        check_ppo(self)

    @property
    def env_steps_per_chunk(self) -> int:
        """Environment steps per chunk: segments of every training step, all chunk's steps."""
        return self.batch_size * self.num_minibatches * self.unroll_length * self.steps_per_chunk


def layer_sizes(text: str, name: str) -> tuple[int, ...]:
    """"512,256" -> (512, 256); a one-line ValueError otherwise."""
    try:
        sizes = tuple(int(s) for s in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or any(s <= 0 for s in sizes):
        raise ValueError(f"{name} must be positive layer sizes like 256,128; got {text!r}")
    return sizes


def check_ppo(c: PPOConfig) -> PPOConfig:
    """``c`` if usable; else a one-line ValueError."""
    for f in ("num_envs", "episode_length", "unroll_length", "batch_size", "num_minibatches",
              "num_updates_per_batch", "steps_per_chunk", "seed"):
        if getattr(c, f) < (0 if f == "seed" else 1):
            raise ValueError(f"{f} must be {'>= 0' if f == 'seed' else 'positive'}, got "
                             f"{getattr(c, f)}")
    if (c.batch_size * c.num_minibatches) % c.num_envs:
        raise ValueError(f"batch_size * num_minibatches ({c.batch_size * c.num_minibatches}) "
                         f"must be a multiple of num_envs ({c.num_envs})")
    for f in ("learning_rate", "entropy_cost", "discounting", "gae_lambda", "clipping_epsilon",
              "reward_scaling", "max_grad_norm"):
        v = getattr(c, f)
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"{f} must be a finite number >= 0, got {v}")
    layer_sizes(c.policy_hidden, "policy_hidden")
    layer_sizes(c.value_hidden, "value_hidden")
    if c.policy_distribution not in POLICY_DISTRIBUTIONS:
        raise ValueError(f"unknown policy_distribution {c.policy_distribution!r}; expected "
                         f"one of {', '.join(POLICY_DISTRIBUTIONS)}")
    if not (math.isfinite(c.observation_clip) and c.observation_clip >= 0):
        raise ValueError(f"observation_clip must be a number >= 0, got {c.observation_clip}")
    for f in ("init_noise_std", "policy_init_scale"):
        if not (math.isfinite(getattr(c, f)) and getattr(c, f) > 0):
            raise ValueError(f"{f} must be a positive number, got {getattr(c, f)}")
    return c


#: What a checkpoint written before a ``PPOConfig`` field existed was trained with.
LEGACY_PPO = {"policy_init_scale": 1.0, "observation_clip": 0.0}

#: The policy's action distributions (``PPOConfig.policy_distribution``).
POLICY_DISTRIBUTIONS = ("tanh_normal", "normal")


@struct.dataclass
class TrainingState:
    """What a checkpoint holds (a pytree).

    Attributes:
      params: policy and value parameters (``ppo.losses.PPONetworkParams``).
      optimizer_state: Adam's moments and count (optax).
      normalizer_params: the observation normaliser (``running_statistics``).
      key: [2] uint32 the training PRNG key.
    """

    params: Any
    optimizer_state: Any
    normalizer_params: Any
    key: jax.Array


def make_networks(observation_size: int, ppo: PPOConfig) -> ppo_networks.PPONetworks:
    """brax's PPO networks for ``ppo``'s layer sizes and action distribution (a ``normal``
    policy's standard deviation a learned log-parameter, so it stays positive)."""
    if ppo.normalize_observations:
        normalize = functools.partial(running_statistics.normalize,
                                      max_abs_value=ppo.observation_clip or None)
    else:
        normalize = lambda x, y: x                                          # noqa: E731
    return ppo_networks.make_ppo_networks(
        observation_size, env_lib.ACTION_SIZE, preprocess_observations_fn=normalize,
        policy_hidden_layer_sizes=layer_sizes(ppo.policy_hidden, "policy_hidden"),
        value_hidden_layer_sizes=layer_sizes(ppo.value_hidden, "value_hidden"),
        distribution_type=ppo.policy_distribution, noise_std_type="log",
        init_noise_std=ppo.init_noise_std)


def make_optimizer(ppo: PPOConfig) -> optax.GradientTransformation:
    """Adam, after gradient clipping when ``max_grad_norm`` > 0 (as ``ppo.train``)."""
    adam = optax.adam(ppo.learning_rate)
    clip = optax.clip_by_global_norm(ppo.max_grad_norm)
    return optax.chain(clip, adam) if ppo.max_grad_norm > 0 else adam


def scale_output_layer(policy_params: dict, scale: float) -> dict:
    """``policy_params`` (brax's policy network) with its output layer's kernel and bias
    times ``scale``: ``Dense_0`` beside the ``MLP_0`` trunk (a ``normal`` policy with a
    state-independent std) or the MLP's last ``hidden_N`` (``tanh_normal``)."""
    p = dict(policy_params["params"])
    if "Dense_0" in p:
        name = "Dense_0"
    else:
        name = max((k for k in p if k.startswith("hidden_")), key=lambda k: int(k[7:]))
    p[name] = jax.tree.map(lambda x: x * scale, p[name])
    return {**policy_params, "params": p}


def init_state(net: ppo_networks.PPONetworks, ppo: PPOConfig, observation_size: int,
               key: jax.Array) -> TrainingState:
    """Fresh parameters, optimizer state and normaliser (brax's initialisation)."""
    k_policy, k_value, k_train = jax.random.split(key, 3)
    policy = scale_output_layer(net.policy_network.init(k_policy), ppo.policy_init_scale)
    params = ppo_losses.PPONetworkParams(policy=policy, value=net.value_network.init(k_value))
    norm = running_statistics.init_state(
        specs.Array((observation_size,), jnp.dtype("float32")))
    return TrainingState(params=params, optimizer_state=make_optimizer(ppo).init(params),
                         normalizer_params=norm, key=k_train)


def load_policy(out: str | Path, deterministic: bool = True):
    """The newest checkpoint's policy: ``(policy(obs [B, O], key) -> (actions [B, 12], extras),
    metadata)``. ``CheckpointError`` when ``out`` holds none or it cannot be read."""
    meta = latest_meta(out)
    if meta is None:
        raise CheckpointError(f"no policy checkpoint in {out} (expected {checkpoint_dir(out)})")
    try:
        ppo = PPOConfig(**{**LEGACY_PPO, **meta["ppo"]})
        env_config = env_lib.EnvConfig(**meta["env"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"the policy checkpoint in {out} has settings this version "
                              f"cannot use ({e})") from None
    net = make_networks(env_lib.observation_size(env_config), ppo)
    template = jax.eval_shape(lambda k: init_state(net, ppo, meta["observation_size"], k),
                              jax.random.PRNGKey(0))
    got = restore(out, template)
    assert got is not None
    ts, _ = got
    policy = ppo_networks.make_inference_fn(net)(
        (ts.normalizer_params, ts.params.policy, ts.params.value), deterministic=deterministic)
    return policy, meta
