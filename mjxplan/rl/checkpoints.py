"""Orbax checkpoints of a PPO run directory (``mjxplan.rl.train``): ``DIR/checkpoints/STEP``,
each the training state (parameters, optimizer state, normaliser, PRNG key) and its JSON
metadata, the newest two kept."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

#: the metadata's ``format`` field: a directory of another format is refused
FORMAT = "mjxplan.rl.ppo/1"


class CheckpointError(ValueError):
    """A checkpoint directory that cannot be used (one-line message)."""


def checkpoint_dir(out: str | Path) -> Path:
    return Path(out).resolve() / "checkpoints"


def _manager(out: str | Path, create: bool):
    import orbax.checkpoint as ocp
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=create)
    return ocp.CheckpointManager(checkpoint_dir(out), options=options,
                                 item_names=("state", "meta"))


def latest_meta(out: str | Path) -> dict | None:
    """The newest checkpoint's metadata in ``out`` (None when there is none).

    Raises:
      CheckpointError: a checkpoint directory that cannot be read.
    """
    import orbax.checkpoint as ocp
    if not checkpoint_dir(out).is_dir():
        return None
    try:
        with _manager(out, create=False) as mgr:
            step = mgr.latest_step()
            if step is None:
                return None
            meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as e:                                   # noqa: BLE001 (Orbax's many kinds)
        raise CheckpointError(f"checkpoint in {out} cannot be read: "
                              f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                              ) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint in {out} is not a {FORMAT} checkpoint")
    return meta


def restore(out: str | Path, template: Any) -> tuple[Any, dict] | None:
    """The newest checkpoint in ``out`` restored into ``template``'s structure (a
    ``TrainingState``), and its metadata; None when there is none. ``CheckpointError`` (one
    line) when it cannot be read or does not match (another observation size or network)."""
    import orbax.checkpoint as ocp
    meta = latest_meta(out)
    if meta is None:
        return None
    # Every leaf on this process's default device: Orbax otherwise takes the shardings the
    # checkpoint was written with and refuses one written on another machine (a GPU run's
    # checkpoint restored on a CPU: "Topology mismatch").
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x),
                                                           sharding=device), template)
    try:
        with _manager(out, create=False) as mgr:
            got = mgr.restore(meta["env_steps"], args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract)))["state"]
    except Exception as e:                                   # noqa: BLE001
        raise CheckpointError(f"checkpoint in {out} does not match this setting (observation "
                              f"size, network sizes): {type(e).__name__}") from None
    return got, meta


def save(out: str | Path, ts: Any, meta: dict) -> None:
    """Writes checkpoint ``meta["env_steps"]`` (Orbax: written to a temporary directory and
    renamed, so a cut-off write leaves the previous checkpoint the newest)."""
    import orbax.checkpoint as ocp
    with _manager(out, create=True) as mgr:
        mgr.save(meta["env_steps"], args=ocp.args.Composite(
            state=ocp.args.StandardSave(ts), meta=ocp.args.JsonSave(meta)))
        mgr.wait_until_finished()
