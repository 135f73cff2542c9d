"""Stepping-stone terrains: generation, JSON files and the MJX stone world.

A terrain is a small pytree (``Terrain``): stone top centres, sides, a present mask, and the
start and goal stones of the four feet. ``make`` is the paper's generator (DESIGN.md §6), a pure
JAX function of a PRNG key (``from_seed`` for an integer seed), so batches of terrains ``vmap``.
``save`` / ``load`` write and read a documented JSON file so users can plan on their own layouts.

One compiled MJX scene (``robot.load(num_stones=S)``) serves every terrain of S stones:
``world_model`` writes a terrain's stone poses and sizes into the model's per-world fields
(``geom_pos``, ``geom_size``, ``geom_rbound``), so a batch of terrains runs in one ``vmap``.
Stones only collide with the feet and shanks, and MJX's broad phase keeps only the
``robot.STONE_PAIRS`` closest pairs per geom-type group (feet-stones, shanks-stones), so a
physics step costs about the same whatever the stone count.

``on_stones`` and ``stone_under`` answer where a contact point lies; ``start_qpos`` stands the
robot on the start stones. Verifying plans on a terrain (rollouts and the plan success test)
is ``mjxplan.verify``, which sits above the controller; this module imports ``robot`` only.

Frame: world z = 0 is the nominal stone top; the ground is ``ground`` (default -0.20 m) below.
Shape legend: ``S`` stones, ``B`` batch, ``T`` transitions, ``4`` feet (FL, FR, RL, RR).

JSON file (``schema`` ``mjxplan.terrain/1``)::

    {"schema": "mjxplan.terrain/1",
     "stones": [[x, y, z_top, side], ...],   # metres; square stones, axis aligned
     "present": [true, ...],                  # optional, default all true
     "start": [i_FL, i_FR, i_RL, i_RR],       # stone indices, present, distinct
     "goal":  [i_FL, i_FR, i_RL, i_RR],
     "ground": -0.2}                           # optional, ground height (m), below every top
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import robot as robot_lib
from mjxplan.robot import Robot, mjx

SCHEMA = "mjxplan.terrain/1"
#: Accepted stone size ratios of the generator (side = ratio x the lateral spacing).
RATIO_RANGE = (0.2, 1.0)
#: Where absent stones are parked (m, far below the ground).
PARK_Z = -100.0


class TerrainError(ValueError):
    """A terrain file or argument that cannot be used (the message is one line)."""


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """The paper's environment generator (DESIGN.md §6).

    Attributes:
      rows, cols: grid size (index = row * cols + col; x along columns, y along rows).
      spacing: (e_x, e_y) grid spacing (m).
      base_side: side of a ratio-1 stone (m); side = ratio * base_side.
      stone_height: stone height above the ground (m).
      removed: stones removed per terrain (never start or goal stones).
      xy_jitter: centres move by U(-j, j) * (spacing - side) per axis.
      z_jitter: tops move by U(-z, z) (m).
      start, goal: stone indices of FL, FR, RL, RR.
    """

    rows: int = 5
    cols: int = 7
    spacing: tuple[float, float] = (0.18, 0.14)
    base_side: float = 0.14
    stone_height: float = 0.20
    removed: int = 9
    xy_jitter: float = 0.375
    z_jitter: float = 0.02
    start: tuple[int, int, int, int] = (23, 9, 21, 7)
    goal: tuple[int, int, int, int] = (27, 13, 25, 11)

    @property
    def num_stones(self) -> int:
        return self.rows * self.cols


@struct.dataclass
class Terrain:
    """A stepping-stone field (a pytree; batch it with a leading axis).

    Attributes:
      centers: [S, 3] stone top centres (x, y, z of the top face), world (m).
      sides: [S] side of each square, axis-aligned stone (m).
      present: [S] bool; absent stones are not simulated and cannot be stepped on.
      start: [4] int stone of each foot at the start (FL, FR, RL, RR).
      goal: [4] int stone of each foot at the goal.
      ground: [] ground height (m); stones are boxes from the ground to their top.
    """

    centers: jax.Array
    sides: jax.Array
    present: jax.Array
    start: jax.Array
    goal: jax.Array
    ground: jax.Array

    @property
    def num_stones(self) -> int:
        return self.centers.shape[-2]


def check_ratio(ratio: float) -> float:
    """Returns ``ratio`` as a float or raises a one-line ``TerrainError``."""
    try:
        r = float(ratio)
    except (TypeError, ValueError):
        raise TerrainError(f"stone size ratio must be a number, got {ratio!r}") from None
    if not RATIO_RANGE[0] <= r <= RATIO_RANGE[1]:
        raise TerrainError(f"stone size ratio {r} out of range "
                           f"[{RATIO_RANGE[0]}, {RATIO_RANGE[1]}]")
    return r


def make(key: jax.Array, ratio: float | jax.Array = 0.7,
         config: TerrainConfig = TerrainConfig()) -> Terrain:
    """Generates one terrain (pure JAX: ``jit`` and ``vmap`` over keys and ratios).

    Args:
      key: PRNG key.
      ratio: stone side / ``config.base_side`` (python float or traced scalar).

    Returns:
      A ``Terrain`` with ``config.num_stones`` stones, ``config.removed`` of them absent.
    """
    k_remove, k_xy, k_z = jax.random.split(key, 3)
    n = config.num_stones
    idx = np.arange(n)
    col, row = idx % config.cols, idx // config.cols
    ex, ey = config.spacing
    grid = np.stack([(col - (config.cols - 1) / 2) * ex, (row - (config.rows - 1) / 2) * ey], -1)
    side = jnp.asarray(ratio, jnp.float32) * config.base_side
    slack = jnp.stack([ex - side, ey - side])                               # [2]
    jitter = jax.random.uniform(k_xy, (n, 2), minval=-config.xy_jitter,
                                maxval=config.xy_jitter) * slack
    z = jax.random.uniform(k_z, (n,), minval=-config.z_jitter, maxval=config.z_jitter)
    fixed = np.isin(idx, np.array(config.start + config.goal))
    eligible = idx[~fixed]
    gone = jax.random.choice(k_remove, eligible, (config.removed,), replace=False)
    present = ~jnp.isin(jnp.arange(n), gone)
    centers = jnp.concatenate([grid + jitter, z[:, None]], axis=-1).astype(jnp.float32)
    return Terrain(centers=centers, sides=jnp.full((n,), side, jnp.float32), present=present,
                   start=jnp.asarray(config.start, jnp.int32),
                   goal=jnp.asarray(config.goal, jnp.int32),
                   ground=jnp.asarray(-config.stone_height, jnp.float32))


def from_seed(seed: int, ratio: float = 0.7, config: TerrainConfig = TerrainConfig()) -> Terrain:
    """The terrain of environment ``seed`` (deterministic: same seed, same terrain)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TerrainError(f"seed must be an integer, got {seed!r}")
    return _make_jit(jax.random.key(int(seed)), check_ratio(ratio), config)


@functools.partial(jax.jit, static_argnums=(2,))
def _make_jit(key, ratio, config):
    return make(key, ratio, config)


# --------------------------------------------------------------------------------------------
# JSON files.


def to_json(terrain: Terrain) -> dict[str, Any]:
    """The JSON document of one terrain (floats as float32 values: round trips are exact)."""
    c = np.asarray(terrain.centers, np.float32)
    s = np.asarray(terrain.sides, np.float32)
    return {"schema": SCHEMA,
            "stones": [[float(v) for v in (*c[i], s[i])] for i in range(c.shape[0])],
            "present": [bool(p) for p in np.asarray(terrain.present)],
            "start": [int(i) for i in np.asarray(terrain.start)],
            "goal": [int(i) for i in np.asarray(terrain.goal)],
            "ground": float(np.float32(terrain.ground))}


def from_json(doc: Any, source: str = "terrain") -> Terrain:
    """Validates a JSON document (see the module docstring) and returns its ``Terrain``.

    Raises:
      TerrainError: with a one-line message naming the problem.
    """
    def fail(msg):
        raise TerrainError(f"{source}: {msg}")

    if not isinstance(doc, dict):
        fail("expected a JSON object")
    if doc.get("schema") != SCHEMA:
        fail(f"schema must be {SCHEMA!r}, got {doc.get('schema')!r}")
    unknown = set(doc) - {"schema", "stones", "present", "start", "goal", "ground"}
    if unknown:
        fail(f"unknown field(s) {', '.join(sorted(unknown))}")
    stones = doc.get("stones")
    if not isinstance(stones, list) or not stones:
        fail("'stones' must be a non-empty list of [x, y, z_top, side]")
    for i, st in enumerate(stones):
        if (not isinstance(st, list) or len(st) != 4
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in st)):
            fail(f"stone {i} must be 4 finite numbers [x, y, z_top, side], got {st!r}")
        if st[3] <= 0:
            fail(f"stone {i} has side {st[3]}; sides must be positive")
    n = len(stones)
    present = doc.get("present", [True] * n)
    if (not isinstance(present, list) or len(present) != n
            or not all(isinstance(p, bool) for p in present)):
        fail(f"'present' must be a list of {n} booleans")
    feet = {}
    for name in ("start", "goal"):
        v = doc.get(name)
        if (not isinstance(v, list) or len(v) != 4
                or not all(isinstance(i, int) and not isinstance(i, bool) for i in v)):
            fail(f"'{name}' must be 4 stone indices (FL, FR, RL, RR)")
        for i in v:
            if not 0 <= i < n:
                fail(f"'{name}' stone {i} does not exist ({n} stones)")
            if not present[i]:
                fail(f"'{name}' stone {i} is not present")
        if len(set(v)) != 4:
            fail(f"'{name}' puts two feet on one stone")
        feet[name] = v
    arr = np.asarray(stones, np.float64)
    tops = arr[np.asarray(present), 2]
    ground = doc.get("ground", float(tops.min()) - 0.2)
    if not isinstance(ground, (int, float)) or isinstance(ground, bool) or not math.isfinite(ground):
        fail("'ground' must be a finite number")
    if ground >= tops.min():
        fail(f"'ground' {ground} must lie below every stone top (lowest {tops.min():.3f})")
    return Terrain(centers=jnp.asarray(arr[:, :3], jnp.float32),
                   sides=jnp.asarray(arr[:, 3], jnp.float32),
                   present=jnp.asarray(present, bool),
                   start=jnp.asarray(feet["start"], jnp.int32),
                   goal=jnp.asarray(feet["goal"], jnp.int32),
                   ground=jnp.asarray(ground, jnp.float32))


def save(terrain: Terrain, path: str | Path) -> None:
    """Writes ``terrain`` as JSON (atomically: a temporary file, then a rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(to_json(terrain), indent=1) + "\n")
    tmp.replace(path)


def load(path: str | Path) -> Terrain:
    """Reads a terrain JSON file; ``TerrainError`` (one line) on a missing or bad file."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise TerrainError(f"cannot read terrain file {path}: {e.strerror or e}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise TerrainError(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None
    return from_json(doc, str(path))


# --------------------------------------------------------------------------------------------
# The MJX stone world.


def world_model(robot: Robot, terrain: Terrain, model: mjx.Model | None = None) -> mjx.Model:
    """``model`` (default ``robot.mjx_model``; a plant's ``plant.base_model``) with
    ``terrain``'s stones and ground written in (traceable).

    Args:
      robot: loaded with ``num_stones`` equal to the terrain's stone count.
      terrain: one terrain (``vmap`` this function for a batch).
    """
    ids = robot.ids.stone_geoms
    if len(ids) != terrain.num_stones:
        raise ValueError(f"the robot's scene has {len(ids)} stones, the terrain "
                         f"{terrain.num_stones}; load it with robot.load(num_stones="
                         f"{terrain.num_stones})")
    m = robot.mjx_model if model is None else model
    half_h = 0.5 * (terrain.centers[:, 2] - terrain.ground)                 # [S]
    pos = jnp.concatenate([terrain.centers[:, :2], (terrain.centers[:, 2] - half_h)[:, None]], -1)
    pos = jnp.where(terrain.present[:, None], pos,
                    jnp.asarray([0.0, 0.0, PARK_Z]) - jnp.arange(len(ids))[:, None] *
                    jnp.asarray([0.0, 0.0, 1.0]))
    size = jnp.stack([0.5 * terrain.sides, 0.5 * terrain.sides, half_h], -1)
    geom_pos = m.geom_pos.at[ids].set(pos.astype(m.geom_pos.dtype))
    geom_size = m.geom_size.at[ids].set(size.astype(m.geom_size.dtype))
    rbound = m.geom_rbound.at[ids].set(jnp.linalg.norm(size, axis=-1).astype(m.geom_rbound.dtype))
    if robot.ids.floor_geom >= 0:
        geom_pos = geom_pos.at[robot.ids.floor_geom, 2].set(terrain.ground)
    return m.replace(geom_pos=geom_pos, geom_size=geom_size, geom_rbound=rbound)


def stone_footholds(terrain: Terrain, stones: jax.Array) -> jax.Array:
    """[..., 4] stone indices -> [..., 4, 3] footholds (contact points) at the stone centres."""
    return terrain.centers[stones]


def start_qpos(robot: Robot, terrain: Terrain) -> tuple[jax.Array, jax.Array]:
    """The robot standing with its feet on the start stones' centres (traceable).

    The base sits level above the start stones at the flat-ground settled height; the legs
    come from inverse kinematics.

    Returns:
      qpos [nq], leg joint angles [4, 3] (the hold pose).
    """
    feet = stone_footholds(terrain, terrain.start)                          # [4, 3]
    settled = jnp.asarray(robot_lib.settle_qpos(robot), jnp.float32)
    b = robot.ids.qpos_base
    height = settled[b + 2]
    nominal = jnp.asarray(robot.nominal_feet, jnp.float32)
    base = jnp.concatenate([(feet[:, :2] - nominal[:, :2]).mean(0),
                            feet[:, 2].mean(0, keepdims=True) + height])
    centres = feet + jnp.asarray([0.0, 0.0, robot.foot_radius])
    q, _ = robot_lib.inverse_kinematics(robot.kin, centres - base)
    qpos = settled.at[b:b + 3].set(base).at[b + 3:b + 7].set(jnp.asarray([1.0, 0, 0, 0]))
    qpos = qpos.at[robot.ids.joint_qpos].set(q)
    return qpos, q


# --------------------------------------------------------------------------------------------
# Where contact points lie.


def on_stones(terrain: Terrain, stones: jax.Array, points: jax.Array,
              tolerance: float = 0.01) -> jax.Array:
    """[4] bool: contact point ``points[j]`` [4, 3] lies on the top face of stone ``stones[j]``."""
    c = terrain.centers[stones]
    half = 0.5 * terrain.sides[stones]
    inside = jnp.all(jnp.abs(points[:, :2] - c[:, :2]) <= half[:, None], axis=-1)
    return inside & (points[:, 2] >= c[:, 2] - tolerance) & terrain.present[stones]


def stone_under(terrain: Terrain, points: jax.Array) -> jax.Array:
    """[...] index of the present stone whose top face is nearest (horizontally) to each of
    ``points`` [..., 3]."""
    d = jnp.abs(points[..., None, :2] - terrain.centers[:, :2])              # [..., S, 2]
    gap = jnp.linalg.norm(jnp.maximum(d - 0.5 * terrain.sides[:, None], 0.0), axis=-1)
    return jnp.argmin(jnp.where(terrain.present, gap, jnp.inf), axis=-1)


# --------------------------------------------------------------------------------------------
# A reference plan builder.


def straight_plan(terrain: Terrain, config: TerrainConfig = TerrainConfig()) -> np.ndarray | None:
    """Stone indices [T, 4] walking every foot straight along its row, one column per
    transition, from the start to the goal stones; None when a needed stone is missing.

    Needs the grid layout of ``config`` (generated terrains).
    """
    start = np.asarray(terrain.start)
    goal = np.asarray(terrain.goal)
    present = np.asarray(terrain.present)
    steps = goal - start
    if not (np.all(steps == steps[0]) and steps[0] > 0 and np.all(start % config.cols + steps[0]
                                                                   < config.cols)):
        return None
    plan = np.stack([start + k for k in range(1, int(steps[0]) + 1)])        # [T, 4]
    return plan if present[plan].all() else None
