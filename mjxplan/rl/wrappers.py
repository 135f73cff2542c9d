"""brax training wrappers for ``rl.env.SteppingStones``: fresh episodes on reset.

``wrap_for_training`` is the ``wrap_env_fn`` of brax's ``ppo.train``:
``ResampleAutoReset(EpisodeWrapper(VmapWrapper(env)))``. Each finished episode restarts on a
fresh terrain and plant (``SteppingStones.reset`` on a new key), not on its first state as
brax's ``AutoResetWrapper`` does. Under ``vmap`` a reset is computed for every environment at
every step and kept where an episode ended.

Shape legend: ``B`` batch.
"""

from __future__ import annotations

import contextlib
import io

import jax
import jax.numpy as jnp

from mjxplan.rl.env import EnvError, SteppingStones

with contextlib.redirect_stdout(io.StringIO()):
    # brax imports mujoco.mjx's optional Warp backend, which prints a notice on stdout.
    from brax.envs import base as brax_base
    from brax.envs.wrappers import training as brax_training


class ResampleAutoReset(brax_training.Wrapper):
    """Resets a batch's finished episodes with a fresh terrain and plant (brax's
    ``AutoResetWrapper`` returns them to their first state instead). Wraps
    ``EpisodeWrapper(VmapWrapper(env))``; its ``reset`` keys [B, 2]."""

    def __init__(self, env: brax_training.Wrapper, base: SteppingStones):
        super().__init__(env)
        self.base = base

    def reset(self, rng: jax.Array) -> brax_base.State:
        state = self.env.reset(rng)
        state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
        return state

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        steps = jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"])
        state.info.update(steps=steps)
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = jax.vmap(jax.random.split)(state.info["reset_key"])                # [B, 2, 2]
        fresh = jax.vmap(self.base.reset)(keys[:, 1])
        done = state.done > 0

        def pick(new, old):
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

        info = dict(state.info)
        for k in fresh.info:
            info[k] = jax.tree.map(pick, fresh.info[k], state.info[k])
        info["reset_key"] = keys[:, 0]
        return state.replace(pipeline_state=jax.tree.map(pick, fresh.pipeline_state,
                                                         state.pipeline_state),
                             obs=pick(fresh.obs, state.obs), info=info)


def wrap_for_training(env: SteppingStones, episode_length: int = 500, action_repeat: int = 1,
                      randomization_fn=None) -> brax_training.Wrapper:
    """brax's training wrappers with fresh episodes on reset (``wrap_env_fn`` of brax's
    ``ppo.train``): ``ResampleAutoReset(EpisodeWrapper(VmapWrapper(env)))``. The plant and
    terrain are randomized by the env itself; ``randomization_fn`` must be None."""
    if randomization_fn is not None:
        raise EnvError("SteppingStones randomizes its own plants and terrains; "
                       "randomization_fn must be None")
    inner = brax_training.EpisodeWrapper(brax_training.VmapWrapper(env), episode_length,
                                         action_repeat)
    return ResampleAutoReset(inner, env)
