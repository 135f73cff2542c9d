"""Dataset features, resumable collection, and training on a tiny dataset (CPU).

One tiny collection config (2 environments x 2 transitions per round, 3 rounds) is compiled
once for the module and shared by the resume test and the training tests.
"""

import dataclasses
import json
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import collect
from mjxplan import dataset
from mjxplan import networks
from mjxplan import robot as robot_lib
from mjxplan import train
from mjxplan.robot import RobotState

TINY = collect.CollectConfig(gait="jump", transitions=11, num_envs=2, plan_length=2, seed=3)


def _state(pos, yaw, linvel, angvel, q):
    quat = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    return RobotState(pos=jnp.asarray(pos), quat=jnp.asarray(quat), linvel=jnp.asarray(linvel),
                      angvel=jnp.asarray(angvel), q=jnp.asarray(q), dq=jnp.zeros((4, 3)),
                      com=jnp.asarray(pos), foot_contact=jnp.ones(4, bool),
                      mass_matrix=jnp.eye(18), bias=jnp.zeros(18))


def test_features_match_a_hand_computation():
    yaw = 0.3
    pos = np.array([1.0, -2.0, 0.3])
    q = np.arange(12, dtype=float).reshape(4, 3) / 10
    rs = _state(pos, yaw, [0.5, 0.1, 0.0], [0.0, 0.0, 0.2], q)
    feet = pos + np.array([[0.2, 0.15, -0.3], [0.2, -0.15, -0.3], [-0.2, 0.15, -0.3],
                           [-0.2, -0.15, -0.3]])
    targets = feet + np.array([0.1, 0.0, 0.02])
    f = np.asarray(dataset.transition_features(rs, jnp.asarray(feet), jnp.asarray(targets)))
    c, s = np.cos(yaw), np.sin(yaw)
    world_to_b = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])        # R_z(yaw)^T
    expected = np.concatenate([[1, 0, 0, 0], q.ravel(), world_to_b @ [0.5, 0.1, 0.0],
                               world_to_b @ [0.0, 0.0, 0.2],
                               ((feet - pos) @ world_to_b.T).ravel(),
                               ((targets - pos) @ world_to_b.T).ravel()])
    assert f.shape == (46,)
    np.testing.assert_allclose(f, expected, atol=1e-6)
    assert dataset.FEATURE_NAMES[34] == "target_FL_x"


def test_reframe_state_chains_frames():
    rs = _state([0, 0, 0.3], 0.5, [0.3, 0.2, 0.0], [0.1, 0.0, 0.3], np.zeros((4, 3)))
    own = dataset.state_in_frame(rs, 0.5)
    in_b = dataset.state_in_frame(rs, 0.2)                            # an earlier frame
    back, dyaw = dataset.reframe_state(in_b)
    np.testing.assert_allclose(float(dyaw), 0.3, atol=1e-6)
    np.testing.assert_allclose(back, own, atol=1e-6)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    root = tmp_path_factory.mktemp("collect")
    collect.collect(TINY, root / "full", progress=False)
    return root


def test_interrupted_collection_resumes_to_the_same_dataset(collected):
    part = collected / "part"
    s1 = collect.collect(TINY, part, progress=False, max_rounds=1)       # "interrupted"
    assert s1["shards_done"] == 1 and not s1["complete"]
    (part / "shard_00001.npz.tmp.npz").write_bytes(b"half-written")      # a killed write
    s2 = collect.collect(TINY, part, progress=False)
    assert s2["new_shards"] == TINY.rounds - 1 and s2["complete"]
    a, _ = dataset.load(part)
    b, manifest = dataset.load(collected / "full")
    assert len(b["label"]) == TINY.transitions
    for k in dataset.FIELDS:
        np.testing.assert_array_equal(a[k], b[k])
    assert manifest["gait"] == "jump" and manifest["shards"] == TINY.rounds
    assert np.isfinite(b["features"]).all()


def test_each_environment_simulates_its_own_plant_sample(collected, go2):
    """Randomized by default: a round's environments get different plants, the same ones
    again for the same round key, and the manifest and metrics name the plant."""
    inputs_of, _ = collect.make_round_fn(go2, TINY)
    plans, plants, keys = inputs_of(jax.random.key(0))
    again = inputs_of(jax.random.key(0))[1]
    assert plants.damping.shape == (TINY.num_envs, 4, 3) and not plants.exact
    assert not np.allclose(plants.damping[0], plants.damping[1])
    np.testing.assert_array_equal(plants.damping, again.damping)
    ideal = collect.make_round_fn(go2, dataclasses.replace(TINY, plant="ideal"))[0]
    np.testing.assert_array_equal(ideal(jax.random.key(0))[0], plans)   # plans: the same keys
    assert ideal(jax.random.key(0))[1].exact
    assert dataset.read_manifest(collected / "full")["plant"] == "randomized"


def test_resume_with_other_arguments_is_refused(collected):
    other = collect.CollectConfig(gait="jump", transitions=11, num_envs=2, plan_length=2, seed=4)
    with pytest.raises(dataset.DatasetError, match="other arguments"):
        collect.collect(other, collected / "full", progress=False)


def test_damaged_shard_is_reported(collected, tmp_path):
    d = tmp_path / "ds"
    shutil.copytree(collected / "full", d)
    (d / "shard_00000.npz").write_bytes(b"garbage")
    with pytest.raises(dataset.DatasetError, match="cannot read shard"):
        dataset.load(d)


def _tiny_argv(out):
    """``python -m mjxplan.collect`` arguments of ``TINY`` (its compiled collector is cached)."""
    return ["--gait", TINY.gait, "--transitions", str(TINY.transitions),
            "--num-envs", str(TINY.num_envs), "--plan-length", str(TINY.plan_length),
            "--seed", str(TINY.seed), "--out", str(out), "--no-progress"]


@pytest.fixture
def no_persistent_cache(monkeypatch):
    """The CLIs' ``main`` turns on JAX's persistent cache; keep the test process's config."""
    from mjxplan import cli
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)


def test_rerun_of_a_finished_collection_says_nothing_to_do(collected, capsys,
                                                           no_persistent_cache):
    assert collect.main(_tiny_argv(collected / "full")) == 0
    out = capsys.readouterr().out
    assert out.strip() == (f"{collected / 'full'}: all {TINY.rounds} shards already present "
                           f"({TINY.transitions} transitions); nothing to do"), out
    assert "nan" not in out


def test_readme_collect_then_train(collected, tmp_path, capsys, no_persistent_cache):
    """The README's pair, ``collect ... --out data/jump_small`` then ``train --data
    data/jump_small --out runs/jump``, at tiny sizes and the default validation size (which
    must fit a dataset smaller than the paper's 13 000 validation rows)."""
    data, run = tmp_path / "data" / "jump_small", tmp_path / "runs" / "jump"
    assert collect.main(_tiny_argv(data)) == 0
    out = capsys.readouterr().out
    assert [l.split()[-1] for l in out.splitlines() if l.split()[0] == "transitions"] == \
        [str(TINY.transitions)], out
    assert train.main(["--data", str(data), "--out", str(run), "--epochs", "2",
                       "--batch-size", "4"]) == 0
    out, err = capsys.readouterr()
    n_val = train.default_val_transitions(TINY.transitions)
    assert (f"trained on {TINY.transitions - n_val} transitions, validated on {n_val}"
            in out), out
    assert "error" not in err, err
    for kind in ("classifier", "predictor"):
        assert networks.load(run / kind, kind).config.kind == kind
    assert json.loads((run / "metrics.json").read_text())["val_transitions"] == n_val


@pytest.mark.parametrize("args,expect", [
    (["--gait", "gallop"], "unknown gait"),
    (["--transitions", "0"], "must be positive"),
    (["--seed", "x1"], "must be an integer"),
    (["--num-envs", "-3"], "must be positive"),
    (["--plant", "perfect"], "unknown plant"),
])
def test_collect_cli_bad_arguments(tmp_path, args, expect):
    r = subprocess.run([sys.executable, "-m", "mjxplan.collect", "--out", str(tmp_path / "o"),
                        *args], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


# ------------------------------------------------------------------------------------------
# Training.


@pytest.fixture(scope="module")
def trained(collected):
    out = collected / "run"
    cfg = train.TrainConfig(epochs=2, batch_size=4, val_transitions=3)
    m = train.train(collected / "full", out, cfg)
    return out, m


def test_training_writes_checkpoints_and_metrics(trained):
    out, m = trained
    assert (out / "metrics.json").exists()
    assert set(m) >= {"classifier", "predictor"}
    clf = networks.load(out / "classifier", "classifier")
    pred = networks.load(out / "predictor", "predictor")
    state, feet, targets = jnp.zeros((5, 22)), jnp.zeros((5, 4, 3)), jnp.ones((5, 4, 3))
    logits = jax.jit(networks.score_transitions)(clf, state, feet, targets)
    assert logits.shape == (5,) and jnp.isfinite(logits).all()
    nxt, res = jax.jit(jax.vmap(networks.predict_transition, in_axes=(None, 0, 0, 0)))(
        pred, state, feet, targets)
    assert nxt.shape == (5, 22) and res.shape == (5, 4, 3)
    # The predictor sees contacts on one plane (the current feet's mean height): per-foot
    # height differences (stones) do not change its output.
    bumpy = targets.at[:, :, 2].add(jnp.asarray([0.03, -0.02, 0.01, 0.0]))
    _, res_bumpy = networks.predict_transition(pred, state, feet, bumpy)
    assert jnp.allclose(res_bumpy, networks.predict_transition(pred, state, feet, targets)[1])
    # Told how far the targets float above the ground, it sees them that much above the plane.
    above = jnp.asarray([0.03, -0.02, 0.01, 0.0])
    plane = feet[:, :, 2].mean(-1, keepdims=True)
    raw = pred.apply_raw(networks._inputs(state, feet.at[:, :, 2].set(plane),
                                          targets.at[:, :, 2].set(plane + above)))
    np.testing.assert_allclose(networks.predict_transition(pred, state, feet, targets, above)[1],
                               raw[:, 22:].reshape(5, 4, 3), atol=1e-6)
    # ... and not as on the plane (bumpy), which it would compute bit for bit if it ignored
    # ``above``. Exact inequality: the tiny model's outputs reach 1e3 and the heights move
    # them by ~1e-3, inside allclose's relative tolerance for some trained weights.
    assert not np.array_equal(
        np.asarray(networks.predict_transition(pred, state, feet, targets, above)[1]),
        np.asarray(res_bumpy))
    assert pred.config.height_range > 0                  # TINY plans have target heights
    # A level-field model (height_range 0) takes the contacts to lie on the ground.
    level = pred.replace(config=dataclasses.replace(pred.config, height_range=0.0))
    np.testing.assert_allclose(networks.predict_transition(level, state, feet, targets, above)[1],
                               res_bumpy, atol=1e-6)


def test_metrics_hold_calibration_and_roc_and_plot_alone(trained):
    """metrics.json carries the validation calibration and ROC points, so ``train.plots``
    draws from it without the data (networks trained on another machine plot here)."""
    out, m = trained
    c = m["classifier"]
    assert sum(c["calibration"]["count"]) == m["val_transitions"]
    assert 0.0 <= c["calibration"]["ece"] <= 1.0
    assert c["roc"]["fpr"][0] == 0.0 and c["roc"]["tpr"][-1] == 1.0
    pytest.importorskip("matplotlib")
    names = {p.name for p in train.plots(out)}
    assert names == {"loss.png", "roc.png", "calibration.png"}


def test_training_on_a_union_of_datasets(collected, tmp_path):
    cfg = train.TrainConfig(epochs=1, batch_size=4, val_transitions=4)
    n = len(dataset.load(collected / "full")[0]["label"])
    m = train.train([collected / "full", collected / "full"], tmp_path / "u", cfg,
                    kinds=("predictor",))
    assert m["train_transitions"] == 2 * (n - 2) and m["val_transitions"] == 4
    other = tmp_path / "other"
    shutil.copytree(collected / "full", other)
    manifest = json.loads((other / "manifest.json").read_text())
    (other / "manifest.json").write_text(json.dumps({**manifest, "gait": "trot"}))
    with pytest.raises(ValueError, match="different gaits"):
        train.train([collected / "full", other], tmp_path / "v", cfg)


def test_checkpoint_errors_are_one_line(trained, tmp_path):
    out, _ = trained
    with pytest.raises(networks.CheckpointError, match="holds a classifier"):
        networks.load(out / "classifier", "predictor")
    with pytest.raises(networks.CheckpointError, match="not found"):
        networks.load(tmp_path / "nothing")
    bad = tmp_path / "schema"
    shutil.copytree(out / "classifier", bad)
    meta = json.loads((bad / "meta" / "metadata").read_text())
    (bad / "meta" / "metadata").write_text(json.dumps({**meta, "feature_schema": 99}))
    with pytest.raises(networks.CheckpointError, match="feature schema 99") as e:
        networks.load(bad)
    assert "\n" not in str(e.value)
    broken = tmp_path / "broken"
    shutil.copytree(out / "predictor", broken)
    for f in (broken / "arrays").rglob("*"):
        if f.is_file() and f.stat().st_size > 0 and "metadata" not in f.name:
            f.write_bytes(b"\0" * 7)
    with pytest.raises(networks.CheckpointError) as e:
        networks.load(broken)
    assert "\n" not in str(e.value)


def test_network_sets_by_name_or_directory(trained, tmp_path):
    """A train --out directory is a network set; a checkpoint of another gait, or a set
    without the network, is a one-line CheckpointError; both shipped sets exist."""
    out, _ = trained
    assert networks.default_checkpoint("jump", "classifier", str(out)) == out / "classifier"
    networks.load_default("jump", "predictor", str(out))
    for gait, where, expect in (("trot", out, "trained on the jump"),
                                ("jump", tmp_path, "no classifier checkpoint")):
        with pytest.raises(networks.CheckpointError, match=expect) as e:
            networks.load_default(gait, "classifier", str(where))
        assert "\n" not in str(e.value)
    for name in networks.NETWORK_SETS:
        for gait in ("jump", "trot"):
            assert networks.read_meta(networks.default_checkpoint(gait, "classifier", name))[
                "gait"] == gait
    assert (networks.default_checkpoint("jump", "classifier", "ideal")
            != networks.default_checkpoint("jump", "classifier"))
    # the sets shipped as directories (--networks assets/checkpoints/SET/GAIT): every network
    # of each is readable and was trained on its folder's gait
    kept = sorted((robot_lib.assets_dir() / "checkpoints").glob("randomized-*/*"))
    assert kept
    for d in kept:
        for kind in networks.KINDS:
            assert networks.read_meta(networks.default_checkpoint(d.name, kind, str(d)))[
                "gait"] == d.name


def test_roc_auc():
    y = np.array([0, 0, 1, 1, 1, 0], bool)
    assert train.roc_auc(y, np.array([0.1, 0.2, 0.8, 0.9, 0.7, 0.3])) == 1.0
    assert train.roc_auc(y, np.array([0.9, 0.8, 0.1, 0.2, 0.3, 0.7])) == 0.0
    assert train.roc_auc(y, np.zeros(6)) == 0.5


_SHARDED = """
import sys, numpy as np, jax
from mjxplan import collect, dataset
cfg = collect.CollectConfig(gait="jump", transitions=8, num_envs=2, plan_length=2, seed=5)
assert len(jax.local_devices()) == 2, jax.local_devices()
s2 = collect.collect(cfg, sys.argv[1] + "/two", progress=False)
s1 = collect.collect(cfg, sys.argv[1] + "/one", progress=False, num_devices=1)
assert s2["devices"].startswith("2 x") and s1["devices"].startswith("1 x"), (s1, s2)
a, b = dataset.load(sys.argv[1] + "/two")[0], dataset.load(sys.argv[1] + "/one")[0]
for k in dataset.FIELDS:
    np.testing.assert_array_equal(a[k], b[k], err_msg=k)
print("identical")
"""


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured: the 2-device dataset differs from the 1-device "
                   "one at ~1e-4 after the first transition (the per-device batch changes XLA's "
                   "vectorisation on the CPU); issue 9 is open")
def test_sharded_collection_equals_one_device(tmp_path):
    """Two forced host devices: the batch is sharded across both; the dataset is identical to
    the one-device run of the same seed."""
    import os
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    r = subprocess.run([sys.executable, "-c", _SHARDED, str(tmp_path)], capture_output=True,
                       text=True, env=env)
    assert r.returncode == 0 and "identical" in r.stdout, r.stderr[-2000:]
