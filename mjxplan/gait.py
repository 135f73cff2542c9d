"""Gaits: the contact schedule of one transition and the swing-foot trajectories.

One contact-plan transition is one gait period: during cycle ``c`` every foot leaves foothold
``F[c]`` once and lands on ``F[c + 1]``. Within a cycle (phase ``phi`` in [0, 1)) foot ``j`` is

- in stance on ``F[c]``       for ``phi < liftoff[j]``,
- swinging to ``F[c + 1]``    for ``liftoff[j] <= phi < touchdown[j]``,
- in stance on ``F[c + 1]``   for ``phi >= touchdown[j]``,

with ``touchdown[j] = offset[j]`` (or 1 for a zero offset) and
``liftoff[j] = touchdown[j] - (1 - stance_fraction)``. After the last cycle every foot stays in
stance on the last foothold (the settle phase).

Reference gaits (DESIGN.md §4): ``jump`` (pronk: 0.5 s, 0.2 s stance then 0.3 s flight, all
feet together) and ``trot`` (0.75 s, stance 0.7, FL+RR and FR+RL half a period apart).

Shape legend: ``K`` time samples, ``4`` feet, ``3`` xyz.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Gait:
    """A periodic gait. Static (hashable): gaits are Python constants, not traced values.

    Attributes:
      name: "jump" or "trot".
      period: seconds per transition.
      stance_fraction: fraction of the period each foot is on the ground.
      offsets: per-foot phase offsets (FL, FR, RL, RR) in [0, 1): where each foot's cycle starts.
      step_height: swing apex above the straight line between footholds (m).
    """

    name: str
    period: float
    stance_fraction: float
    offsets: tuple[float, float, float, float]
    step_height: float

    def __post_init__(self):
        if not 0.0 < self.stance_fraction < 1.0:
            raise ValueError("stance_fraction must be in (0, 1)")
        if self.period <= 0:
            raise ValueError("period must be positive")
        if any(not 0.0 <= o < 1.0 for o in self.offsets) or len(self.offsets) != 4:
            raise ValueError("offsets must be four phases in [0, 1)")
        if np.any(self.liftoff < -1e-9):
            raise ValueError("each foot's swing must fit inside one cycle (offset 0 or "
                             ">= 1 - stance_fraction)")

    @property
    def touchdown(self) -> np.ndarray:
        """[4] phase at which each foot lands on its next foothold, in (0, 1]."""
        return np.array([o if o > 0 else 1.0 for o in self.offsets])

    @property
    def liftoff(self) -> np.ndarray:
        """[4] phase at which each foot leaves its current foothold."""
        return self.touchdown - (1.0 - self.stance_fraction)

    @property
    def swing_duration(self) -> float:
        return (1.0 - self.stance_fraction) * self.period

    @property
    def has_flight(self) -> bool:
        """True when all feet swing together (a flight phase: the jump)."""
        return bool(np.ptp(self.liftoff) < 1e-9)

    @property
    def support_anchor(self) -> float:
        """Time into the cycle (s) at the middle of the first all-feet-down window."""
        return 0.5 * float(self.liftoff.min()) * self.period


JUMP = Gait("jump", period=0.5, stance_fraction=0.4, offsets=(0.0, 0.0, 0.0, 0.0),
            step_height=0.055)
TROT = Gait("trot", period=0.75, stance_fraction=0.7, offsets=(0.0, 0.5, 0.5, 0.0),
            step_height=0.055)
GAITS: dict[str, Gait] = {g.name: g for g in (JUMP, TROT)}


def get(name: str) -> Gait:
    """The gait called ``name``; a ValueError names the known ones."""
    try:
        return GAITS[name]
    except KeyError:
        raise ValueError(f"unknown gait {name!r}; expected one of {', '.join(GAITS)}") from None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FootPhase:
    """Where each foot is in the schedule at some times. Arrays are ``[..., 4]``.

    Attributes:
      cycle: index of the cycle (transition) the time falls in, clipped to [0, T].
      in_stance: True when the foot is scheduled on the ground.
      foothold: index into the foothold sequence ``F`` [T + 1] of the foothold the foot stands
        on (stance) or flies to (swing).
      swing_progress: in [0, 1] during swing (0 at lift-off, 1 at touch-down), else 0 or 1.
    """

    cycle: jax.Array
    in_stance: jax.Array
    foothold: jax.Array
    swing_progress: jax.Array


def foot_phase(gait: Gait, t: jax.Array, num_transitions: int | jax.Array) -> FootPhase:
    """The schedule at times ``t`` (s since the plan started) of a plan of T transitions.

    Args:
      gait: the gait.
      t: [...] times; negative times count as before the first cycle (stance on ``F[0]``).
      num_transitions: T; times at or past ``T * period`` are in the settle phase.

    Returns:
      ``FootPhase`` with ``[..., 4]`` arrays.
    """
    t = jnp.asarray(t)[..., None]
    c_float = jnp.floor(t / gait.period)
    phi = t / gait.period - c_float
    c = c_float.astype(jnp.int32)
    lo = jnp.asarray(gait.liftoff, t.dtype)
    td = jnp.asarray(gait.touchdown, t.dtype)
    before_liftoff = phi < lo
    after_touchdown = phi >= td
    swinging = ~before_liftoff & ~after_touchdown
    foothold = jnp.where(before_liftoff, c, c + 1)
    progress = jnp.where(swinging, (phi - lo) / (td - lo), jnp.where(after_touchdown, 1.0, 0.0))
    # Before the plan and after its last cycle: stance.
    active = (t >= 0.0) & (c < num_transitions)
    foothold = jnp.where(t < 0.0, 0, jnp.where(active, foothold, num_transitions))
    in_stance = ~(swinging & active)
    progress = jnp.where(active, progress, jnp.where(t < 0.0, 0.0, 1.0))
    cycle = jnp.clip(c, 0, num_transitions) * jnp.ones_like(foothold)
    return FootPhase(cycle=cycle, in_stance=in_stance, foothold=foothold.astype(jnp.int32),
                     swing_progress=progress)


def stance_fraction_in(gait: Gait, t0: jax.Array, dt: float, num_transitions: int | jax.Array,
                       samples: int = 6) -> jax.Array:
    """Fraction of ``[t0, t0 + dt)`` each foot spends in scheduled stance (midpoint samples).

    Args:
      t0: [...] window starts.

    Returns:
      [..., 4] values in [0, 1].
    """
    offs = (jnp.arange(samples) + 0.5) / samples * dt
    ph = foot_phase(gait, jnp.asarray(t0)[..., None] + offs, num_transitions)
    return ph.in_stance.astype(jnp.float32).mean(axis=-2)


def smoothstep(s: jax.Array) -> jax.Array:
    """Minimum-jerk profile on [0, 1]: zero velocity and acceleration at both ends."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def swing_trajectory(start: jax.Array, end: jax.Array, s: jax.Array, duration: float,
                     height: float, start_velocity: jax.Array | None = None
                     ) -> tuple[jax.Array, jax.Array]:
    """Foot position and velocity along a swing from ``start`` to ``end``.

    Horizontal and vertical travel follow a minimum-jerk profile; a ``height`` * sin^2(pi s)
    bump lifts the foot above the straight line. Zero velocity at the end; at the start zero,
    or ``start_velocity`` (a decaying ``v0 T s (1 - s)^2`` term is added).

    Args:
      start, end: [..., 3] lift-off and touch-down points.
      s: [...] progress in [0, 1].
      duration: swing duration T (s), to turn d/ds into d/dt.
      height: apex of the bump (m).
      start_velocity: [..., 3] velocity at s = 0, or None for zero.

    Returns:
      position [..., 3], velocity [..., 3].
    """
    s = jnp.clip(s, 0.0, 1.0)[..., None]
    if start_velocity is not None:
        pos, vel = swing_trajectory(start, end, s[..., 0], duration, height)
        decay, ddecay = s * (1.0 - s) ** 2, (1.0 - s) * (1.0 - 3.0 * s)
        return pos + start_velocity * duration * decay, vel + start_velocity * ddecay
    blend = smoothstep(s)
    dblend = 30.0 * s**2 * (1.0 - s) ** 2
    bump = height * jnp.sin(jnp.pi * s) ** 2
    dbump = height * jnp.pi * jnp.sin(2.0 * jnp.pi * s)
    up = jnp.array([0.0, 0.0, 1.0], dtype=start.dtype)
    pos = start + (end - start) * blend + bump * up
    vel = ((end - start) * dblend + dbump * up) / duration
    return pos, vel
