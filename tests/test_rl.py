"""The PPO stepping-stone baseline (mjxplan.rl): environment, resumable training, evaluation
rows, CLI errors. Skipped where the ``rl`` extra (brax) is not installed.

Compilation dominates on a CPU (the robot's MJX step: about 40 s per compiled function), so the
compiled functions are module-scoped fixtures shared by the tests.
"""

import contextlib
import dataclasses
import importlib.util
import io
import json
import math

import pytest

pytest.importorskip("brax")

import jax                                   # noqa: E402
import jax.numpy as jnp                      # noqa: E402
import numpy as np                           # noqa: E402

from mjxplan import geometry, records        # noqa: E402
from mjxplan import terrain as terrain_lib   # noqa: E402
from mjxplan.rl import env as env_lib        # noqa: E402
from mjxplan.rl import evaluate as eval_lib  # noqa: E402
from mjxplan.rl import policy as policy_lib  # noqa: E402
from mjxplan.rl import train as train_lib    # noqa: E402
from mjxplan.rl import wrappers             # noqa: E402

B = 2
#: The tiny CPU configuration: 4 environments, 40 environment steps per training step.
TINY = ["--num-envs", "4", "--episode-length", "20", "--unroll-length", "5", "--batch-size",
        "4", "--num-minibatches", "2", "--num-updates-per-batch", "1", "--policy-hidden",
        "32,32", "--value-hidden", "32,32", "--steps-per-chunk", "1", "--ratio", "0.9",
        "--layout", "everywhere"]


@pytest.fixture(scope="module")
def env():
    return env_lib.SteppingStones(env_lib.EnvConfig(ratio=0.9, layout="everywhere"))


@pytest.fixture(scope="module")
def fns(env):
    """The batched reset and the shared compiled step (the evaluation's too)."""
    return jax.jit(jax.vmap(env.reset)), env.batched_step()


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """A policy checkpoint of freshly initialised networks (the evaluation's input, written
    without training: training compiles for over 90 s on the 2-core CPU)."""
    out = tmp_path_factory.mktemp("untrained")
    cfg = env_lib.EnvConfig(ratio=0.9, layout="everywhere")
    ppo = policy_lib.PPOConfig(num_envs=4, batch_size=4, num_minibatches=2,
                              policy_hidden="32,32", value_hidden="32,32", episode_length=20)
    tr = train_lib.trainer(cfg, ppo)
    train_lib.save(out, tr.init(jax.random.PRNGKey(0)), train_lib.checkpoint_meta(0, 0.0, cfg, ppo))
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny run trained by the CLI in two calls: 40 environment steps, then resumed to 80."""
    out = tmp_path_factory.mktemp("ppo")
    logs = []
    for steps in (40, 80):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert train_lib.main(["--out", str(out), "--steps", str(steps), *TINY]) == 0
        logs.append(buf.getvalue())
    return out, logs


def test_reset_step_jit_vmap(env, fns):
    reset, step = fns
    s = reset(jax.random.split(jax.random.PRNGKey(0), B))
    o = env.observation_size
    assert s.obs.shape == (B, o) and o == env_lib.observation_size(env.config)
    # Each episode its own terrain and plant.
    t, p = s.info["terrain"], s.info["plant"]
    assert not np.allclose(t.centers[0], t.centers[1])
    assert not np.allclose(p.damping[0], p.damping[1])
    assert bool(jnp.all(t.present))                        # "stones everywhere"
    np.testing.assert_allclose(t.sides, 0.9 * 0.14, rtol=1e-6)
    # The zero action stands still on the start stones: no failure, base up, finite.
    assert set(s.metrics) == set(env_lib.METRICS)
    for _ in range(10):
        s = step(s, jnp.zeros((B, env_lib.ACTION_SIZE)))
        assert s.obs.shape == (B, o) and s.reward.shape == (B,)
        assert not bool(jnp.any(s.done)), s.metrics
        assert all(not np.any(np.asarray(s.metrics[f"fail_{c}"]))
                   for c in env_lib.FAILURE_CAUSES)
    assert bool(jnp.all(jnp.isfinite(s.obs))) and bool(jnp.all(jnp.isfinite(s.reward)))
    assert bool(jnp.all(s.pipeline_state.qpos[:, 2] > 0.2))
    assert int(s.info["t"][0]) == 10


def test_fall_ends_the_episode_as_a_failure(env, fns):
    reset, step = fns
    s = reset(jax.random.split(jax.random.PRNGKey(1), B))
    tilt = jax.vmap(geometry.quat_mul)(s.pipeline_state.qpos[:, 3:7], jnp.broadcast_to(
        geometry.rotvec_to_quat(jnp.asarray([0.6, 0.0, 0.0])), (B, 4)))
    s = s.replace(pipeline_state=s.pipeline_state.replace(
        qpos=s.pipeline_state.qpos.at[:, 3:7].set(tilt)))
    s = step(s, jnp.zeros((B, env_lib.ACTION_SIZE)))
    assert np.all(np.asarray(s.done) == 1) and np.all(np.asarray(s.metrics["failure"]) == 1)
    assert np.all(np.asarray(s.metrics["success"]) == 0)
    assert np.all(np.asarray(s.reward) < -env.config.w_termination / 2)
    # Its cause: the fall (a tilt of 0.6 rad against the 0.5 allowed).
    assert set(s.metrics) == set(env_lib.METRICS)
    assert np.all(np.asarray(s.metrics["fail_fallen"]) == 1)
    assert np.all(np.asarray(s.metrics["fail_nonfinite"]) == 0)
    # The reward is the sum of its terms, the termination penalty one of them.
    terms = sum(np.asarray(s.metrics[f"reward_{t}"]) for t in env_lib.REWARD_TERMS)
    np.testing.assert_allclose(terms, np.asarray(s.reward), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.metrics["reward_termination"]),
                               -env.config.w_termination)


def test_goal_held_for_three_checks_is_success(env, fns):
    """Standing still on the goal stones (a terrain whose goal is its start) succeeds at the
    third goal check, verification's test, and not before."""
    reset, step = fns
    s = reset(jax.random.split(jax.random.PRNGKey(2), B))
    t = s.info["terrain"]
    s.info["terrain"] = t.replace(goal=t.start)
    checks = env.verify_config.goal_checks
    n = checks * env.check_steps
    for i in range(1, n + 1):
        s = step(s, jnp.zeros((B, env_lib.ACTION_SIZE)))
        if i < n:
            assert not bool(jnp.any(s.done)), i
    assert np.all(np.asarray(s.metrics["success"]) == 1) and np.all(np.asarray(s.done) == 1)
    assert np.all(np.asarray(s.metrics["failure"]) == 0)


@pytest.fixture(scope="module")
def lenient(env):
    """The environment with a 1 cm rim margin, an action-bound penalty of 0.5 and an air-time
    weight of 1: one more compiled step, shared by the tests of both settings."""
    e = env_lib.SteppingStones(dataclasses.replace(env.config, off_top_margin=0.01,
                                                   w_action_bound=0.5, w_air_time=1.0))
    return e, e.batched_step()


def test_a_foot_on_a_rim_fails_unless_within_the_margin(env, fns, lenient):
    """The FL start stone moved forward so that its foot rests on the stone's rim, 5 mm outside
    the top face: verification's rule (the default) ends the episode, a foot off the stone
    tops; with ``off_top_margin`` 1 cm it goes on, the foot costing ``w_rim``."""
    reset, strict = fns
    s = reset(jax.random.split(jax.random.PRNGKey(4), B))
    t = s.info["terrain"]
    fl = t.start[:, 0]
    shift = 0.5 * t.sides[jnp.arange(B), fl] + 0.005
    s.info["terrain"] = t.replace(centers=t.centers.at[jnp.arange(B), fl, 0].add(shift))
    zero = jnp.zeros((B, env_lib.ACTION_SIZE))
    a = strict(s, zero)
    assert np.all(np.asarray(a.metrics["fail_off_top"]) == 1)
    assert np.all(np.asarray(a.metrics["failure"]) == 1)
    assert np.all(np.asarray(a.metrics["reward_rim"]) == 0)
    lenient_env, lenient_step = lenient
    b = lenient_step(s, zero)
    assert not np.any(np.asarray(b.metrics["failure"])) and not np.any(np.asarray(b.done))
    np.testing.assert_allclose(np.asarray(b.metrics["reward_rim"]), -lenient_env.config.w_rim)


def test_actions_beyond_the_box_are_clipped_and_cost_the_action_bound_penalty(fns, lenient):
    """An action of 1.5 on every joint moves the robot as 1.0 does (the step clips it) and
    costs ``w_action_bound`` * 12 * 0.5^2; an action inside the box costs nothing, and so does
    any action at the default weight 0."""
    reset, strict = fns
    lenient_env, step = lenient
    s = reset(jax.random.split(jax.random.PRNGKey(6), B))
    inside, beyond = (jnp.full((B, env_lib.ACTION_SIZE), v) for v in (1.0, 1.5))
    a, b = step(s, inside), step(s, beyond)
    np.testing.assert_array_equal(np.asarray(a.pipeline_state.qpos),
                                  np.asarray(b.pipeline_state.qpos))
    assert np.all(np.asarray(a.metrics["reward_action_bound"]) == 0)
    np.testing.assert_allclose(np.asarray(b.metrics["reward_action_bound"]),
                               -lenient_env.config.w_action_bound * env_lib.ACTION_SIZE * 0.25,
                               rtol=1e-6)
    assert np.all(np.asarray(strict(s, beyond).metrics["reward_action_bound"]) == 0)


def test_a_foot_touching_down_earns_its_air_time_beyond_the_target(fns, lenient):
    """Standing feet earn no air time; the FL foot marked as 0.5 s in the air, touching its
    stone after the step, earns ``w_air_time`` * (0.5 + control_dt - air_time_target) once,
    and its air time restarts at 0; at the default weight 0 nothing."""
    reset, strict = fns
    lenient_env, step = lenient
    cfg = lenient_env.config
    zero = jnp.zeros((B, env_lib.ACTION_SIZE))
    s = step(reset(jax.random.split(jax.random.PRNGKey(7), B)), zero)
    assert np.all(np.asarray(s.metrics["reward_air_time"]) == 0)
    lifted = s.replace(info={**s.info, "air_time": s.info["air_time"].at[:, 0].set(0.5)})
    a = step(lifted, zero)
    assert not np.any(np.asarray(a.done))
    np.testing.assert_allclose(np.asarray(a.metrics["reward_air_time"]),
                               cfg.w_air_time * (0.5 + cfg.control_dt - cfg.air_time_target),
                               rtol=1e-5)
    assert np.all(np.asarray(a.info["air_time"]) == 0)
    assert np.all(np.asarray(step(a, zero).metrics["reward_air_time"]) == 0)
    assert np.all(np.asarray(strict(lifted, zero).metrics["reward_air_time"]) == 0)


class _Draws(env_lib.brax_base.Env):
    """A stand-in environment: each episode draws a number; it ends after 2 actions when the
    action is 1 (the wrapper's logic, without compiling the robot)."""

    observation_size, action_size, backend = 1, 1, "none"

    def reset(self, rng):
        x = jax.random.uniform(rng)
        return env_lib.brax_base.State(None, jnp.stack([x]), jnp.zeros(()), jnp.zeros(()),
                                       {"success": jnp.zeros(())}, {"draw": x, "t": jnp.zeros(())})

    def step(self, state, action):
        t = state.info["t"] + 1
        done = ((t >= 2) & (action[0] > 0.5)).astype(jnp.float32)
        return state.replace(reward=jnp.ones(()), done=done, metrics={"success": done},
                             info={**state.info, "t": t})


def test_training_wrapper_resamples_finished_episodes():
    base = _Draws()
    wrapped = wrappers.wrap_for_training(base, episode_length=5)
    s = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(3), 3))
    first = np.asarray(s.info["draw"])
    step = jax.jit(wrapped.step)
    end = jnp.asarray([[1.0], [1.0], [0.0]])                # episodes 0, 1 end at t = 2
    s = step(step(s, end), end)
    assert np.asarray(s.done).tolist() == [1, 1, 0]
    draw = np.asarray(s.info["draw"])
    assert np.all(draw[:2] != first[:2]) and draw[2] == first[2]     # fresh episodes
    assert np.asarray(s.info["t"]).tolist() == [0, 0, 2]
    # The ended episodes' bookkeeping survives the reset, as brax's learner reads it.
    assert np.asarray(s.info["episode_metrics"]["length"]).tolist() == [2, 2, 2]
    assert np.asarray(s.info["episode_metrics"]["success"]).tolist() == [1, 1, 0]
    assert np.asarray(s.obs)[:2, 0].tolist() == draw[:2].tolist()
    s = step(s, end)                                        # the new episodes go on
    assert np.asarray(s.info["t"]).tolist() == [1, 1, 3] and not np.any(np.asarray(s.done))


@pytest.mark.slow
def test_one_ppo_iteration_checkpoints_and_resumes(run_dir):
    """Two CLI calls (about 100 s on the 2-core CPU, the chunk's compilation most of it)."""
    out, logs = run_dir
    assert "starting" in logs[0] and "resuming at 40" in logs[1]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["40", "80"]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["env_steps"] == 80 and [r["env_steps"] for r in doc["curve"]] == [40, 80]
    assert doc["machine"] and doc["train_seconds"] > 0 and len(doc["stages"]) == 1
    assert all(r["machine"] == doc["machine"] and r["device"] == doc["device"]
               and r["commit"] == doc["commit"] for r in doc["curve"])
    # Per-chunk failure causes and reward terms (None in a chunk where no episode ended).
    assert all({f"fail_{c}_rate" for c in env_lib.FAILURE_CAUSES}
               | {f"reward_{t}_per_action" for t in env_lib.REWARD_TERMS} <= set(r)
               for r in doc["curve"])
    assert "| failure " in logs[0]
    # The optimizer state resumed: Adam counted both training steps' minibatch updates
    # (2 per step), where a fresh optimizer would count 2.
    ppo = policy_lib.PPOConfig(**doc["stages"][0]["ppo"])
    tr = train_lib.trainer(env_lib.EnvConfig(**doc["stages"][0]["env"]), ppo)
    ts, meta = train_lib.restore(out, tr.init(jax.random.PRNGKey(0)))
    counts = [int(x) for x in jax.tree.leaves(ts.optimizer_state) if np.ndim(x) == 0]
    assert counts and set(counts) == {2 * ppo.num_minibatches * ppo.num_updates_per_batch}
    assert meta["env_steps"] == 80
    if importlib.util.find_spec("matplotlib") is not None:     # the figure needs the extra
        assert (out / "learning_curve.png").stat().st_size > 0


@pytest.mark.slow
def test_rerun_at_the_budget_has_nothing_to_do(run_dir, capsys):
    out, _ = run_dir
    assert train_lib.main(["--out", str(out), "--steps", "80", *TINY]) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_evaluation_writes_valid_records(untrained, fns, tmp_path, capsys):
    out = untrained
    csv = tmp_path / "ppo.csv"
    argv = ["--policy", str(out), "--seeds", "0-1", "--ratios", "0.7", "--out", str(csv),
            "--episode-length", "5"]
    assert eval_lib.main(argv) == 0
    rows = records.records(csv)                                # the records' reader
    assert [(r.env_seed, r.size_ratio, r.method) for r in rows] == [(0, 0.7, "ppo"),
                                                                    (1, 0.7, "ppo")]
    for r in rows:
        assert r.plant == "nominal" and r.gait == "trot" and r.iterations == 0
        assert r.networks == out.name and r.kinematics == "none" and r.plan is None
        assert math.isnan(r.contact_error_cm) and r.plant_success == float(r.success)
        assert r.wall_seconds > 0 and r.device and len(r.networks_hash) == 12
    capsys.readouterr()
    assert eval_lib.main(argv) == 0                            # resumable: nothing new
    assert "nothing to do" in capsys.readouterr().out
    assert len(records.read(csv)) == 2
    # The curriculum's layout, every stone present: its own label, one more row.
    assert eval_lib.main([*argv[:3], "0", *argv[4:], "--layout", "everywhere"]) == 0
    rows = records.records(csv)
    assert len(rows) == 3 and rows[-1].networks == f"{out.name}@everywhere"
    with pytest.raises(env_lib.EnvError, match="flat"):
        eval_lib.evaluate(out, [0], [0.7], layout="flat")


def _one_line_error(main, argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("extra, words", [
    (["--layout", "nowhere"], "layout"),
    (["--ratio", "1.5"], "ratio"),
    (["--seed", "x"], "--seed"),
    (["--plant", "robot"], "plant"),
    (["--num-envs", "3"], "num_envs"),
    (["--progress-speed-cap", "0"], "progress_speed_cap"),
    (["--policy-distribution", "gauss"], "policy_distribution"),
    (["--init-noise-std", "0"], "init_noise_std"),
    (["--policy-init-scale", "-1"], "policy_init_scale"),
    (["--observation-clip", "-1"], "observation_clip"),
])
def test_train_bad_options(tmp_path, capsys, extra, words):
    argv = ["--out", str(tmp_path / "r"), "--steps", "40", *TINY, *extra]
    assert words in _one_line_error(train_lib.main, argv, capsys)


def test_normal_policy_starts_at_its_noise_std():
    """``--policy-distribution normal``: a Gaussian policy whose standard deviation is a
    learned parameter starting at ``init_noise_std`` (the default tanh-normal's scale comes
    from the network, about 0.69 at the start)."""
    ppo = policy_lib.PPOConfig(policy_distribution="normal", init_noise_std=0.25,
                              policy_hidden="8", value_hidden="8")
    net = policy_lib.make_networks(20, ppo)
    params = net.policy_network.init(jax.random.PRNGKey(0))
    normalizer = policy_lib.running_statistics.init_state(
        jax.ShapeDtypeStruct((20,), jnp.float32))
    mean, std = net.policy_network.apply(normalizer, params, jnp.zeros((3, 20)))
    assert mean.shape == std.shape == (3, env_lib.ACTION_SIZE)
    assert np.allclose(std, 0.25, rtol=1e-5)


def test_a_new_stage_may_reset_the_observation_normaliser():
    """``begin_stage``: a changed setting appends a stage; with ``reset_normalizer`` a resumed
    run's new stage gets a fresh normaliser (an input constant in the last stage had spread
    0, floored at 1e-6) and keeps its parameters; the same setting again resets nothing."""
    ppo = policy_lib.PPOConfig(policy_hidden="8", value_hidden="8")
    net = policy_lib.make_networks(6, ppo)
    fresh = policy_lib.init_state(net, ppo, 6, jax.random.PRNGKey(0))
    data = jnp.stack([jnp.linspace(0, 1, 16)] * 5 + [jnp.full((16,), 0.18)], axis=-1)
    trained = fresh.replace(
        normalizer_params=policy_lib.running_statistics.update(fresh.normalizer_params, data),
        params=jax.tree.map(lambda x: x + 1, fresh.params))
    assert float(trained.normalizer_params.std[-1]) == pytest.approx(1e-6)   # constant input
    flat = {"env": {"layout": "flat"}, "ppo": {}}
    stones = {"env": {"layout": "everywhere"}, "ppo": {}}
    ts, stages = train_lib.begin_stage(fresh, fresh, [], 0, flat, reset_normalizer=True)
    assert ts is fresh and stages == [{"from_env_steps": 0, **flat}]      # a fresh run
    kept, same = train_lib.begin_stage(trained, fresh, stages, 40, flat, True)
    assert kept is trained and same == stages                             # the same stage
    kept, two = train_lib.begin_stage(trained, fresh, stages, 40, stones)
    assert kept is trained and two[-1] == {"from_env_steps": 40, **stones}
    reset, two = train_lib.begin_stage(trained, fresh, stages, 40, stones, True)
    assert two[-1] == {"from_env_steps": 40, **stones, "normalizer_reset": True}
    assert int(reset.normalizer_params.count) == 0
    assert np.all(np.asarray(reset.normalizer_params.std) == 1)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), reset.params,
                                     trained.params))
    again, three = train_lib.begin_stage(reset, fresh, two, 80, stones, True)
    assert again is reset and three == two                                # resumed: no reset
    # "constant": only the input constant so far is re-seated, from the stage's observations
    new = jnp.stack([jnp.linspace(5, 6, 8)] * 5 + [jnp.linspace(0.14, 0.16, 8)], axis=-1)
    seated, two = train_lib.begin_stage(trained, fresh, stages, 40, stones, "constant",
                                        observations=new)
    assert two[-1]["normalizer_reset"] == "constant" and two[-1]["reseated_inputs"] == 1
    old, got = trained.normalizer_params, seated.normalizer_params
    np.testing.assert_array_equal(np.asarray(got.mean[:5]), np.asarray(old.mean[:5]))
    np.testing.assert_array_equal(np.asarray(got.std[:5]), np.asarray(old.std[:5]))
    assert float(got.mean[-1]) == pytest.approx(0.15, abs=1e-6)
    assert float(got.std[-1]) == pytest.approx(float(jnp.std(new[:, -1])), rel=1e-4)
    # a later update weighs it as the rest: its spread stays that of the data seen since
    later = policy_lib.running_statistics.update(got, new)
    assert float(later.std[-1]) == pytest.approx(float(jnp.std(new[:, -1])), rel=1e-2)
    with pytest.raises(ValueError, match="observations"):
        train_lib.begin_stage(trained, fresh, stages, 40, stones, "constant")


@pytest.mark.parametrize("distribution", policy_lib.POLICY_DISTRIBUTIONS)
def test_untrained_policy_stands_once_observations_are_normalised(env, fns, distribution):
    """The environment's first observations, normalised, leave the untrained policy's mean
    action near the standing pose (the output layer initialised times ``policy_init_scale``,
    the normalised observations clipped at ``observation_clip``). With brax's own
    initialisation and no clip it is not (the GPU runs of 2026-12-21/22: every episode failed
    from the first training step): a dimension that barely moves over the resets is
    normalised into the hundreds."""
    obs = fns[0](jax.random.split(jax.random.PRNGKey(5), 64)).obs
    out = {}
    for name, extra in (("ours", {}), ("brax", policy_lib.LEGACY_PPO)):
        ppo = policy_lib.PPOConfig(policy_distribution=distribution, init_noise_std=0.1,
                                  **extra)
        net = policy_lib.make_networks(env.observation_size, ppo)
        ts = policy_lib.init_state(net, ppo, env.observation_size, jax.random.PRNGKey(0))
        norm = policy_lib.running_statistics.update(ts.normalizer_params, obs)
        policy = policy_lib.ppo_networks.make_inference_fn(net)(
            (norm, ts.params.policy, ts.params.value), deterministic=True)
        out[name] = float(jnp.abs(policy(obs, jax.random.PRNGKey(0))[0]).mean())
    assert out["ours"] < 0.05 and out["brax"] > 0.5, out


def test_chunk_episode_means_and_progress_line():
    """A chunk's failure causes, progress and reward terms per ended episode / action."""
    stats = {"episodes": 4.0, "length_sum": 200.0, "progress_sum": 0.8,
             **{f"fail_{c}_sum": float(i) for i, c in enumerate(env_lib.FAILURE_CAUSES)},
             **{f"reward_{t}_sum": -2.0 for t in env_lib.REWARD_TERMS}}
    assert set(train_lib.SUMMED_METRICS) <= set(env_lib.METRICS)
    row = train_lib.episode_means(stats)
    assert row["fail_collision_rate"] == 0.0 and row["fail_fallen_rate"] == 0.25
    assert row["fail_off_top_rate"] == 0.5 and row["mean_progress"] == pytest.approx(0.2)
    assert all(row[f"reward_{t}_per_action"] == -0.01 for t in env_lib.REWARD_TERMS)
    line = train_lib.failure_line({"failure_rate": 0.75, **row})
    assert line == "failure 75.0 % (collision 0, fallen 25, off-top 50, nonfinite 75)"
    none = train_lib.episode_means({**stats, "episodes": 0.0, "length_sum": 0.0})
    assert set(none.values()) == {None}
    assert train_lib.failure_line({"failure_rate": None, **none}) == "failure -"


def test_learning_curve_png(tmp_path):
    """The figure of a metrics.json document: a curve with a second curriculum stage."""
    pytest.importorskip("matplotlib")
    from mjxplan import viz
    curve = [{"env_steps": 100 * i, "episodes": 4 * (i > 0), "mean_return": -1.0 + i,
              "mean_length": 10.0 * i, "success_rate": 0.1 * i, "failure_rate": 0.5}
             for i in range(4)]
    doc = {"curve": curve, "machine": "cpu", "stages": [{"from_env_steps": 0},
                                                        {"from_env_steps": 200}]}
    assert viz.learning_curve_png(tmp_path / "c.png", doc).stat().st_size > 0


def test_train_unreadable_checkpoint(tmp_path, capsys):
    bad = tmp_path / "r" / "checkpoints" / "40"
    (bad / "meta").mkdir(parents=True)
    (bad / "meta" / "metadata").write_text("not json")
    (bad / "_CHECKPOINT_METADATA").write_text("{}")
    argv = ["--out", str(tmp_path / "r"), "--steps", "40", *TINY]
    assert "checkpoint" in _one_line_error(train_lib.main, argv, capsys)


@pytest.mark.parametrize("extra, words", [
    (["--seeds", "a-b"], "--seeds"),
    (["--ratios", "0.7,2"], "ratio"),
    (["--plant", "robot"], "plant"),
    (["--layout", "flat"], "--layout"),
])
def test_evaluate_bad_options(tmp_path, capsys, extra, words):
    argv = ["--policy", str(tmp_path), "--out", str(tmp_path / "x.csv"), *extra]
    assert words in _one_line_error(eval_lib.main, argv, capsys)


def test_evaluate_missing_policy(tmp_path, capsys):
    argv = ["--policy", str(tmp_path / "none"), "--out", str(tmp_path / "x.csv")]
    assert "no policy checkpoint" in _one_line_error(eval_lib.main, argv, capsys)


def test_env_config_errors(env):
    with pytest.raises(env_lib.EnvError, match="layout"):
        env_lib.EnvConfig(layout="nowhere")
    with pytest.raises(env_lib.EnvError, match="ratio"):
        env_lib.EnvConfig(ratio=0.1)
    with pytest.raises(env_lib.EnvError, match="control_dt"):
        env_lib.EnvConfig(control_dt=0.003)
    with pytest.raises(env_lib.EnvError, match="off_top_margin"):
        env_lib.EnvConfig(off_top_margin=-0.01)
    with pytest.raises(env_lib.EnvError, match="air_time_target"):
        env_lib.EnvConfig(air_time_target=-0.1)
    with pytest.raises(env_lib.EnvError, match="randomization_fn"):
        wrappers.wrap_for_training(env, randomization_fn=lambda s, r: s)


def test_gait_clock_observes_its_phase_and_pays_the_trot_schedule(env, fns):
    """With ``gait_period`` the observation ends in the clock's (sin, cos), the rest as
    without it, and ``w_gait`` pays the fraction of feet whose contact matches the trot
    schedule (FL + RR in the air for the first half period, FR + RL for the second; all
    four in stance on the goal); without a clock the term is 0."""
    reset, _ = fns
    s = reset(jax.random.split(jax.random.PRNGKey(0), B))
    cfg = dataclasses.replace(env.config, gait_period=0.4, w_gait=0.5)
    clocked = env_lib.SteppingStones(cfg, robot=env.robot)
    assert clocked.observation_size == env.observation_size + 2
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    obs = np.asarray(jax.vmap(clocked.observe)(s.pipeline_state, s.info, keys))
    plain = np.asarray(jax.vmap(env.observe)(s.pipeline_state, s.info, keys))
    np.testing.assert_array_equal(obs[:, :-2], plain)
    np.testing.assert_allclose(obs[:, -2:], [[0.0, 1.0]] * B, atol=1e-6)    # t = 0
    later = {**s.info, "t": s.info["t"] + 5}                        # phase 5 * 0.02 / 0.4
    np.testing.assert_allclose(
        np.asarray(jax.vmap(clocked.observe)(s.pipeline_state, later, keys))[:, -2:],
        [[1.0, 0.0]] * B, atol=1e-6)
    assert env_lib.trot_schedule(jnp.float32(0.25)).tolist() == [False, True, True, False]
    assert env_lib.trot_schedule(jnp.float32(0.75)).tolist() == [True, False, False, True]
    t = jnp.int32(5)
    standing, trotting = jnp.ones(4, bool), jnp.asarray([False, True, True, False])
    assert float(clocked.gait_reward(t, standing, jnp.bool_(False))) == pytest.approx(0.25)
    assert float(clocked.gait_reward(t, trotting, jnp.bool_(False))) == pytest.approx(0.5)
    assert float(clocked.gait_reward(t, standing, jnp.bool_(True))) == pytest.approx(0.5)
    assert float(clocked.gait_reward(t + 10, trotting, jnp.bool_(False))) == 0.0
    assert float(env.gait_reward(t, trotting, jnp.bool_(False))) == 0.0
    with pytest.raises(env_lib.EnvError, match="w_gait needs a gait clock"):
        env_lib.EnvConfig(w_gait=0.5)
    with pytest.raises(env_lib.EnvError, match="gait_period"):
        env_lib.EnvConfig(gait_period=0.01, w_gait=0.5)


def test_experiments_layout_matches_the_sweep_generator():
    c = env_lib.terrain_config(env_lib.EnvConfig(layout="experiments"))
    assert c == terrain_lib.TerrainConfig()
    assert env_lib.terrain_config(env_lib.EnvConfig()).removed == 0


def test_flat_layout_tiles_the_field_whatever_the_ratio():
    """Every point of the field (inside its outer stones' centres) is on a stone top, level."""
    for ratio in (0.3, 0.9):
        cfg = env_lib.EnvConfig(layout="flat", ratio=ratio)
        c = env_lib.terrain_config(cfg)
        t = terrain_lib.make(jax.random.key(7), env_lib.terrain_ratio(cfg), c)
        assert bool(t.present.all())
        np.testing.assert_allclose(np.asarray(t.centers[:, 2]), 0.0)
        hx, hy = (c.cols - 1) / 2 * c.spacing[0], (c.rows - 1) / 2 * c.spacing[1]
        pts = np.random.default_rng(0).uniform([-hx, -hy, 0.0], [hx, hy, 0.0], (500, 3))
        pts = jnp.asarray(pts, jnp.float32)
        on = jax.vmap(lambda p: terrain_lib.on_stones(
            t, terrain_lib.stone_under(t, p)[None], p[None])[0])(pts)
        assert bool(on.all())
        # the start and goal stones as the stone layouts place them, one column more behind
        base = terrain_lib.make(jax.random.key(7), 1.0, dataclasses.replace(
            env_lib.terrain_config(env_lib.EnvConfig()), xy_jitter=0.0))
        rel = lambda t: np.asarray(t.centers[t.goal, :2] - t.centers[t.start, :2])  # noqa: E731
        np.testing.assert_allclose(rel(t), rel(base), atol=1e-6)
        rear = np.asarray(t.centers[t.start[2:]])
        behind = jnp.asarray(rear - [c.spacing[0], 0.0, 0.0], jnp.float32)
        assert bool(terrain_lib.on_stones(t, terrain_lib.stone_under(t, behind), behind).all())
    # its scene has more stones, so its batched step is its own
    flat = env_lib.SteppingStones(env_lib.EnvConfig(layout="flat"))
    assert flat.robot.mj_model.ngeom > env_lib.SteppingStones().robot.mj_model.ngeom
    assert flat.batched_step() is not env_lib.SteppingStones().batched_step()
    # the stone layouts leave gaps between stones
    cfg = env_lib.EnvConfig(layout="everywhere", ratio=0.9)
    t = terrain_lib.make(jax.random.key(7), env_lib.terrain_ratio(cfg), env_lib.terrain_config(cfg))
    gap = jnp.asarray([[0.09, 0.0, 0.0]], jnp.float32)          # between columns 3 and 4
    assert not bool(terrain_lib.on_stones(t, terrain_lib.stone_under(t, gap), gap)[0])


def test_level_layout_opens_gaps_on_the_flat_field():
    """``level``: the flat layout's stone centres, level, sides ratio x 0.18 m (ratio 1: the
    flat field itself); with ``ratio_min`` each episode draws its own ratio in the range."""
    flat_cfg = env_lib.EnvConfig(layout="flat")
    flat = terrain_lib.make(jax.random.key(3), 1.0, env_lib.terrain_config(flat_cfg))
    for ratio in (1.0, 0.8):
        cfg = env_lib.EnvConfig(layout="level", ratio=ratio)
        c = env_lib.terrain_config(cfg)
        t = terrain_lib.make(jax.random.key(3), env_lib.terrain_ratio(cfg), c)
        np.testing.assert_allclose(np.asarray(t.centers), np.asarray(flat.centers), atol=1e-6)
        np.testing.assert_allclose(np.asarray(t.sides), 0.18 * ratio, rtol=1e-6)
        seam = t.centers[:1] + jnp.asarray([[c.spacing[0] / 2, 0.0, 0.0]])   # between columns
        on = bool(terrain_lib.on_stones(t, terrain_lib.stone_under(t, seam), seam)[0])
        assert on == (ratio == 1.0)
    env = env_lib.SteppingStones(env_lib.EnvConfig(layout="level", ratio=0.95,
                                                   ratio_min=0.75))
    sides = jax.jit(jax.vmap(lambda k: env.sample_episode(k)[0].sides[0]))(
        jax.random.split(jax.random.key(0), 64))
    sides = np.asarray(sides) / 0.18
    assert sides.min() >= 0.75 - 1e-6 and sides.max() <= 0.95 + 1e-6
    assert sides.std() > 0.03                                   # spread over the range
    for bad, match in (({"ratio_min": 0.95, "ratio": 0.9}, "above ratio"),
                       ({"ratio_min": 0.1}, "out of range")):
        with pytest.raises(env_lib.EnvError, match=match):
            env_lib.EnvConfig(**bad)


def test_stage_recorded_before_a_setting_existed_goes_on():
    """A stage whose record lacks a newer field (``ratio_min``) had its default: the same
    setting goes on in that stage, a changed value starts a new one."""
    setting = {"env": dataclasses.asdict(env_lib.EnvConfig(layout="flat")),
               "ppo": dataclasses.asdict(policy_lib.PPOConfig())}
    old = {"from_env_steps": 0, "env": {k: v for k, v in setting["env"].items()
                                         if k != "ratio_min"}, "ppo": setting["ppo"]}
    ts, stages = train_lib.begin_stage("ts", "fresh", [old], 40, setting, True)
    assert ts == "ts" and stages == [old]
    ranged = {**setting, "env": {**setting["env"], "ratio_min": 0.5}}
    ts, stages = train_lib.begin_stage("ts", "fresh", [old], 40, ranged)
    assert len(stages) == 2 and stages[-1]["env"]["ratio_min"] == 0.5


@pytest.mark.slow
def test_brax_ppo_train_accepts_the_env(env, monkeypatch):
    """brax's own ``ppo.train`` runs on the environment (through ``wrap_for_training``).

    brax 0.14.2's ``ppo.train`` calls ``jax.device_put_replicated``, which jax 0.10 removed;
    the test puts it back for its call (one device: a leading axis of 1), which is all it
    needs (measured: 123 s on the 2-core CPU). ``mjxplan.rl.train`` does not use ``ppo.train``.
    """
    import functools

    def replicated(x, devices):
        return jax.device_put(jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x),
                              devices[0])

    monkeypatch.setattr(jax, "device_put_replicated", replicated, raising=False)
    from brax.training.agents.ppo import networks as pn
    from brax.training.agents.ppo import train as ppo
    _, params, _ = ppo.train(
        env, num_timesteps=40, episode_length=20, num_envs=4, batch_size=4, num_minibatches=2,
        unroll_length=5, num_updates_per_batch=1, num_evals=0, run_evals=False,
        wrap_env_fn=wrappers.wrap_for_training, use_pmap_on_reset=False,
        network_factory=functools.partial(pn.make_ppo_networks,
                                          policy_hidden_layer_sizes=(32, 32),
                                          value_hidden_layer_sizes=(32, 32)))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(params[1]))


@pytest.mark.parametrize("machine, device", [
    ("16-core CPU (AMD EPYC, jax 0.10.2)", "cpu"),
    ("NVIDIA H200 (gpu, jax 0.11.2)", "NVIDIA H200"),
])
def test_where_rows_ran_from_an_older_checkpoint(machine, device):
    """Checkpoints written before their metadata named the device: it follows from the
    machine, as ``records.device_kind`` would have named it."""
    got = train_lib._ran_on({"machine": machine, "commit": "abc1234"})
    assert got == {"machine": machine, "device": device, "commit": "abc1234"}
    assert train_lib._ran_on({"machine": machine, "device": "x", "commit": "c"})["device"] == "x"
