"""Transition datasets: network features in the base frame, labels, and shard files.

Frame B_i (the "base frame" of DESIGN.md §7): origin at the base position before transition i,
z up (world), x along the base's heading (yaw). Expressing everything in B_i makes the features
invariant to where the robot stands and which way it faces; roll and pitch stay in the
orientation quaternion.

Features (46, ``FEATURE_NAMES``): base orientation relative to B_i as a quaternion (w >= 0; roll
and pitch only), leg joint angles (12, FL hip ... RR calf), base linear and angular velocity in
B_i axes (3 + 3) — the 22-value *state* — then the current feet (12) and the targets (12) as
contact points in B_i. Joint velocities are left out (DESIGN.md §7).

Next state (22): the same quantities at the end of the transition, expressed in B_i (the
orientation then includes the yaw change), so that a predicted transition can be chained
(``reframe_state``). Achieved contacts (12) in B_i; label: transition success (DESIGN.md §5).

Shards are ``.npz`` files (no pickles) with a ``manifest.json`` naming the schema and the
arguments that made them. Each shard is written atomically (temporary file, then rename), so
an interrupted collection leaves only whole shards.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import wbc
from mjxplan.robot import LEGS, RobotState

SCHEMA = "mjxplan.dataset/1"
#: Version of the feature layout; checkpoints record it and refuse other versions.
FEATURE_SCHEMA = 1
STATE_DIM = 22
FEATURE_DIM = 46

_JOINT_NAMES = [f"q_{leg}_{j}" for leg in LEGS for j in ("hip", "thigh", "calf")]
STATE_NAMES = (["quat_w", "quat_x", "quat_y", "quat_z"] + _JOINT_NAMES
               + ["v_x", "v_y", "v_z", "w_x", "w_y", "w_z"])
FEATURE_NAMES = (STATE_NAMES + [f"foot_{leg}_{a}" for leg in LEGS for a in "xyz"]
                 + [f"target_{leg}_{a}" for leg in LEGS for a in "xyz"])
assert len(STATE_NAMES) == STATE_DIM and len(FEATURE_NAMES) == FEATURE_DIM

#: Arrays of a shard: name -> (trailing shape, dtype).
FIELDS: dict[str, tuple[tuple[int, ...], Any]] = {
    "features": ((FEATURE_DIM,), np.float32),
    "next_state": ((STATE_DIM,), np.float32),
    "achieved": ((12,), np.float32),
    "label": ((), np.bool_),
    "contact_error": ((4,), np.float32),
    "reset": ((), np.bool_),
}


class DatasetError(ValueError):
    """A dataset directory or shard that cannot be used (one-line message)."""


# --------------------------------------------------------------------------------------------
# Features (pure JAX, one transition; vmap for batches).


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw])


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])


def _canonical(q: jax.Array) -> jax.Array:
    return jnp.where(q[0] < 0, -q, q)


def heading_yaw(quat: jax.Array) -> jax.Array:
    """[] heading (yaw) of a base orientation quaternion [4]."""
    return wbc.quat_to_euler(quat)[2]


def rot_z(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z = jnp.zeros_like(c)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, z + 1]])


def to_frame(points: jax.Array, origin: jax.Array, yaw: jax.Array) -> jax.Array:
    """World points [..., 3] -> the frame at ``origin`` [3] rotated by ``yaw`` about z."""
    return (points - origin) @ rot_z(yaw)


def from_frame(points: jax.Array, origin: jax.Array, yaw: jax.Array) -> jax.Array:
    """Inverse of ``to_frame``."""
    return points @ rot_z(yaw).T + origin


def state_in_frame(rs: RobotState, yaw: jax.Array) -> jax.Array:
    """[22] state of ``rs`` in a frame of heading ``yaw`` (orientation relative to it)."""
    q_rel = _canonical(_quat_mul(_yaw_quat(-yaw), rs.quat))
    r = rot_z(yaw)
    return jnp.concatenate([q_rel, rs.q.reshape(12), rs.linvel @ r, rs.angvel @ r])


def transition_features(rs: RobotState, feet: jax.Array, targets: jax.Array) -> jax.Array:
    """[46] network input of one transition.

    Args:
      rs: robot state before the transition.
      feet: [4, 3] current contact points (world).
      targets: [4, 3] next footholds (world contact points).
    """
    yaw = heading_yaw(rs.quat)
    return jnp.concatenate([state_in_frame(rs, yaw),
                            to_frame(feet, rs.pos, yaw).reshape(12),
                            to_frame(targets, rs.pos, yaw).reshape(12)])


def transition_record(rs_before: RobotState, rs_after: RobotState, feet: jax.Array,
                      targets: jax.Array, achieved: jax.Array) -> dict[str, jax.Array]:
    """Features [46], next state [22] and achieved contacts [12], all in B_i."""
    yaw = heading_yaw(rs_before.quat)
    return {"features": transition_features(rs_before, feet, targets),
            "next_state": state_in_frame(rs_after, yaw),
            "achieved": to_frame(achieved, rs_before.pos, yaw).reshape(12)}


def reframe_state(next_state: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A next state [22] given in B_i -> (the same state in its own heading frame [22], the
    heading change [] from B_i to it). Chains predicted transitions."""
    q = next_state[:4] / jnp.linalg.norm(next_state[:4])
    dyaw = heading_yaw(q)
    q_own = _canonical(_quat_mul(_yaw_quat(-dyaw), q))
    r = rot_z(dyaw)
    return jnp.concatenate([q_own, next_state[4:16], next_state[16:19] @ r,
                            next_state[19:22] @ r]), dyaw


# --------------------------------------------------------------------------------------------
# Shards.


def write_shard(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Writes one shard atomically (``path`` appears only once complete)."""
    path = Path(path)
    check_arrays(arrays, str(path))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **{k: np.asarray(arrays[k], FIELDS[k][1]) for k in FIELDS})
    os.replace(tmp, path)


def check_arrays(arrays: dict[str, np.ndarray], source: str) -> int:
    """Checks names, shapes and dtypes; returns the row count."""
    missing = set(FIELDS) - set(arrays)
    if missing:
        raise DatasetError(f"{source}: missing array(s) {', '.join(sorted(missing))}")
    n = len(arrays["label"])
    for k, (shape, _) in FIELDS.items():
        if tuple(np.shape(arrays[k])) != (n,) + shape:
            raise DatasetError(f"{source}: array {k!r} has shape {np.shape(arrays[k])}, "
                               f"expected {(n,) + shape}")
    return n


def read_shard(path: str | Path) -> dict[str, np.ndarray]:
    """Reads one shard (no pickles); ``DatasetError`` on a damaged file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise DatasetError(f"cannot read shard {path}: {e}") from None
    check_arrays(arrays, str(path))
    return arrays


def shard_path(directory: str | Path, index: int) -> Path:
    return Path(directory) / f"shard_{index:05d}.npz"


def write_manifest(directory: str | Path, manifest: dict[str, Any]) -> None:
    path = Path(directory) / "manifest.json"
    tmp = path.with_name("manifest.json.tmp")
    tmp.write_text(json.dumps({"schema": SCHEMA, "feature_schema": FEATURE_SCHEMA,
                               "feature_names": FEATURE_NAMES, **manifest}, indent=1) + "\n")
    os.replace(tmp, path)


def read_manifest(directory: str | Path) -> dict[str, Any]:
    path = Path(directory) / "manifest.json"
    try:
        doc = json.loads(path.read_text())
    except OSError:
        raise DatasetError(f"{directory} is not a dataset (no readable manifest.json)") from None
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg})") from None
    if doc.get("schema") != SCHEMA:
        raise DatasetError(f"{path}: schema {doc.get('schema')!r}, expected {SCHEMA!r}")
    if doc.get("feature_schema") != FEATURE_SCHEMA:
        raise DatasetError(f"{path}: feature schema {doc.get('feature_schema')!r}, this "
                           f"mjxplan reads {FEATURE_SCHEMA}")
    return doc


def load(directory: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """All shards of a dataset directory, concatenated in shard order, and its manifest.

    Raises:
      DatasetError: not a dataset, wrong schema, a missing or damaged shard.
    """
    manifest = read_manifest(directory)
    parts = []
    for i in range(int(manifest["shards"])):
        path = shard_path(directory, i)
        if not path.exists():
            raise DatasetError(f"{directory}: shard {path.name} is missing (collection not "
                               "finished? rerun the same collect command to resume)")
        parts.append(read_shard(path))
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}
    n = int(manifest.get("transitions", len(arrays["label"])))
    return {k: v[:n] for k, v in arrays.items()}, manifest
