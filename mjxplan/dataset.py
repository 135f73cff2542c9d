"""Transition datasets: network features in the base frame, labels, and shard files.

Frame B_i (the "base frame" of DESIGN.md §7): origin at the base position before transition i,
z up (world), x along the base's heading (yaw). Expressing everything in B_i makes the features
invariant to where the robot stands and which way it faces; roll and pitch stay in the
orientation quaternion.

Features (46, ``FEATURE_NAMES``): base orientation relative to B_i as a quaternion (w >= 0; roll
and pitch only), leg joint angles (12, FL hip ... RR calf), base linear and angular velocity in
B_i axes (3 + 3) — the 22-value *state* — then the current feet (12) and the targets (12) as
contact points in B_i. Joint velocities are left out (DESIGN.md §7). Index them with the named
slices (``QUAT``, ``JOINTS``, ``LINVEL``, ``ANGVEL``, ``STATE``, ``FEET``, ``TARGETS``), never
with numbers.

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

from mjxplan import geometry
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

# Named slices of the layout above. QUAT, JOINTS, LINVEL, ANGVEL and STATE index a state [22]
# (``next_state``) as well as a feature vector [46], whose first 22 values are the state.
#: Base orientation quaternion (w, x, y, z) relative to the frame.
QUAT = slice(0, 4)
#: Leg joint angles, FL hip ... RR calf (reshape to [4, 3]).
JOINTS = slice(4, 16)
#: Base linear velocity, frame axes.
LINVEL = slice(16, 19)
#: Base angular velocity, frame axes.
ANGVEL = slice(19, 22)
#: The whole state [22].
STATE = slice(0, STATE_DIM)
#: Current contact points of a feature vector, [12] = [4, 3] in the frame.
FEET = slice(22, 34)
#: Target contact points of a feature vector, [12] = [4, 3] in the frame.
TARGETS = slice(34, 46)
#: The landing residual (achieved - commanded contacts, [12] = [4, 3]) in the predictor's
#: outputs [34] = next state (``STATE``) then this.
RESIDUAL = slice(STATE_DIM, STATE_DIM + 12)
assert [FEATURE_NAMES[s][0] for s in (QUAT, JOINTS, LINVEL, ANGVEL, FEET, TARGETS)] == [
    "quat_w", "q_FL_hip", "v_x", "w_x", "foot_FL_x", "target_FL_x"]
assert TARGETS.stop == FEATURE_DIM and STATE.stop == ANGVEL.stop == FEET.start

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


def state_in_frame(rs: RobotState, yaw: jax.Array) -> jax.Array:
    """[22] state of ``rs`` in a frame of heading ``yaw`` (orientation relative to it)."""
    q_rel = geometry.canonical_quat(geometry.quat_mul(geometry.yaw_quat(-yaw), rs.quat))
    r = geometry.rot_z(yaw)
    return jnp.concatenate([q_rel, rs.q.reshape(12), rs.linvel @ r, rs.angvel @ r])


def transition_features(rs: RobotState, feet: jax.Array, targets: jax.Array) -> jax.Array:
    """[46] network input of one transition.

    Args:
      rs: robot state before the transition.
      feet: [4, 3] current contact points (world).
      targets: [4, 3] next footholds (world contact points).
    """
    yaw = geometry.heading_yaw(rs.quat)
    return jnp.concatenate([state_in_frame(rs, yaw),
                            geometry.to_frame(feet, rs.pos, yaw).reshape(12),
                            geometry.to_frame(targets, rs.pos, yaw).reshape(12)])


def transition_record(rs_before: RobotState, rs_after: RobotState, feet: jax.Array,
                      targets: jax.Array, achieved: jax.Array) -> dict[str, jax.Array]:
    """Features [46], next state [22] and achieved contacts [12], all in B_i."""
    yaw = geometry.heading_yaw(rs_before.quat)
    return {"features": transition_features(rs_before, feet, targets),
            "next_state": state_in_frame(rs_after, yaw),
            "achieved": geometry.to_frame(achieved, rs_before.pos, yaw).reshape(12)}


def reframe_state(next_state: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A next state [22] given in B_i -> (the same state in its own heading frame [22], the
    heading change [] from B_i to it). Chains predicted transitions."""
    q = next_state[QUAT] / jnp.linalg.norm(next_state[QUAT])
    dyaw = geometry.heading_yaw(q)
    q_own = geometry.canonical_quat(geometry.quat_mul(geometry.yaw_quat(-dyaw), q))
    r = geometry.rot_z(dyaw)
    return jnp.concatenate([q_own, next_state[JOINTS], next_state[LINVEL] @ r,
                            next_state[ANGVEL] @ r]), dyaw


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
