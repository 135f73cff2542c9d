"""Batched verification of contact plans on stepping stones in MJX (DESIGN.md §5).

``verify_one`` rolls one whole plan out from the robot standing on the start stones of a
terrain and applies the plan success test (``plan_outcome``):

- every transition succeeds (``rollout.transition_outcome``: no collision of a non-foot geom
  with ground or stones, no fall (tilt over 0.5 rad, base too low), no NaN, every foot within
  ``e_max`` of its target in 3-D, so a foot that drops off a stone fails, and no foot slipping
  more than 2 cm on its stone);
- every foot lands on the top face of its target's stone;
- the goal is held (``on_goal``): the last transition's touch-downs lie on the goal stones'
  top faces, the feet moved less than ``settle_slip`` from there to the end of the settle
  period, and at ``goal_checks`` (3) consecutive checks one gait period apart, the ends of the
  settle cycles after the last transition, the robot stands: no collision, fall or NaN since
  the last transition, and every foot's contact point on its goal stone's top face. Hence
  the rollout's ``settle_cycles`` must be at least ``goal_checks``: verification rollouts run
  3 settle cycles (1.5 s for the jump, 2.25 s for the trot) where they ran 1, two gait periods
  more per plan: a 4-transition straight plan simulates 1 900 physics steps instead of 1 400
  (jump; trot 2 775 instead of 2 025, with the 0.3 s start hold), +36 %; measured on the
  2-core CPU (4 such plans in one call, jump, ideal plant): 1.09 -> 1.45 s (+33 %).

Robust verification (``verification_plants``, ``robust``): a candidate is rolled out on K plants
in the same batched call, the nominal plant (or the ideal one, K = 1 only) and K - 1 samples of
``plant.PlantRanges``, and passes when at least ``quorum`` of them succeed (default
``default_quorum``: three quarters of K, rounded up); a candidate then stands for a plan that
works on most robots the controller does not know exactly. The planner also requires the
first plant (``require_first``; not when it is a randomized sample itself): with the quorum
alone, 4 of the 82 plans found at K = 8, quorum 6 (jump, 7 cm, paper envelope, seeds 0-99)
failed on the nominal plant, the one a plan's record reports, with contact errors of 9-19 cm. Why not all K: the randomized
plants reach a 0.9 kg payload with foot friction 0.55, and on the CPU (jump, 7 cm stones,
paper envelope, seeds 0-3) no search found a plan that passed all 8 plants within 8
candidates, and of the 17 plans found on the nominal plant alone (seeds 0-19) one passed all 8
plants, 7 at least 6 (5.2 on average); a quorum of 6 of 8 finds plans (README, results).

Why a plan failed (``failure_cause``): the first rule of the plan success test it broke, as
an index into ``CAUSES``, and the transition where it broke, derived from the ``Verification``'s
fields alone (jit- and vmap-able); ``robust`` keeps it per plant (``plant_cause``,
``plant_transition``) when given the settings, so a search can count why it rejected its
candidates (``search.SearchResult.rejection_causes``).

``make_verify_fn`` builds the jitted, vmapped batch of it (plans on one terrain, or one terrain
per plan); callers that verify many times (the planner, the benchmarks) build it once and keep
it. ``verify`` is the one-call convenience: it builds and compiles a fresh function each call.

Shape legend: ``B`` batch, ``T`` transitions, ``4`` feet (FL, FR, RL, RR).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import controller as ctrl
from mjxplan import plant as plant_lib
from mjxplan import rollout as rollout_lib
from mjxplan import terrain as terrain_lib
from mjxplan.robot import Robot
from mjxplan.terrain import Terrain


@dataclasses.dataclass(frozen=True)
class VerifyConfig:
    """Static settings of ``verify``.

    Attributes:
      rollout: rollout settings (gait, controller; ``settle_cycles`` >= ``goal_checks`` is
        the settle period).
      hold_seconds: joint-PD hold on the start stones before the plan starts.
      settle_slip: largest horizontal foot motion (m) on a goal stone from touch-down to the
        end of the settle period (the rollout's ``max_slip`` rule fails the last transition
        at the same 2 cm).
      top_tolerance: a foot rests on a stone when its contact point is within the top face
        and no lower than this below the top (m).
      goal_checks: the goal is held at this many consecutive checks one gait period apart
        (the ends of the first ``goal_checks`` settle cycles).
    """

    rollout: rollout_lib.RolloutConfig
    hold_seconds: float = 0.3
    settle_slip: float = 0.02
    top_tolerance: float = 0.01
    goal_checks: int = 3

    def __post_init__(self):
        if self.goal_checks < 1 or self.rollout.settle_cycles < self.goal_checks:
            raise ValueError(f"verification needs settle_cycles >= goal_checks >= 1 (the goal "
                             f"is checked at the end of each settle cycle); got settle_cycles "
                             f"{self.rollout.settle_cycles}, goal_checks {self.goal_checks}")


#: Settle cycles of verification rollouts: one per goal check.
GOAL_CHECKS = 3


def default_verify_config(gait: str) -> VerifyConfig:
    """The verification settings of ``gait`` ("jump" or "trot"): ``GOAL_CHECKS`` settle
    cycles, one goal check at the end of each."""
    return VerifyConfig(rollout=rollout_lib.default_rollout_config(
        gait, settle_cycles=GOAL_CHECKS), goal_checks=GOAL_CHECKS)


@struct.dataclass
class Verification:
    """The outcome of one verified plan (leading ``[B]`` when batched).

    Attributes:
      success: [] plan success (every transition succeeds, every foot lands on the stone of
        its target, and the feet rest on the goal).
      landed: [T] every foot's achieved contact lies on the top face of its target's stone.
      on_goal: [] the goal is held: the four feet land on the goal stones and rest there at
        the ``goal_checks`` checks after the last transition (see the module docstring).
      contact_error: [] mean horizontal target-to-achieved distance over the plan (m).
      transitions: the per-transition records (``rollout.Transitions`` [T]).
      plant_success: [] the fraction of the plants the plan was verified on that it
        succeeded on (``robust``; 1 or 0 for one plant).
      plant_cause: [k] int32 ``failure_cause`` code of the plan on each of its k plants
        (``robust`` with the settings, else None).
      plant_transition: [k] int32 the transition where that rule first broke, -1 where none
        did (``failure_cause``; with ``plant_cause``, else None).
    """

    success: jax.Array
    landed: jax.Array
    on_goal: jax.Array
    contact_error: jax.Array
    transitions: rollout_lib.Transitions
    plant_success: jax.Array | None = None
    plant_cause: jax.Array | None = None
    plant_transition: jax.Array | None = None


def verify_one(robot: Robot, config: VerifyConfig, params: ctrl.ControllerParams,
               terrain: Terrain, plan: jax.Array,
               residual_fn: rollout_lib.ResidualFn | None = None,
               num_transitions: int | jax.Array | None = None,
               plant: plant_lib.Plant | None = None,
               key: jax.Array | None = None) -> Verification:
    """Verifies one plan [T, 4, 3] (footholds, world contact points) on one terrain.

    ``num_transitions`` (default T, may be traced): only the plan's first n transitions are
    executed and judged, then the settle period; the skipped cycles cost nothing when n is
    shared by a batch (see ``rollout.rollout``). ``plant``: the simulated robot (default
    ``plant.ideal``); ``key``: its sensing noise.
    """
    with jax.default_matmul_precision("highest"):      # see rollout.rollout
        return _verify_one(robot, config, params, terrain, plan, residual_fn, num_transitions,
                           plant, key)


def _verify_one(robot, config, params, terrain, plan, residual_fn,
                num_transitions, plant, key) -> Verification:
    m = terrain_lib.world_model(robot, terrain, plant_lib.base_model(robot, plant))
    if plant is not None and not plant.exact:
        m = plant_lib.scene_model(robot, plant, m)         # the start hold on the plant too
    qpos, q_hold = terrain_lib.start_qpos(robot, terrain)
    d = rollout_lib.init_data(robot, qpos, model=m)
    steps = int(round(config.hold_seconds / config.rollout.controller.physics_dt))
    d, _ = rollout_lib.pd_hold(robot, d, steps, q_ref=q_hold, model=m)
    tr = rollout_lib.rollout(robot, config.rollout, params, plan, qpos=d.qpos, qvel=d.qvel,
                             residual_fn=residual_fn, model=m, num_transitions=num_transitions,
                             plant=plant, key=key)
    return plan_outcome(config, terrain, tr)


def goal_held(config: VerifyConfig, terrain: Terrain, settle_feet: jax.Array,
              settle_ok: jax.Array) -> jax.Array:
    """[] bool: the robot stands on the goal at the ``config.goal_checks`` checks after the
    last transition: at check k (the end of settle cycle k) every foot's contact point
    ``settle_feet[k]`` [4, 3] lies on its goal stone's top face, and settle cycles 1..k had no
    collision, fall or NaN (``settle_ok`` [S])."""
    k = config.goal_checks
    if settle_feet.shape[0] < k:
        raise ValueError(f"{settle_feet.shape[0]} settle records for {k} goal checks")
    on = jax.vmap(lambda p: jnp.all(terrain_lib.on_stones(terrain, terrain.goal, p,
                                                          config.top_tolerance)))(
        settle_feet[:k])
    standing = jnp.cumsum(~settle_ok[:k]) == 0                        # clean so far
    return jnp.all(on & standing)


def plan_outcome(config: VerifyConfig, terrain: Terrain,
                 tr: rollout_lib.Transitions) -> Verification:
    """The plan success test of the module docstring on one rollout's records ``tr`` [T]
    (``tr.active`` marks the executed transitions; the settle records follow the last)."""
    if tr.settle_feet is None or tr.settle_ok is None:
        raise ValueError("the goal-held test needs the rollout's settle records "
                         "(Transitions.settle_feet, settle_ok)")
    last = jnp.sum(tr.active) - 1
    touched = (jnp.all(terrain_lib.on_stones(terrain, terrain.goal, tr.achieved[last],
                                             config.top_tolerance))
               & jnp.all(tr.slip[last] <= config.settle_slip))
    on_goal = touched & goal_held(config, terrain, tr.settle_feet, tr.settle_ok)
    target_stone = terrain_lib.stone_under(terrain, tr.targets)              # [T, 4]
    landed = jax.vmap(lambda s, p: jnp.all(terrain_lib.on_stones(terrain, s, p,
                                                                 config.top_tolerance)))(
        target_stone, tr.achieved)
    success = jnp.all((tr.success & landed) | ~tr.active) & on_goal
    return Verification(success=success, landed=landed, on_goal=on_goal,
                        contact_error=(tr.contact_error.mean(-1) * tr.active).sum()
                        / jnp.maximum(tr.active.sum(), 1), transitions=tr,
                        plant_success=success.astype(jnp.float32))


#: ``failure_cause``'s codes: index i names code i. In rule order: a transition's own rules
#: (``rollout.transition_outcome``; "contact_error": a foot farther than ``e_max`` from its
#: target in 3-D; "slip": a foot slipping more than ``max_slip``), then "off_top" (a foot not on
#: the top face of its target's stone, ``Verification.landed``), then after the last transition
#: "settle" (a collision, fall or NaN during the settle cycles) and "goal_not_held"; "other" is
#: a failure none of them explains.
CAUSES = ("ok", "collision", "fall", "nonfinite", "contact_error", "slip", "off_top", "settle",
          "goal_not_held", "other")
_CODE = {name: i for i, name in enumerate(CAUSES)}


def failure_cause(config: VerifyConfig, v: Verification) -> tuple[jax.Array, jax.Array]:
    """The first rule of the plan success test (``plan_outcome``) that ``v`` broke and where.

    Pure and traceable (jit, vmap); ``v`` is one plant's outcome of one plan, or a batch of
    them with leading dims ``[...]`` (``plan_outcome`` / ``make_verify_fn`` output, not
    ``robust``'s verdicts, whose ``success`` is the quorum's; ``robust`` calls this on the
    per-plant runs itself). Needs ``v.transitions`` with its settle records.

    The transitions are scanned in order; at the first executed transition t that breaks a
    rule, the code is the first of, in this order: "collision", "fall", "nonfinite" (during
    its cycle; a fall or NaN persists, so t is where it began), "contact_error" (a foot's
    achieved contact farther than ``config.rollout.e_max`` from its target in 3-D, recomputed
    from ``achieved`` and ``targets``; the stored ``contact_error`` is horizontal), "slip" (a
    foot moving more than ``config.rollout.max_slip`` from touch-down to its next lift-off, for
    the last transition to the end of the settle period), "off_top" (``~landed[t]``). Several
    rules may hold at t; only the first is reported. When no transition breaks one:
    "settle" when a settle cycle was not clean (``transitions.settle_ok``: which of collision,
    fall or NaN cannot be told apart from the stored fields, so they share one code; the
    rollout fails the last transition for it), else "goal_not_held" (``~on_goal``: a foot left
    its goal stone's top face during the settle checks, or the last footholds are not the
    goal). "other" is a failed ``success`` that no rule above explains: a non-finite plan
    target (the rollout's ``bad_plan``; the records hold the sanitized targets, so it cannot
    be seen) or a threshold comparison that came out the other way at the last ulp; its
    transition is the first executed one with ``~transitions.success``, else -1.

    By construction the code is 0 ("ok") exactly where ``v.success``.

    Returns:
      (cause [...] int32, an index into ``CAUSES``; transition [...] int32, the first failing
      transition, -1 when ok or for "settle" and "goal_not_held").
    """
    tr, rc = v.transitions, config.rollout
    if tr is None or tr.settle_ok is None:
        raise ValueError("failure_cause needs the per-plant transitions with their settle "
                         "records (Verification.transitions.settle_ok)")
    err_3d = jnp.linalg.norm(tr.achieved - tr.targets, axis=-1)                # [..., T, 4]
    rules = jnp.stack([tr.collision, tr.fallen, tr.nonfinite,
                       jnp.any(err_3d > rc.e_max, axis=-1),
                       jnp.any(tr.slip > rc.max_slip, axis=-1), ~v.landed], axis=-1)
    rules = rules & tr.active[..., None]                                       # [..., T, 6]
    broken = rules.any(-1)                                                     # [..., T]
    t_first = jnp.argmax(broken, axis=-1)                                      # [...]
    at_t = jnp.take_along_axis(rules, t_first[..., None, None], axis=-2)[..., 0, :]
    rule_code = jnp.argmax(at_t, axis=-1) + _CODE["collision"]   # the 6 rules' codes in order
    settle_bad = ~jnp.all(tr.settle_ok, axis=-1)
    unexplained = tr.active & ~tr.success
    code = jnp.where(broken.any(-1), rule_code,
                     jnp.where(settle_bad, _CODE["settle"],
                               jnp.where(~v.on_goal, _CODE["goal_not_held"], _CODE["other"])))
    where = jnp.where(broken.any(-1), t_first,
                      jnp.where(settle_bad | ~v.on_goal, -1,
                                jnp.where(unexplained.any(-1),
                                          jnp.argmax(unexplained, axis=-1), -1)))
    ok = jnp.asarray(v.success, bool)
    return (jnp.where(ok, _CODE["ok"], code).astype(jnp.int32),
            jnp.where(ok, -1, where).astype(jnp.int32))


#: The default quorum's share of the plants (``default_quorum``).
QUORUM_FRACTION = 0.75


def default_quorum(k: int) -> int:
    """The plants of ``k`` a candidate must pass by default: ``ceil(QUORUM_FRACTION * k)``
    (1 of 1, 6 of 8, 12 of 16)."""
    return max(1, math.ceil(QUORUM_FRACTION * k))


def check_plants(first: str, k: int, quorum: int | None) -> int:
    """The quorum of robust verification on ``k`` plants (``quorum`` None:
    ``default_quorum(k)``), after checking the setting; a one-line ValueError where it cannot
    be used."""
    plant_lib.check_kind(first)
    if k < 1:
        raise ValueError(f"verification needs at least one plant, got {k}")
    quorum = default_quorum(k) if quorum is None else quorum
    if not 1 <= quorum <= k:
        raise ValueError(f"the plant quorum must be between 1 and the {k} plants, got {quorum}")
    if first == "ideal" and k > 1:
        raise ValueError("the ideal plant is the controller's own model and is verified alone "
                         "(plants 1); robust verification starts from the nominal plant")
    return quorum


def verification_plants(robot: Robot, k: int, first: str = "nominal", seed: int = 0,
                        ranges: plant_lib.PlantRanges = plant_lib.PlantRanges()
                        ) -> tuple[plant_lib.Plant, jax.Array]:
    """The ``k`` plants every candidate is verified on, and their sensing-noise keys [k]:
    ``first`` (``nominal``, ``ideal`` for k = 1, or ``randomized``: a sample too) and k - 1
    samples of ``ranges``, from ``seed`` (the same plants for every candidate)."""
    check_plants(first, k, None)
    key_plants, key_noise = jax.random.split(jax.random.key(seed))
    many = plant_lib.batch("randomized", robot, key_plants, k, ranges)
    if first != "randomized":
        one = plant_lib.batch(first, robot, key_plants, 1)
        many = one if k == 1 else jax.tree.map(
            lambda a, b: jnp.concatenate([a, b[1:]]), one, many)
    return many, jax.random.split(key_noise, k)


def robust(v: Verification, k: int, quorum: int | None = None,
           require_first: bool = False, config: VerifyConfig | None = None) -> Verification:
    """Candidates' verdicts over their plants: ``v`` [C * k] holds candidate c's run on plant
    j at ``c * k + j``; the result [C] passes where at least ``quorum`` (default
    ``default_quorum(k)``) plants succeed, and with ``require_first`` the first plant among
    them; ``plant_success`` the fraction that did and every other field (records, contact
    error) from the first plant's run. With ``config`` (the settings ``v`` was verified
    under), also ``plant_cause`` and ``plant_transition`` [C, k]: ``failure_cause`` of each
    run (it decides nothing)."""
    quorum = default_quorum(k) if quorum is None else quorum
    ok = v.success.reshape(-1, k)
    causes = {}
    if config is not None:
        cause, where = failure_cause(config, v)
        causes = dict(plant_cause=cause.reshape(-1, k), plant_transition=where.reshape(-1, k))
    first = jax.tree.map(lambda x: x.reshape((-1, k) + x.shape[1:])[:, 0], v)
    passed = ok.sum(-1) >= quorum
    return first.replace(success=passed & ok[:, 0] if require_first else passed,
                         plant_success=ok.astype(jnp.float32).mean(-1), **causes)


#: ``fn(params, terrain or terrains [B], plans [B, T, 4, 3], num_transitions [] int32,
#: plant=None (one, or [B]), keys=None ([B] PRNG keys))``.
VerifyFn = Callable[..., Verification]


def split_across(devices: Sequence[jax.Device], batch_fn: Callable,
                 batched: Sequence[bool]) -> Callable:
    """``batch_fn`` with the leading axis of its ``batched`` arguments split across
    ``devices``, each device running its share of the batch on its own (``jax.shard_map``
    over a one-axis mesh: the rows are independent, so nothing crosses devices while they
    run). B need not divide by the devices: the batch is padded with copies of its last row,
    and the outputs [B] are cut back (gathered once, at the end). The arguments must live on
    those devices (``replicated``), or be host arrays.

    Meant for the host's CPU cores as devices (``jax_num_cpu_devices``): XLA runs a CPU
    device's program on one core, so a batch of a few rollouts uses one core unless split.
    """
    devices = list(devices)
    spec = jax.sharding.PartitionSpec
    specs = tuple(spec("plans") if b else spec() for b in batched)
    sharded = jax.shard_map(batch_fn, mesh=_plans_mesh(devices), in_specs=specs,
                            out_specs=spec("plans"), check_vma=False)

    def fn(*args):
        size = next(jax.tree.leaves(a)[0].shape[0] for a, b in zip(args, batched) if b)
        pad = -size % len(devices)
        grow = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])
        args = [jax.tree.map(grow, a) if b and pad else a for a, b in zip(args, batched)]
        return jax.tree.map(lambda x: x[:size], sharded(*args))

    return fn


def _plans_mesh(devices: Sequence[jax.Device]) -> jax.sharding.Mesh:
    """The one-axis mesh ("plans") ``split_across`` splits a batch over."""
    return jax.sharding.Mesh(np.asarray(list(devices)), ("plans",))


def replicated(devices: Sequence[jax.Device] | None, tree):
    """``tree``'s arrays copied onto every one of ``devices`` (the inputs of a
    ``split_across`` function compiled for them); devices None: onto the default device."""
    if devices is None:
        return jax.device_put(tree)
    return jax.device_put(tree, jax.sharding.NamedSharding(_plans_mesh(devices),
                                                           jax.sharding.PartitionSpec()))


def host_devices(n: int) -> list[jax.Device] | None:
    """The first ``n`` of this process's CPU devices to split verification across
    (``split_across``), None for n = 0 (the default device); a one-line ValueError when the
    process has fewer, or when an accelerator is the default device: beside one (an H200,
    jax 0.11.2, 16 CPU devices) a split call crashed the process with a segmentation fault
    on 2026-12-25, so there the host's cores are used only with ``JAX_PLATFORMS=cpu`` (2 of
    them ran there)."""
    if n == 0:
        return None
    if jax.default_backend() != "cpu":
        raise ValueError(f"verification on the host's CPU cores (verify_cores {n}) is not "
                         f"supported beside a {jax.default_backend()} backend (it crashed in "
                         "testing); run with JAX_PLATFORMS=cpu, or verify_cores 0")
    cpus = jax.local_devices(backend="cpu")
    if len(cpus) < n:
        raise ValueError(f"verification on {n} CPU cores needs as many CPU devices; this "
                         f"process has {len(cpus)} (jax_num_cpu_devices)")
    return cpus[:n]


def make_verify_fn(robot: Robot, config: VerifyConfig,
                   residual_fn: rollout_lib.ResidualFn | None = None,
                   batched_terrain: bool = False, batched_plant: bool = False,
                   devices: Sequence[jax.Device] | None = None) -> VerifyFn:
    """The jitted, vmapped ``verify_one`` over a batch of plans.

    Args:
      robot: loaded with the terrains' stone count (``robot.load(num_stones=S)``).
      config: verification settings (static).
      residual_fn: learned target adjustment inside the rollout, or None.
      batched_terrain: the terrain argument carries a leading ``[B]`` axis (one terrain per
        plan) instead of one terrain shared by the batch.
      batched_plant: the plant argument carries a leading ``[B]`` axis (one plant per plan).
      devices: more than one: the batch is split across them (``split_across``; give the
        arguments ``replicated`` on them); None or one: the batch runs where its inputs are.

    Returns:
      ``fn(params, terrain(s), plans [B, T, 4, 3], num_transitions, plant=None, keys=None)``:
      ``num_transitions`` is an int32 scalar shared by the batch (one compilation serves every
      n); ``plant`` the simulated robot(s) (None: the ideal plant); ``keys`` [B] the sensing
      noise's PRNG keys (None: fixed ones). Keep the function to reuse its compilation;
      ``.lower(...).compile()`` compiles ahead of time.
    """
    one = functools.partial(verify_one, robot, config, residual_fn=residual_fn)
    batch = jax.vmap(lambda prm, t, p, n, plant, key: one(prm, t, p, num_transitions=n,
                                                          plant=plant, key=key),
                     in_axes=(None, 0 if batched_terrain else None, 0, None,
                              0 if batched_plant else None, 0))
    if devices is not None and len(devices) > 1:
        batch = split_across(devices, batch, (False, batched_terrain, True, False,
                                              batched_plant, True))

    def fn(params, terrain, plans, num_transitions, plant=None, keys=None):
        if keys is None:
            keys = jax.random.split(jax.random.key(0), plans.shape[0])
        return batch(params, terrain, plans, num_transitions, plant, keys)

    return jax.jit(fn)


def make_robust_verify_fn(robot: Robot, config: VerifyConfig, k: int, quorum: int | None = None,
                          residual_fn: rollout_lib.ResidualFn | None = None,
                          batched_terrain: bool = False,
                          require_first: bool = False,
                          devices: Sequence[jax.Device] | None = None) -> VerifyFn:
    """The jitted robust verification of candidates on ``k`` plants each (``robust``).

    Returns:
      ``fn(params, terrain(s), plans [C, T, 4, 3], num_transitions, plants [k], keys [k])``
      -> ``Verification`` [C]: every candidate rolled out on every plant (one batch of
      C * k), passing where ``quorum`` (default ``default_quorum(k)``) succeed, the first
      plant among them with ``require_first``, with each run's ``failure_cause``
      (``plant_cause``, ``plant_transition`` [C, k]). ``plants``, ``keys``: e.g.
      ``verification_plants``. ``devices``: the C * k rollouts split across them
      (``make_verify_fn``).
    """
    fn = make_verify_fn(robot, config, residual_fn, batched_terrain, batched_plant=True,
                        devices=devices)

    def robust_fn(params, terrain, plans, num_transitions, plants, keys):
        c = plans.shape[0]                                  # candidate i on plant j: i * k + j
        tile = lambda x: jnp.tile(x, (c,) + (1,) * (x.ndim - 1))
        rep = lambda x: jnp.repeat(x, k, axis=0)
        t = jax.tree.map(rep, terrain) if batched_terrain else terrain
        v = fn(params, t, rep(plans), num_transitions, jax.tree.map(tile, plants), tile(keys))
        return robust(v, k, quorum, require_first, config)

    return jax.jit(robust_fn)


def verify(robot: Robot, terrain: Terrain, plans: jax.Array, config: VerifyConfig,
           params: ctrl.ControllerParams | None = None,
           residual_fn: rollout_lib.ResidualFn | None = None,
           num_transitions: int | None = None, plant: plant_lib.Plant | None = None,
           keys: jax.Array | None = None) -> Verification:
    """Batched verification: ``plans`` [B, T, 4, 3] on one terrain or on terrains [B], on
    one plant (default ideal) or plants [B] (``plant.sample`` vmapped over keys).

    One call, compiled anew each time (``make_verify_fn`` keeps a compiled function for
    repeated calls; with the CLI's persistent compilation cache a repeat costs the tracing).

    Args:
      num_transitions: execute only the first n transitions of every plan (the cycles past
        n + settle are skipped). Default: all T.

    Returns:
      ``Verification`` with leading axis B.
    """
    params = ctrl.default_params(robot) if params is None else params
    fn = make_verify_fn(robot, config, residual_fn, batched_terrain=terrain.centers.ndim == 3,
                        batched_plant=plant is not None and plant.damping.ndim == 3)
    plans = jnp.asarray(plans, jnp.float32)
    n = plans.shape[1] if num_transitions is None else num_transitions
    return fn(params, terrain, plans, jnp.asarray(n, jnp.int32), plant, keys)
