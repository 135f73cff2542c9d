"""``python -m mjxplan.search``: seeds, generated flags, exit status and one-line errors."""

import json
import subprocess
import sys

import pytest
from hand_terrains import one_step_terrain

from mjxplan import cli
from mjxplan.search import PlannerConfig, SearchConfig
from mjxplan.search.__main__ import parser


def test_seed_lists_and_ranges():
    assert cli.parse_seeds("7") == [7]
    assert cli.parse_seeds("0-3") == [0, 1, 2, 3]
    assert cli.parse_seeds("1,4,9") == [1, 4, 9]
    for bad in ("x", "3-1", "1.5"):
        with pytest.raises(ValueError, match="--env-seed"):
            cli.parse_seeds(bad)


def test_every_config_field_has_a_flag_with_help():
    """The flags come from the configs' fields, nested KinematicLimits included, each with the
    docstring's help; parsed flags rebuild the configs."""
    p = parser()
    helps = {a.dest: a.help for a in p._actions}
    for cls in (PlannerConfig, SearchConfig):
        for name, text in cli.attribute_docs(cls).items():
            if name != "kinematics":
                assert name in helps and text.split()[0] in helps[name], name
    for name in cli.attribute_docs(SearchConfig().kinematics.__class__):
        assert name in helps
    args = p.parse_args(["--method", "kin", "--reach-factor", "0.7", "--no-adjust",
                         "--max-rollouts", "3"])
    sc = cli.config_from_args(SearchConfig, args)
    assert sc.method == "kin" and sc.kinematics.reach_factor == 0.7 and sc.max_rollouts == 3
    pc = cli.config_from_args(PlannerConfig, args, max_candidates=1, plants=1, verify_cores=0)
    assert not pc.adjust and pc.max_candidates == 1


def test_default_batching_per_backend():
    assert cli.default_batching(100, backend="cpu") == cli.Batching(1, 1, 1)
    assert cli.default_batching(100, backend="gpu", plants=1) == cli.Batching(100, 8, 1)
    assert cli.default_batching(1000, backend="gpu", plants=1) == cli.Batching(128, 8, 1)
    assert cli.default_batching(5000, max_candidates=1, backend="gpu",
                                plants=1) == cli.Batching(1024, 1, 1)
    # robust verification's plants shrink the lock-step batch: a call stays 1 024 rollouts
    assert cli.default_batching(1000, backend="gpu") == cli.Batching(8, 8, 16)
    assert cli.default_batching(5000, max_candidates=1, backend="gpu") == cli.Batching(64, 1, 16)
    assert cli.default_batching(1, backend="gpu") == cli.Batching(1, 1, 16)
    assert cli.default_batching(50, batch_envs=1, backend="gpu") == cli.Batching(1, 1, 16)
    assert cli.default_batching(50, backend="cpu", plants=4, cores=1) == cli.Batching(1, 1, 4)


def test_default_batching_splits_cpu_calls_across_cores():
    """On a CPU a call of several rollouts is split across as many cores as it has rollouts
    (up to the cores); one rollout, one core, an accelerator or the user's 0: not split."""
    assert cli.default_batching(1, backend="cpu", plants=8, cores=2) == cli.Batching(1, 1, 8, 2)
    assert cli.default_batching(1, backend="cpu", plants=8, cores=16) == cli.Batching(1, 1, 8, 8)
    assert cli.default_batching(9, backend="cpu", batch_envs=4, plants=8,
                                cores=16) == cli.Batching(4, 1, 8, 16)
    assert cli.default_batching(1, backend="cpu", cores=16) == cli.Batching(1, 1, 1, 0)
    assert cli.default_batching(1, backend="cpu", plants=8, cores=1) == cli.Batching(1, 1, 8, 0)
    assert cli.default_batching(1, backend="cpu", plants=8, cores=16,
                                verify_cores=0) == cli.Batching(1, 1, 8, 0)
    assert cli.default_batching(1, backend="gpu", cores=16) == cli.Batching(1, 1, 16, 0)
    assert cli.default_batching(1, backend="gpu", verify_cores=16) == cli.Batching(1, 1, 16, 16)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mjxplan.search", *args], capture_output=True,
                          text=True)


def test_cli_exit_status_1_when_no_plan(tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps(one_step_terrain(far=1.0)))
    r = _cli("--terrain", str(path), "--method", "kin", "--no-adjust", "--max-iterations", "50",
             "--out", str(tmp_path / "o"), "--no-picture")
    assert r.returncode == 1, r.stderr
    assert "no plan found" in r.stdout


@pytest.mark.parametrize("content,expect", [
    ("{broken", "not valid JSON"),
    (json.dumps({**one_step_terrain(), "present": [True] * 7 + [False]}),
     "'goal' stone 7 is not present"),
])
def test_cli_bad_terrain_file_one_line_error(tmp_path, content, expect):
    path = tmp_path / "t.json"
    path.write_text(content)
    r = _cli("--terrain", str(path), "--method", "kin", "--no-adjust", "--out", str(tmp_path))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


@pytest.mark.parametrize("args,expect", [
    (["--env-seed", "abc"], "--env-seed"),
    (["--gait", "gallop"], "unknown gait"),
    (["--method", "magic"], "unknown method"),
    (["--size-ratio", "3"], "out of range"),
    (["--size-ratio", "x"], "--size-ratio"),
    (["--env-seed", "0-1", "--video", "v.gif"], "single environment"),
    (["--video", "v.mp4"], "GIF"),
    (["--batch-envs", "0"], "--batch-envs"),
    (["--max-rollouts", "x"], "--max-rollouts"),
    (["--t-feasible", "nan"], "--t-feasible"),
    (["--plants", "0"], "--plants"),
    (["--plants", "2", "--plant-quorum", "3"], "between 1 and the 2 plants"),
    (["--plant", "perfect"], "unknown plant"),
    (["--networks", "/nonexistent"], "no classifier checkpoint for gait 'jump'"),
    (["--verify-cores", "-1"], "--verify-cores"),
    (["--verify-cores", "4096"], "needs as many CPU devices"),
])
def test_cli_bad_arguments_one_line_error(tmp_path, args, expect):
    r = _cli(*args, "--out", str(tmp_path), "--no-adjust")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


def test_a_missing_viz_extra_skips_the_picture(tmp_path, monkeypatch):
    """Without matplotlib the picture is skipped: the search's row and plan are written."""
    import numpy as np

    from mjxplan import records, terrain as terrain_lib, viz
    from mjxplan.search import SearchResult
    from mjxplan.search.__main__ import report

    def no_matplotlib(*args, **kwargs):
        raise ImportError("no matplotlib")

    monkeypatch.setattr(viz, "terrain_png", no_matplotlib)
    t = terrain_lib.from_json(one_step_terrain())
    r = SearchResult(True, np.array([[7, 3, 5, 1]]), np.zeros((1, 4, 3)), 1, 1, 1, 0.1, 0.001, 0)
    setting = records.Setting("jump", 0.5, "kin", False)
    report(tmp_path, 4, t, r, setting, 0.0, draw=True)
    assert (tmp_path / "env4_plan.json").exists() and not (tmp_path / "env4.png").exists()
    assert records.records(tmp_path / "results.csv")[0].plan == [[7, 3, 5, 1]]


def test_host_cores_refused_beside_an_accelerator(monkeypatch):
    """Verification split across the host's CPU cores crashed beside the CUDA backend, so the
    planner refuses it there with one line (it says how to run on the cores instead)."""
    import jax

    from mjxplan.search import Planner
    planner = Planner(PlannerConfig(adjust=False, verify_cores=1))
    assert planner.verify_devices() == jax.local_devices(backend="cpu")[:1]
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="JAX_PLATFORMS=cpu"):
        planner.verify_devices()
    assert Planner(PlannerConfig(adjust=False)).verify_devices() is None
