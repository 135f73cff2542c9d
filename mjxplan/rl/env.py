"""A stepping-stone environment for a PPO policy on our Go2, plant and terrains (issue 24).

``SteppingStones`` is a ``brax.envs.base.Env``: ``reset(rng) -> State`` and ``step(state,
action) -> State`` are pure functions of one environment (``jit`` them; ``vmap`` them, or wrap
the env with ``rl.wrappers.wrap_for_training`` as brax's ``ppo.train(wrap_env_fn=...)``
does). It is the baseline of the paper's Fig. 3 (a policy trained as in Zhang et al. 2023,
*Learning agile locomotion on risky terrains*), built on the same pieces the planner is
verified with:

- **Robot and scene**: ``robot.load(num_stones=S)``; each episode's terrain is written into
  the model's per-world fields (``terrain.world_model``), so one compiled step serves every
  terrain of a batch.
- **Plant** (DESIGN.md §3b): each episode draws its own plant (``EnvConfig.plant``:
  ``randomized``, the default for training: ``plant.sample``; ``nominal``, the evaluation's;
  ``ideal``), written into the scene by ``plant.scene_model``; the policy's torques reach the
  joints through ``plant.actuate`` (actuation delay, torque limits and the motor speed
  envelope) and the policy observes ``plant.sense``'s noisy state.
- **Terrain**: each episode draws a terrain from ``terrain.make(key, ratio)``; the robot starts
  standing on the start stones (``terrain.start_qpos``, at rest, no PD hold). The curriculum
  parameters are ``EnvConfig.ratio`` (stone size) and ``EnvConfig.layout``: ``flat`` (the
  stones tile the field, level and 0.18 m square whatever the ratio, with one more column
  behind the start: flat ground with the stones' seams, a walking stage before any gap),
  ``level`` (the flat layout's field, its stones ``ratio`` x 0.18 m: level gaps that grow as
  the ratio falls, a stage between the two), ``everywhere`` (no stone removed, Zhang et
  al.'s pre-training) or ``experiments`` (the sweep's layout: 9 stones removed). They are static: a curriculum stage is a training run
  on the same checkpoint directory with other values (``mjxplan.rl.train``); within a stage,
  ``ratio_min`` > 0 draws each episode's ratio from U(ratio_min, ratio).

Observations ``[O]`` (``observation_size``; Zhang et al.'s proprioception plus the terrain
around the robot, here the nearest stones rather than a height scan, since our terrain *is* a
list of stones), all from the measured (noisy) state, positions in the base frame:

    joint angles - home pose [12], the episode's standing pose - home pose [12], joint speeds
    x 0.1 [12], gravity direction [3], base angular velocity x 0.25 [3], base linear
    velocity [3], previous action [12], the K = ``num_stones_obs`` present stones nearest the
    base: top centre (x, y, z) and side [K, 4], the four goal stones' top centres [4, 3]; with
    a gait clock (``gait_period`` > 0) also its phase, (sin, cos) of 2 pi phase [2].

Actions ``[12]`` in [-1, 1] (brax's tanh-normal policy): joint position targets ``q_stand +
action_scale * action``, tracked by a joint PD (``kp``, ``kd``) at every physics step on the
joints' true angles and speeds (the Go2's PD runs in its motor drivers on the encoders), the
torques clipped to the plant's torque limits and then by ``plant.actuate`` (delay, speed
envelope). ``control_dt`` / the physics step physics steps per action (10: 50 Hz).
``q_stand`` is the episode's standing pose, ``terrain.start_qpos``'s joint angles on its start
stones (the pose verification holds before a plan), so the zero action stands still where the
episode starts; offsets from the fixed home pose instead dragged the feet off 7 cm stones
(measured: seed 1 at ratio 0.50 fell within 50 actions of zero action).

Rewards per action (ours, in the spirit of Zhang et al.'s: progress toward the goal, staying
on stones, no body contact, smooth actions; weights in ``EnvConfig``):

    w_progress * min(base-to-goal distance decrease / control_dt, progress_speed_cap)
    + w_goal * (fraction of feet on their goal stone) + w_success at success
    - w_termination at a failure (fall, body contact, a foot off the stone tops, NaN)
    - w_torque * mean over the physics steps of sum(torque^2)
    - w_action_rate * sum((action - previous action)^2)
    - w_rim * (feet on a stone's rim: ``off_top_margin``, 0 by default)
    - w_action_bound * sum(max(|raw action| - 1, 0)^2)   (0 by default)
    + w_air_time * sum over the feet touching down of (air time - air_time_target)
                                               (0 by default; not once every foot is on the goal)
    + w_gait * (fraction of feet whose contact matches the gait clock's trot schedule)
                                               (0 by default; all four in stance once on the goal)

where the goal base position is the goal stones' centroid less the nominal stance's (as
``terrain.start_qpos`` places the base on the start stones). The cap and the termination
penalty's size make falling toward the goal cost more than it gains: with the progress term
uncapped (50 per metre) against a termination of 5, a policy after 122 880 CPU training
steps (128 environments, ratio 0.9, stones everywhere) lunged 0.19 m toward the goal and fell
in every episode (29 actions on average, return +4.4; standing still: 0). The first GPU run
(39.3 M steps at these settings but ``w_action_rate`` 0.01; ``experiments/results/ppo``)
froze instead: on 64 episodes its deterministic policy leaned 0.13 m toward the goal in 25
actions and then stood on three feet to the time-out (no failure, no success), while its
stochastic (training) policy failed in 67 %, every failure a foot off a start stone's top
face, by a median 2 mm and at most 1.5 cm, 42 of the 44 such feet within 1 cm of the top's
height: on its rim (``off_top_margin``), and paid 0.037 per action for action rate (the
deterministic policy 0.001: a tax on exploration noise, more than the 0.024 of progress it
earned), hence ``w_action_rate`` 0.002.

Episode end and success, with the verification's tests and their settings
(``verify.default_verify_config("trot")``, ``rollout.RolloutConfig``):

- failure: ``rollout.body_collision`` (a non-foot geom touches ground or a stone),
  ``rollout.is_fallen`` (tilt over 0.5 rad, or the base less than ``min_base_height`` above
  the stones under the feet), a non-finite state, or a foot in contact that is not on a stone
  top (``terrain.on_stones`` of the stone under it, ``top_tolerance``): the policy's analogue
  of verification's "every foot lands on the top face of its stone", so a foot on the ground
  between stones or on a stone's side ends the episode; with ``off_top_margin`` > 0 (a
  training option; evaluation uses 0) a contact at most that far outside the top face and at
  its height (the stone's rim) is not a failure but costs ``w_rim`` per foot and action;
- success: ``verify.goal_held`` at the last ``goal_checks`` (3) checks, one ``check_period``
  apart: the four feet's contact points on the goal stones' top faces and no failure since
  (which the termination rule guarantees). Verification's slip rule (2 cm per stance) is not
  applied: a policy has no planned stances to measure it against.

``metrics`` (``METRICS``; summed over episodes by brax's ``EpisodeWrapper``), each of the
step: ``success``, ``failure`` (0 / 1), ``progress`` (m), ``on_goal``; the failure's causes
``fail_collision`` (body contact at any physics step of the action), ``fail_fallen``,
``fail_off_top`` (a foot in contact not on a stone top) and ``fail_nonfinite`` (0 / 1; a failure
may have several, and ``failure`` is 1 exactly when one is); and the reward's terms,
weighted and signed as they enter it (``reward_progress``, ``reward_goal``,
``reward_success``, ``reward_termination``, ``reward_torque``, ``reward_action_rate``,
``reward_rim``, ``reward_action_bound``, ``reward_air_time``, ``reward_gait``: their sum is
the reward, each made finite apart, so a non-finite torque does not wipe the termination
penalty).

Episodes are reset with a **fresh** terrain and plant (``rl.wrappers.ResampleAutoReset``),
not to the first state as brax's ``AutoResetWrapper`` does: each episode its own sample.
Under ``vmap`` a reset (terrain, plant, inverse kinematics, observation; no physics: the next
step's ``mjx.step`` runs the forward pass) is computed for every environment at every step
and kept where an episode ended.

Shape legend: ``O`` observation size, ``K`` observed stones, ``S`` stones, ``N`` physics steps
per action, ``B`` batch.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import geometry
from mjxplan import plant as plant_lib
from mjxplan import robot as robot_lib
from mjxplan import rollout as rollout_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.robot import Robot, mjx

with contextlib.redirect_stdout(io.StringIO()):
    # brax imports mujoco.mjx's optional Warp backend, which prints a notice on stdout.
    from brax.envs import base as brax_base

#: Terrain layouts of the curriculum (``EnvConfig.layout``).
LAYOUTS = ("flat", "level", "everywhere", "experiments")
#: Actions per policy step (the leg joints).
ACTION_SIZE = 12
#: The causes of a failure, each a ``metrics`` entry ``fail_CAUSE`` (module docstring).
FAILURE_CAUSES = ("collision", "fallen", "off_top", "nonfinite")
#: The reward terms, each a ``metrics`` entry ``reward_TERM`` (module docstring).
REWARD_TERMS = ("progress", "goal", "success", "termination", "torque", "action_rate", "rim",
                "action_bound", "air_time", "gait")
#: The keys of ``State.metrics``, in order.
METRICS = ("success", "failure", "progress", "on_goal", *(f"fail_{c}" for c in FAILURE_CAUSES),
           *(f"reward_{t}" for t in REWARD_TERMS))


class EnvError(ValueError):
    """An environment setting that cannot be used (the message is one line)."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The environment's static settings (the defaults: the first curriculum stage).

    Attributes:
      ratio: stone side / 0.14 m of the episodes' terrains (``terrain.RATIO_RANGE``; on the
        level layout, / 0.18 m).
      ratio_min: 0, every episode at ``ratio``; else each episode's ratio is drawn from
        U(ratio_min, ratio) (``terrain.RATIO_RANGE``, at most ``ratio``): a stage that spans
        a range of stone sizes, so the observed stone sides vary within it and the
        normaliser learns their spread (a constant input keeps its floor; ``rl.train.
        begin_stage``).
      layout: flat (stones tiling the field, level, ``ratio`` ignored), level (the flat
        layout's field, stones ``ratio`` x 0.18 m: level gaps of 18 (1 - ratio) cm between
        columns, and between rows below ratio 0.78), everywhere (no stone removed) or
        experiments (the sweep's 9 removed stones).
      plant: the episodes' plant: randomized (each episode its own sample), nominal or ideal.
      num_stones_obs: K, the nearest present stones observed.
      control_dt: seconds per action (a multiple of the 2 ms physics step).
      action_scale: joint target offset per unit action (rad).
      kp: joint PD stiffness (N m / rad).
      kd: joint PD damping (N m s / rad).
      check_period: seconds between goal checks (success: ``goal_checks`` in a row).
      w_progress: weight of the base's approach to the goal (per m/s).
      progress_speed_cap: the approach speed above which it earns no more (m/s).
      w_goal: weight of the fraction of feet on their goal stones (per action).
      w_success: reward at success.
      w_termination: penalty at a failure (fall, body contact, foot off the stone tops).
      w_torque: penalty per N^2 m^2 of summed squared torques.
      w_action_rate: penalty per unit of summed squared action change.
      off_top_margin: a foot contact at most this far (m) outside its stone's top face and no
        lower than ``top_tolerance`` below the top (on the stone's rim) is not a failure but
        costs ``w_rim``; 0: verification's rule (every contact on a top face), which the
        evaluation always uses.
      w_rim: penalty per foot on a rim (``off_top_margin``) per action.
      w_action_bound: penalty per unit of the summed squared excess of the policy's action
        beyond the [-1, 1] box the step clips it to. The clip hides where in the excess an
        action lies, so a Gaussian policy's mean gets no gradient back into the box; in both
        GPU runs of the Gaussian policy (``experiments/results/ppo_normal``, ``ppo_fixed``)
        it ended outside (mean |action| 1.84 and 1.26, 48 % of the joints past the clip)
        with every episode failing. 0: no penalty (as those runs trained).
      w_air_time: weight of the feet's air time at touch-down (legged_gym's
        ``feet_air_time``): a foot that touches down after t seconds off the ground earns
        ``w_air_time * (t - air_time_target)``, so steps longer than the target pay and
        shuffling costs, while standing earns nothing; none once all four feet are on their
        goal stones. Every Gaussian-policy run so far (``experiments/results/ppo_fixed``,
        ``ppo_ab``) learned to stand and creep (0.07-0.13 m of the ~0.72 m to the goal in a
        500-action episode); the progress term alone did not make it step. 0: off (as those
        runs trained).
      air_time_target: the air time (s) at which a step earns nothing.
      gait_period: the period (s) of a trot clock, 0: none (as every run before it). With a
        clock the policy observes its phase and ``w_gait`` pays for each foot whose contact
        matches the schedule (``trot_schedule``): the diagonal pair FL + RR in the air for
        the first half of each period, FR + RL for the second; all four in stance once every
        foot is on its goal stone. Periodic gait rewards of this kind (Siekmann et al. 2021)
        give a stepping signal from the first update on, which the progress and air-time
        terms did not (no policy of the six runs before stepped). The first run with it
        (period 0.4 s, ``w_gait`` 0.5, the flat layout, 128 environments on a 2-core CPU;
        ``experiments/results/ppo_gait_cpu``) reached 68-75 % training success in 1.1 M steps.
      w_gait: weight of the gait clock's contact match (per action; at most ``w_gait``).
    """

    ratio: float = 0.9
    ratio_min: float = 0.0
    layout: str = "everywhere"
    plant: str = "randomized"
    num_stones_obs: int = 12
    control_dt: float = 0.02
    action_scale: float = 0.3
    kp: float = robot_lib.HOLD_KP
    kd: float = robot_lib.HOLD_KD
    check_period: float = 0.5
    w_progress: float = 1.0
    progress_speed_cap: float = 0.5
    w_goal: float = 0.5
    w_success: float = 10.0
    w_termination: float = 20.0
    w_torque: float = 2e-5
    w_action_rate: float = 0.002
    off_top_margin: float = 0.0
    w_rim: float = 0.2
    w_action_bound: float = 0.0
    w_air_time: float = 0.0
    air_time_target: float = 0.2
    gait_period: float = 0.0
    w_gait: float = 0.0

    def __post_init__(self):
        check(self)


def check(config: EnvConfig) -> EnvConfig:
    """``config`` if usable; else a one-line ``EnvError``."""
    try:
        terrain_lib.check_ratio(config.ratio)
        plant_lib.check_kind(config.plant)
        if config.ratio_min != 0:
            terrain_lib.check_ratio(config.ratio_min)
    except ValueError as e:
        raise EnvError(str(e)) from None
    if config.layout not in LAYOUTS:
        raise EnvError(f"unknown layout {config.layout!r}; expected one of {', '.join(LAYOUTS)}")
    if config.ratio_min > config.ratio:
        raise EnvError(f"ratio_min {config.ratio_min} is above ratio {config.ratio}")
    n = terrain_lib.TerrainConfig().num_stones - terrain_lib.TerrainConfig().removed
    if not 1 <= config.num_stones_obs <= n:
        raise EnvError(f"num_stones_obs must be between 1 and {n}, got {config.num_stones_obs}")
    steps = config.control_dt / 0.002
    if config.control_dt <= 0 or abs(steps - round(steps)) > 1e-6:
        raise EnvError(f"control_dt must be a positive multiple of 0.002 s, got "
                       f"{config.control_dt}")
    if not config.progress_speed_cap > 0:
        raise EnvError(f"progress_speed_cap must be positive, got {config.progress_speed_cap}")
    if config.air_time_target < 0:
        raise EnvError(f"air_time_target must be >= 0, got {config.air_time_target}")
    if config.gait_period < 0 or 0 < config.gait_period < 2 * config.control_dt:
        raise EnvError(f"gait_period must be 0 (no clock) or at least two actions "
                       f"({2 * config.control_dt} s), got {config.gait_period}")
    if config.w_gait != 0 and config.gait_period == 0:
        raise EnvError("w_gait needs a gait clock: give gait_period > 0")
    if config.off_top_margin < 0:
        raise EnvError(f"off_top_margin must be >= 0, got {config.off_top_margin}")
    if config.check_period < config.control_dt:
        raise EnvError(f"check_period {config.check_period} is shorter than control_dt")
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise EnvError(f"{f.name} must be finite, got {v}")
    return config


def terrain_config(config: EnvConfig) -> terrain_lib.TerrainConfig:
    """The terrain generator of ``config.layout``. ``flat``: stones of side ``base_side`` at
    ratio 1 as large as the larger grid spacing, so that they tile the field with no gap, no
    jitter, and one more column behind the start (the same start and goal stones, renumbered):
    on the stone layouts the rear feet start on the last column, and a policy's exploration
    noise walked them off its back edge (measured: the zero action plus noise of std 0.3, 64
    episodes of 150 actions on a tiled field without that column, all failed, a rear foot
    past the back edge)."""
    base = terrain_lib.TerrainConfig()
    if config.layout == "experiments":
        return base
    if config.layout in ("flat", "level"):
        cols = base.cols + 1
        behind = lambda stones: tuple(i // base.cols * cols + i % base.cols + 1  # noqa: E731
                                      for i in stones)
        return dataclasses.replace(base, cols=cols, removed=0, xy_jitter=0.0, z_jitter=0.0,
                                   base_side=max(base.spacing), start=behind(base.start),
                                   goal=behind(base.goal))
    return dataclasses.replace(base, removed=0)


def terrain_ratio(config: EnvConfig) -> float:
    """The generator's ratio for ``config`` (1 for the ``flat`` layout, whose stones tile;
    the largest of a ``ratio_min`` range)."""
    return 1.0 if config.layout == "flat" else config.ratio


def observation_size(config: EnvConfig) -> int:
    """O: 12 + 12 + 12 + 3 + 3 + 3 + 12 + 4 K + 12 (+ 2 with a gait clock)."""
    return 69 + 4 * config.num_stones_obs + (2 if config.gait_period > 0 else 0)


#: The trot clock's diagonal pairs, in ``robot.LEGS`` order (FL, FR, RL, RR): 0 swings in the
#: first half of the period (FL, RR), 1 in the second (FR, RL).
TROT_PAIR = (0, 1, 1, 0)


def gait_phase(config: EnvConfig, t: jax.Array) -> jax.Array:
    """The gait clock's phase in [0, 1) after ``t`` actions (``gait_period`` > 0)."""
    return jnp.mod(t * config.control_dt / config.gait_period, 1.0)


def trot_schedule(phase: jax.Array) -> jax.Array:
    """[4] bool: which feet the trot clock wants in stance at ``phase``."""
    swinging = jnp.where(phase < 0.5, 0, 1)
    return jnp.asarray(TROT_PAIR) != swinging


class SteppingStones(brax_base.Env):
    """The stepping-stone environment (see the module docstring).

    ``state.pipeline_state`` is the plant's ``mjx.Data``; ``state.info`` holds the episode's
    ``terrain`` (``terrain.Terrain``), ``plant`` (``plant.Plant``) and the carried
    quantities (torque buffer, previous action, the feet's air time, goal checks, noise key).
    """

    def __init__(self, config: EnvConfig = EnvConfig(), robot: Robot | None = None):
        self.config = check(config)
        self.terrain_config = terrain_config(config)
        self.robot = robot or robot_lib.load(num_stones=self.terrain_config.num_stones)
        if len(self.robot.ids.stone_geoms) != self.terrain_config.num_stones:
            raise EnvError(f"the robot's scene has {len(self.robot.ids.stone_geoms)} stones, "
                           f"the terrains {self.terrain_config.num_stones}")
        self.physics_dt = float(self.robot.mj_model.opt.timestep)
        self.n_frames = int(round(config.control_dt / self.physics_dt))
        self.check_steps = max(1, int(round(config.check_period / config.control_dt)))
        self.verify_config = verify_lib.default_verify_config("trot")
        self.rollout_config = self.verify_config.rollout
        self.q_home = jnp.asarray(np.tile(robot_lib.HOME_LEG_ANGLES, (4, 1)), jnp.float32)
        nominal = np.asarray(self.robot.nominal_feet)
        self._stance_xy = jnp.asarray(nominal[:, :2].mean(0), jnp.float32)

    # ------------------------------------------------------------------ brax's Env interface

    @property
    def observation_size(self) -> int:
        return observation_size(self.config)

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    def sample_episode(self, rng: jax.Array) -> tuple[terrain_lib.Terrain, plant_lib.Plant]:
        """An episode's terrain (``config.ratio`` / ``ratio_min``, ``config.layout``) and
        plant (``config.plant``) from ``rng``."""
        k_terrain, k_plant = jax.random.split(rng)
        ratio = terrain_ratio(self.config)
        if self.config.ratio_min > 0 and self.config.layout != "flat":
            ratio = jax.random.uniform(jax.random.fold_in(k_terrain, 1), (),
                                       minval=self.config.ratio_min, maxval=ratio)
        t = terrain_lib.make(k_terrain, ratio, self.terrain_config)
        return t, self.plant(k_plant)

    def plant(self, key: jax.Array) -> plant_lib.Plant:
        """The plant of ``config.plant`` (randomized: ``plant.sample`` of ``key``)."""
        if self.config.plant == "randomized":
            return plant_lib.sample(key, self.robot)
        return (plant_lib.nominal if self.config.plant == "nominal" else plant_lib.ideal)(
            self.robot)

    def reset(self, rng: jax.Array) -> brax_base.State:
        """A new episode: its own terrain and plant from ``rng`` (a brax PRNG key [2])."""
        k_episode, k_noise = jax.random.split(rng)
        t, p = self.sample_episode(k_episode)
        return self.reset_to(t, p, k_noise)

    def reset_to(self, terrain: terrain_lib.Terrain, plant: plant_lib.Plant,
                 key: jax.Array) -> brax_base.State:
        """An episode on a given terrain and plant (evaluation), robot standing at rest on the
        start stones (``terrain.start_qpos``); ``key``: the sensing noise's. The state's
        ``pipeline_state`` holds positions and velocities; its kinematics come with the first
        ``step``."""
        qpos, q_stand = terrain_lib.start_qpos(self.robot, terrain)
        # Positions and velocities only: the first ``mjx.step`` runs the forward pass (a
        # forward pass here would double the compiled physics of ``step`` under
        # ``ResampleAutoReset``); nothing reads the kinematics before it.
        d = mjx.make_data(plant_lib.base_model(self.robot, plant))
        d = d.replace(qpos=qpos.astype(d.qpos.dtype), qvel=jnp.zeros_like(d.qvel))
        k_obs, key = jax.random.split(key)
        goal_xy = self.goal_base_xy(terrain)
        feet = terrain.centers[terrain.start]          # placeholders of the goal checks
        info = {
            "terrain": terrain, "plant": plant, "key": key, "q_stand": q_stand,
            "torques": jnp.zeros((plant_lib.MAX_DELAY_STEPS + 1, 4, 3), jnp.float32),
            "last_action": jnp.zeros(ACTION_SIZE, jnp.float32),
            "air_time": jnp.zeros(4, jnp.float32),           # [4] s since each foot touched
            "t": jnp.zeros((), jnp.int32),
            "distance": jnp.linalg.norm(d.qpos[:2] - goal_xy),
            "check_feet": jnp.broadcast_to(feet, (self.verify_config.goal_checks, 4, 3)),
            # No check has been made yet: not "ok", so the goal needs goal_checks real ones.
            "check_ok": jnp.zeros(self.verify_config.goal_checks, bool),
            "success": jnp.zeros((), jnp.float32),
        }
        obs = self.observe(d, info, k_obs)
        zero = jnp.zeros((), jnp.float32)
        metrics = {k: zero for k in METRICS}
        return brax_base.State(pipeline_state=d, obs=obs, reward=zero, done=zero,
                               metrics=metrics, info=info)

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        """One action [12] (``n_frames`` physics steps)."""
        cfg, robot, info = self.config, self.robot, state.info
        terrain, plant = info["terrain"], info["plant"]
        model = self.scene(terrain, plant)
        raw = jnp.nan_to_num(action)
        action = jnp.clip(raw, -1.0, 1.0)
        q_ref = info["q_stand"] + cfg.action_scale * action.reshape(4, 3)

        def physics(carry, _):
            d, buffer = carry
            q, dq = robot.joint_angles(d.qpos), robot.joint_velocities(d.qvel)
            tau = robot_lib.joint_pd_torques(q, dq, q_ref, cfg.kp, cfg.kd, plant.torque_limit)
            applied, buffer = plant_lib.actuate(plant, tau, dq, buffer)
            d_next = rollout_lib.step_with_torques(robot, d, applied, model)
            collision = rollout_lib.body_collision(robot, d_next)
            return (d_next, buffer), (collision, jnp.sum(applied ** 2))

        (d, buffer), (collision, tau2) = jax.lax.scan(
            physics, (state.pipeline_state, info["torques"]), None, length=self.n_frames)
        finite = rollout_lib.data_finite(d)
        d = jax.tree.map(lambda a, b: jnp.where(finite, a, b), d, state.pipeline_state)
        # Where the feet are, and the failure tests.
        feet = self.contact_points(d)
        touching = rollout_lib.geom_touching(robot, d, robot.ids.foot_geom)        # [4]
        under = terrain_lib.stone_under(terrain, feet)                              # [4]
        tol = self.verify_config.top_tolerance
        on_top = terrain_lib.on_stones(terrain, under, feet, tol)
        if cfg.off_top_margin > 0:        # the top faces widened by the margin: their rims
            wide = terrain.replace(sides=terrain.sides + 2 * cfg.off_top_margin)
            on_rim = touching & ~on_top & terrain_lib.on_stones(wide, under, feet, tol)
        else:
            on_rim = jnp.zeros_like(on_top)
        off_top = touching & ~on_top & ~on_rim
        stand_z = terrain.centers[under, 2].mean()
        fallen = rollout_lib.is_fallen(self.rollout_config, d.qpos[:3], d.qpos[3:7], stand_z)
        failure = jnp.any(collision) | fallen | ~finite | jnp.any(off_top)
        # Goal checks, one check period apart: verification's goal-held test.
        t = info["t"] + 1
        check_now = (t % self.check_steps) == 0
        ring_feet = jnp.where(check_now, jnp.concatenate([info["check_feet"][1:], feet[None]]),
                              info["check_feet"])
        ring_ok = jnp.where(check_now, jnp.concatenate([info["check_ok"][1:], ~failure[None]]),
                            info["check_ok"])
        held = verify_lib.goal_held(self.verify_config, terrain, ring_feet, ring_ok)
        success = check_now & held & ~failure
        # Rewards.
        distance = jnp.linalg.norm(d.qpos[:2] - self.goal_base_xy(terrain))
        progress = info["distance"] - distance
        on_goal = terrain_lib.on_stones(terrain, terrain.goal, feet, tol) & touching
        f = lambda b: b.astype(jnp.float32)                                         # noqa: E731
        # Air time (legged_gym's rule): a foot touching now after time off the ground.
        touch_down = touching & (info["air_time"] > 0)
        air_time = info["air_time"] + cfg.control_dt
        terms = {
            "reward_progress": cfg.w_progress * jnp.minimum(progress / cfg.control_dt,
                                                            cfg.progress_speed_cap),
            "reward_goal": cfg.w_goal * f(on_goal).mean(),
            "reward_success": cfg.w_success * f(success),
            "reward_termination": -cfg.w_termination * f(failure),
            "reward_torque": -cfg.w_torque * tau2.mean(),
            "reward_action_rate": -cfg.w_action_rate * jnp.sum((action - info["last_action"])
                                                               ** 2),
            "reward_rim": -cfg.w_rim * jnp.sum(f(on_rim)),
            "reward_action_bound": -cfg.w_action_bound * jnp.sum(
                jnp.maximum(jnp.abs(raw) - 1.0, 0.0) ** 2),
            "reward_air_time": cfg.w_air_time * jnp.sum(f(touch_down) * (
                air_time - cfg.air_time_target)) * f(~jnp.all(on_goal)),
            "reward_gait": self.gait_reward(t, touching, jnp.all(on_goal)),
        }
        terms = {k: rollout_lib.sanitize(v) for k, v in terms.items()}
        reward = sum(terms.values())
        key, k_obs = jax.random.split(info["key"])
        info = {**info, "key": key, "torques": buffer, "last_action": action, "t": t,
                "air_time": jnp.where(touching, 0.0, air_time),
                "distance": distance, "check_feet": ring_feet, "check_ok": ring_ok,
                "success": f(success)}
        obs = self.observe(d, info, k_obs)
        metrics = {"success": f(success), "failure": f(failure), "progress": progress,
                   "on_goal": f(on_goal).mean(), "fail_collision": f(jnp.any(collision)),
                   "fail_fallen": f(fallen), "fail_off_top": f(jnp.any(off_top)),
                   "fail_nonfinite": f(~finite), **terms}
        done = f(success | failure)
        return state.replace(pipeline_state=d, obs=obs, reward=rollout_lib.sanitize(reward),
                             done=done, metrics=metrics, info=info)

    def batched_step(self):
        """``jax.jit(jax.vmap(self.step))``, shared by every environment whose step is the
        same (settings other than ``ratio``, ``ratio_min``, ``layout`` and ``plant``, which
        only ``reset``
        reads, unless the layout's scene has another stone count): compiled once per process
        for training-time tests and evaluation alike."""
        if self.robot is not robot_lib.load(num_stones=self.terrain_config.num_stones):
            if not hasattr(self, "_own_step"):           # a robot of the caller's: its own
                self._own_step = jax.jit(jax.vmap(self.step))
            return self._own_step
        key = dataclasses.replace(self.config, **_RESET_ONLY)
        if terrain_config(key).num_stones != self.terrain_config.num_stones:
            key = dataclasses.replace(key, layout=self.config.layout)   # a scene of its own
        return _batched_step(key)

    # ------------------------------------------------------------------ pieces

    def scene(self, terrain: terrain_lib.Terrain, plant: plant_lib.Plant) -> mjx.Model:
        """The MJX model of one episode: ``terrain`` written into the plant's base model, and
        the plant's fields (a non-exact plant) on top, as ``verify`` builds it."""
        m = terrain_lib.world_model(self.robot, terrain, plant_lib.base_model(self.robot, plant))
        return m if plant.exact else plant_lib.scene_model(self.robot, plant, m)

    def goal_base_xy(self, terrain: terrain_lib.Terrain) -> jax.Array:
        """[2] the base position over the goal stones (``terrain.start_qpos``'s placement)."""
        return terrain.centers[terrain.goal, :2].mean(0) - self._stance_xy

    def gait_reward(self, t: jax.Array, touching: jax.Array, all_on_goal: jax.Array
                    ) -> jax.Array:
        """``w_gait`` * the fraction of feet whose contact ``touching`` [4] matches the trot
        clock after ``t`` actions (every foot in stance once ``all_on_goal``); 0 without a
        clock."""
        cfg = self.config
        if cfg.gait_period == 0:
            return jnp.zeros((), jnp.float32)
        stance = trot_schedule(gait_phase(cfg, t)) | all_on_goal
        return cfg.w_gait * (touching == stance).astype(jnp.float32).mean()

    def contact_points(self, d: mjx.Data) -> jax.Array:
        """[4, 3] the feet's true contact points (sphere centres less the radius in z)."""
        pts = d.geom_xpos[self.robot.ids.foot_geom]
        return pts - jnp.asarray([0.0, 0.0, self.robot.foot_radius])

    def observe(self, d: mjx.Data, info: dict[str, Any], key: jax.Array) -> jax.Array:
        """[O] the observation (module docstring) from ``plant.sense``'s measurement."""
        robot, terrain = self.robot, info["terrain"]
        qpos, qvel = plant_lib.sense(info["plant"], key, d.qpos, d.qvel, robot)
        b, v = robot.ids.qpos_base, robot.ids.qvel_base
        pos, rot = qpos[b:b + 3], geometry.quat_to_mat(qpos[b + 3:b + 7])
        to_base = lambda p: (p - pos) @ rot                                         # noqa: E731
        q = robot.joint_angles(qpos) - self.q_home
        dq = robot.joint_velocities(qvel)
        gravity = rot.T @ jnp.asarray([0.0, 0.0, -1.0])
        angvel = qvel[v + 3:v + 6]                                    # free joint: body axes
        linvel = rot.T @ qvel[v:v + 3]                                # free joint: world axes
        dist = jnp.linalg.norm(terrain.centers[:, :2] - pos[:2], axis=-1)
        dist = jnp.where(terrain.present, dist, jnp.inf)
        _, near = jax.lax.top_k(-dist, self.config.num_stones_obs)                  # [K]
        stones = jnp.concatenate([to_base(terrain.centers[near]),
                                  terrain.sides[near][:, None]], -1)                # [K, 4]
        goal = to_base(terrain.centers[terrain.goal])                               # [4, 3]
        obs = jnp.concatenate([q.ravel(), (info["q_stand"] - self.q_home).ravel(),
                               0.1 * dq.ravel(), gravity, 0.25 * angvel, linvel,
                               info["last_action"], stones.ravel(), goal.ravel()])
        if self.config.gait_period > 0:
            angle = 2 * jnp.pi * gait_phase(self.config, info["t"])
            obs = jnp.concatenate([obs, jnp.stack([jnp.sin(angle), jnp.cos(angle)])])
        return rollout_lib.sanitize(obs).astype(jnp.float32)


#: The settings only ``reset`` reads, normalised away in ``batched_step``'s cache key.
_RESET_ONLY = {"ratio": 1.0, "ratio_min": 0.0, "layout": "everywhere", "plant": "randomized"}


@functools.lru_cache(maxsize=8)
def _batched_step(config: EnvConfig):
    return jax.jit(jax.vmap(SteppingStones(config).step))
