"""experiments/: per-cell summaries of the sweep CSV, resumable bookkeeping, CLI errors (no
search runs here: the searches themselves are tested in test_search_*.py)."""

import math
import signal
import subprocess
import sys

import pytest

from experiments import heuristics, stone_size_sweep, sweep
from mjxplan import distributed, networks, records


def _rows(path, cell, outcomes, plant=None, networks_hash=None):
    """Writes one record per (seed, success, rollouts, seconds, error cm) like sweep.run (in
    the cell's experiment setting, on ``plant`` where given, with the shipped networks or
    those of ``networks_hash``)."""
    e = cell.experiment
    for seed, ok, rollouts, seconds, err in outcomes:
        records.append(path, records.SearchRecord(
            seed, cell.gait, cell.size_ratio, cell.pruning, cell.adjust, cell.alpha, cell.beta,
            ok, 3, rollouts, rollouts, seconds, float(err) if err else math.nan, device="cpu",
            plant=plant or e.plant, plants=e.plants or 1, plant_quorum=e.plant_quorum or 1,
            kinematics=e.kinematics, networks=e.networks,
            networks_hash=networks_hash or networks.fingerprint(cell.gait, e.networks,
                                                                cell.pruning, cell.adjust)))


def test_summary_means_are_over_successful_searches(tmp_path):
    path = tmp_path / "s.csv"
    cell = sweep.Cell("jump", 0.5, "dyn+adjust")
    _rows(path, cell, [(0, True, 1, 1.0, "0.2"), (1, True, 3, 3.0, "0.4"),
                       (2, False, 9, 50.0, "")])
    s = sweep.summarize(records.read(path))[cell.key()]
    assert s.searches == 3 and math.isclose(s.success_pct, 200 / 3)
    assert s.rollouts == 2 and s.seconds == 2 and math.isclose(s.contact_error_cm, 0.3)
    assert sweep.summarize(records.read(path), seeds={2})[cell.key()].success_pct == 0
    _rows(path, cell, [(1, False, 7, 9.0, "")])            # seed 1 again: the first row counts
    assert sweep.summarize(records.read(path))[cell.key()] == s
    assert cell.pruning == "dyn" and cell.adjust


def test_tables_from_the_csv(tmp_path):
    cell = sweep.Cell("jump", 0.5, "kin")
    _rows(tmp_path / "stone_size_sweep.csv", cell, [(0, True, 2, 1.5, "0.3")])
    # a search of another setting in the same file stays out of the experiments' tables
    _rows(tmp_path / "stone_size_sweep.csv", cell, [(0, False, 9, 9.0, "")], plant="nominal")
    text = stone_size_sweep.report(tmp_path / "stone_size_sweep.csv", {0}, tmp_path)
    assert "| jump | kin | 7.0 | 1 | 100 | 2.00 | 1.50 | 3 | 0.30 | - |" in text
    assert "ppo" not in text
    h = sweep.Cell("trot", 0.5, "dyn+adjust", 0.4, 0.2)
    _rows(tmp_path / "heuristics.csv", h, [(0, True, 2, 1.5, "0.3")])
    table = heuristics.table(tmp_path / "heuristics.csv", {0}, 0.5, "dyn+adjust")
    assert "| α=0.4, β=0.2 (ours, 1) | 100% | 2.00 | 1.50 | 3.0 | 0.30 |" in table
    assert "| α=0.4, β=0.2 (paper) | 52% | 3.11 | 13.90 | 513.4 | 1.16 |" in table
    # a cell with no successful search has no means: "-", not "nan"
    _rows(tmp_path / "stone_size_sweep.csv", sweep.Cell("jump", 0.4, "kin"),
          [(0, False, 9, 9.0, "")])
    text = stone_size_sweep.report(tmp_path / "stone_size_sweep.csv", {0}, tmp_path)
    assert "| jump | kin | 5.6 | 1 | 0 | - | - | - | - | - |" in text and "nan" not in text
    _rows(tmp_path / "heuristics.csv", sweep.Cell("trot", 0.5, "dyn+adjust", 0.2, 0.2),
          [(0, False, 9, 9.0, "")])
    table = heuristics.table(tmp_path / "heuristics.csv", {0}, 0.5, "dyn+adjust")
    assert "| α=0.2, β=0.2 (ours, 1) | 0% | - | - | - | - |" in table


def test_figure_leaves_out_cells_short_of_half_the_seeds(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from mjxplan import viz
    drawn = {}
    monkeypatch.setattr(viz, "sweep_png", lambda path, curves, labels, paper, title: drawn.update(
        curves=curves, title=title))
    path = tmp_path / "stone_size_sweep.csv"
    _rows(path, sweep.Cell("jump", 0.5, "kin"), [(s, True, 2, 1.5, "0.3") for s in range(2)])
    _rows(path, sweep.Cell("jump", 0.4, "kin"), [(0, False, 9, 9.0, "")])     # 1 of 4 seeds
    text = stone_size_sweep.report(path, {0, 1, 2, 3}, tmp_path)
    assert "| jump | kin | 5.6 | 1 | 0 |" in text                # in the table
    assert drawn["curves"][("jump", "kin")]["side_cm"] == [7.0]  # not in the figure
    assert "1 cell with under 50% of the seeds not drawn" in drawn["title"]


def test_rows_of_other_networks_stay_out_and_are_searched_again(tmp_path, capsys):
    """A row whose networks_hash is not the shipped checkpoints' (a network set retrained
    since) is left out of the table, said so, and its key is not the cell's: a rerun
    searches it again."""
    path = tmp_path / "stone_size_sweep.csv"
    cell = sweep.Cell("jump", 0.5, "dyn+adjust")
    _rows(path, cell, [(0, True, 2, 1.5, "0.3")])
    _rows(path, cell, [(1, False, 9, 9.0, "")], networks_hash="0123456789ab")
    text = stone_size_sweep.report(path, {0, 1}, tmp_path)
    assert "| jump | dyn+adjust | 7.0 | 1 | 100 | 2.00 | 1.50 | 3 | 0.30 | - |" in text
    assert "left out 1 rows" in capsys.readouterr().err
    assert cell.setting.networks_hash == networks.fingerprint("jump", "ideal", "dyn", True)
    done = records.done_keys(path)
    assert cell.setting.key(0) in done and cell.setting.key(1) not in done


def test_policy_rows_join_the_sweep_table(tmp_path):
    """A policy's evaluation rows (mjxplan.rl.evaluate's schema: method ppo, no contact error)
    become the table's ppo rows, success and episodes only, over the sweep's seeds."""
    cell = sweep.Cell("trot", 0.5, "dyn+adjust")
    _rows(tmp_path / "stone_size_sweep.csv", cell, [(0, True, 2, 1.5, "0.3")])
    policy = tmp_path / "ppo.csv"
    for seed, ok in ((0, True), (1, False), (2, True)):        # seed 2: not a sweep seed
        records.append(policy, records.SearchRecord(
            seed, "trot", 0.5, "ppo", False, 0.0, 0.0, ok, 0, 0, 0, 0.01, math.nan,
            device="cpu", plant="nominal", kinematics="none", networks="ppo"))
    text = stone_size_sweep.report(tmp_path / "stone_size_sweep.csv", {0, 1}, tmp_path, policy)
    assert "| trot | dyn+adjust | 7.0 | 1 | 100 | 2.00 | 1.50 | 3 | 0.30 | - |" in text
    assert "| trot | ppo | 7.0 | 2 | 50 | - | - | - | - | - |" in text
    assert text.index("dyn+adjust | 7.0") < text.index("ppo | 7.0")


def test_settings_keep_their_rows_apart(tmp_path):
    """Realistic rows (nominal plant, K = 16, paper envelope) and ideal ones in one CSV: each
    setting's table counts its own, and says which setting and K it shows."""
    path = tmp_path / "stone_size_sweep.csv"
    real = sweep.dataclasses.replace(sweep.SETTINGS["realistic"]).resolved("gpu")
    assert (real.plants, real.plant_quorum) == (16, 12)
    assert sweep.SETTINGS["realistic"].resolved("cpu").plants == 1
    _rows(path, sweep.Cell("jump", 0.3, "dyn", experiment=real), [(0, False, 4, 2.0, "")])
    _rows(path, sweep.Cell("jump", 0.3, "dyn"), [(0, True, 1, 1.0, "0.2")])
    ideal = stone_size_sweep.report(path, {0}, tmp_path)
    assert "| jump | dyn | 4.2 | 1 | 100 |" in ideal and "ideal setting" in ideal
    text = stone_size_sweep.report(path, {0}, tmp_path,
                                   experiment=sweep.SETTINGS["realistic"])
    assert "| jump | dyn | 4.2 | 1 | 0 |" in text
    assert "realistic setting: nominal plant" in text and "K = 16 (quorum 12)" in text


def test_tables_refuse_a_setting_the_csv_lacks_and_mixed_k(tmp_path, capsys):
    """--plot-only on the committed ideal results without --setting ideal is a one-line error
    (not empty tables over the committed ones); so are rows of two K under a setting that
    leaves K to the machine."""
    path = tmp_path / "stone_size_sweep.csv"
    _rows(path, sweep.Cell("jump", 0.5, "dyn"), [(0, True, 1, 1.0, "0.2")])
    assert stone_size_sweep.main(["--plot-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no rows of the realistic setting" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "stone_size_sweep.md").exists()
    for k in (1, 16):
        e = sweep.dataclasses.replace(sweep.SETTINGS["realistic"], plants=k).resolved("gpu")
        _rows(path, sweep.Cell("jump", 0.5, "dyn", experiment=e), [(0, True, 1, 1.0, "0.2")])
    with pytest.raises(ValueError, match="several K"):
        stone_size_sweep.report(path, {0}, tmp_path, experiment=sweep.SETTINGS["realistic"])
    k16 = sweep.dataclasses.replace(sweep.SETTINGS["realistic"], plants=16, plant_quorum=12)
    assert "| jump | dyn | 7.0 | 1 | 100 |" in stone_size_sweep.report(path, {0}, tmp_path,
                                                                      experiment=k16)


def test_setting_options():
    p = stone_size_sweep.parser()
    e = sweep.experiment_of(p.parse_args([]))
    assert (e.name, e.plant, e.kinematics, e.networks, e.plants) == (
        "realistic", "nominal", "paper", "randomized", None)
    e = sweep.experiment_of(p.parse_args(["--setting", "ideal"]))
    assert (e.plant, e.plants, e.kinematics) == ("ideal", 1, "compact")
    e = sweep.experiment_of(p.parse_args(["--plants", "8"]))
    assert (e.name, e.plants, e.resolved("cpu").plant_quorum) == ("realistic", 8, 6)
    assert sweep.experiment_of(p.parse_args(["--kinematics", "compact"])).name == "custom"
    cell = sweep.Cell("jump", 0.5, "dyn", experiment=e.resolved("cpu"))
    assert cell.setting.plants == 8 and cell.setting.kinematics == "paper"
    with pytest.raises(ValueError, match="resolve"):
        sweep.Cell("jump", 0.5, "dyn", experiment=sweep.SETTINGS["realistic"]).setting


@pytest.mark.parametrize("main, args, expect", [
    (stone_size_sweep.main, ["--ratios", "0.5,big"], "--ratios must be"),
    (stone_size_sweep.main, ["--ratios", "3"], "out of range"),
    (stone_size_sweep.main, ["--methods", "dyn,fast"], "unknown method 'fast'"),
    (stone_size_sweep.main, ["--gaits", "walk"], "unknown gait 'walk'"),
    (stone_size_sweep.main, ["--plot-only", "--policy", "/nonexistent/ppo.csv"],
     "--policy /nonexistent/ppo.csv: no such file"),
    (stone_size_sweep.main, ["--setting", "ideal", "--plants", "8"], "ideal plant"),
    (stone_size_sweep.main, ["--plants", "4", "--plant-quorum", "5"], "quorum must be"),
    (stone_size_sweep.main, ["--kinematics", "loose"], "loose"),
    (heuristics.main, ["--plant", "heavy"], "heavy"),
    (heuristics.main, ["--seeds", "x"], "--seeds must be"),
    (heuristics.main, ["--method", "dyn+magic"], "unknown method"),
])
def test_bad_arguments_one_line_error(main, args, expect, tmp_path, capsys):
    assert main([*args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1


def test_sweep_time_counts_concurrent_runs_once(tmp_path):
    """Runs that overlap in time (processes filling one CSV together) count once; the
    older minute-stamped rows add up."""
    path = tmp_path / "s.csv"
    runs = sweep.runs_path(path)
    for date, secs in (("2026-12-13 10:00:00", 100), ("2026-12-13 10:00:30", 60),
                       ("2026-12-13 10:05:00", 10), ("2026-12-13 09:00", 7)):
        records.append_row(runs, sweep.RUN_FIELDS, [date, "gpu", "abc", "jump", "True", "0.5",
                                               "dyn", "0/0", 1, 1, 1, secs, 0])
    seconds, machines = sweep.sweep_seconds(path)
    assert seconds == 100 + 30 + 10 + 7 and machines == ["gpu"]
    assert "verification budget per search: none." in sweep.footer(path, "Sweep")
    records.append_row(runs, sweep.RUN_FIELDS, ["2026-12-13 11:00:00", "gpu", "abc", "jump", "True",
                                           "0.5", "dyn", "0/0", 1, 1, 1, 5, 0, 32])
    assert "budget per search: 32 rollouts / none." in sweep.footer(path, "Sweep")
    assert "lock step" not in sweep.footer(path, "Sweep")
    records.append_row(runs, sweep.RUN_FIELDS, ["2026-12-13 12:00:00", "gpu", "abc", "jump", "True",
                                           "0.5", "dyn", "0/0", 2, 8, 1, 13, 0, ""])
    for seed in (0, 1, 1):                              # seed 1 twice: counted once
        records.append(path, records.SearchRecord(seed, "jump", 0.5, "dyn", False, 0, 0, True,
                                                  1, 1, 1, 1.0, 0.1, device="gpu"))
    assert ("up to 8 at once, on gpu:" in sweep.footer(path, "Sweep")
            and "2 searches in that wall time, 82.50 s each" in sweep.footer(path, "Sweep"))
    records.append_row(runs, sweep.RUN_FIELDS, ["2026-12-13 13:00:00", "cpu", "abc", "jump",
                                           "True", "0.5", "dyn", "0/0", 1, 1, 1, 20, 0, ""])
    assert "up to 8 at once, on gpu (one at a time on cpu):" in sweep.footer(path, "Sweep")


def test_sigterm_records_the_running_group_and_exits():
    """The handler runs the running group's hook (its runs row) and exits 143 at once."""
    code = ("import time; from experiments import sweep; "
            "sweep._STOP_HOOK.append(lambda: print('recorded', flush=True)); "
            "sweep.stop_on_sigterm(); print('ready', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 143 and out.strip() == "recorded"


def test_robustness_joins_the_sweep_table(tmp_path):
    """Measured robustness rows (experiments.robustness's file) become the cell's plan
    robustness: the mean over its found plans that have one."""
    from experiments import robustness
    path = tmp_path / "stone_size_sweep.csv"
    cell = sweep.Cell("jump", 0.5, "dyn")
    _rows(path, cell, [(0, True, 1, 1.0, "0.2"), (1, True, 1, 1.0, "0.2"),
                       (2, False, 3, 2.0, "")])
    rows = records.read(path)
    for r, value in zip(rows[:2], (0.5, 1.0)):
        records.append_row(robustness.robustness_path(path), robustness.FIELDS,
                           [*records.key_of(r), 64, 1, int(64 * value), value, "cpu", ""])
    measured = robustness.read(path)
    assert robustness.mean_robustness(rows, measured) == 0.75
    assert math.isnan(robustness.mean_robustness(rows[2:], measured))
    text = stone_size_sweep.report(path, {0, 1, 2}, tmp_path)
    assert "| jump | dyn | 7.0 | 3 | 67 | 1.00 | 1.00 | 3 | 0.20 | 75 |" in text
    assert "of 64 fresh randomized plants" in text
    # another number of plants into the same file is refused, before any rollout
    with pytest.raises(ValueError, match="measured on 64 plants from seed 1"):
        robustness.measure(path, plants=8)


@pytest.mark.slow
def test_robustness_measures_a_found_plan_once(tmp_path):
    """A straight plan written as a found search row is verified on 2 fresh plants; the rerun
    measures nothing."""
    from experiments import robustness
    from mjxplan import terrain as terrain_lib
    seed = 6
    plan = terrain_lib.straight_plan(terrain_lib.from_seed(seed, 0.5))
    assert plan is not None
    path = tmp_path / "s.csv"
    records.append(path, records.SearchRecord(
        seed, "jump", 0.5, "kin", False, 0.0, 0.0, True, 3, 1, 1, 1.0, 0.2,
        plan=[list(map(int, p)) for p in plan], device="cpu", plant="nominal"))
    assert robustness.measure(path, plants=2, batch_plans=1, progress=lambda *_: None) == 1
    got = robustness.read(path)
    assert list(got.values())[0] in (0.0, 0.5, 1.0)
    assert robustness.measure(path, plants=2, batch_plans=1, progress=lambda *_: None) == 0


def test_robustness_cli_errors(tmp_path, capsys):
    from experiments import robustness
    assert robustness.main(["--results", str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert robustness.main(["--results", str(bad)]) == 2
    assert "not a records CSV" in capsys.readouterr().err.strip()
    path = tmp_path / "ok.csv"
    records.append(path, records.SearchRecord(0, "jump", 0.5, "kin", False, 0.0, 0.0, False,
                                              0, 0, 1, 1.0, 0.0))
    with pytest.raises(SystemExit) as exit_:
        robustness.main(["--results", str(path), "--num-processes", "2"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--coordinator" in err, err


def test_robustness_processes_share_the_plans(tmp_path, monkeypatch):
    """Process i of N takes the i-th, i + N-th, ... found plan of the whole list, whatever is
    done already: process 0 of 2, whose plans (seeds 0, 2, 4) are measured, has nothing left
    and measures nothing (no rollout, no compilation), though seeds 1 and 3 are not done."""
    from experiments import robustness
    path = tmp_path / "s.csv"
    for seed in range(5):
        records.append(path, records.SearchRecord(seed, "jump", 0.5, "kin", False, 0.0, 0.0,
                                                  True, 1, 1, 1, 1.0, 0.2, plan=[[0, 1, 2, 3]]))
    for r in records.read(path):
        if int(r["env_seed"]) % 2 == 0:
            records.append_row(robustness.robustness_path(path), robustness.FIELDS,
                               [*records.key_of(r), 64, 1, 32, 0.5, "cpu", ""])
    monkeypatch.setattr(distributed, "process_index", lambda: 0)
    monkeypatch.setattr(distributed, "process_count", lambda: 2)
    assert robustness.measure(path, progress=lambda *_: None) == 0


def test_robustness_table_pivots_cells_and_counts_the_unmeasured():
    """One row per gait and method, one column per stone side (smallest first): the mean
    robustness of the measured found plans, with (measured / found) where some are missing."""
    def row(seed, ratio, method, success):
        return {"env_seed": str(seed), "gait": "jump", "size_ratio": ratio, "method": method,
                "adjust": "False", "alpha": "0", "beta": "0", "success": success,
                **{f: "" for f in records.KEY_FIELDS[7:]}}
    rows = [row(0, "0.5", "kin", "1"), row(1, "0.5", "kin", "1"), row(2, "0.5", "kin", "0"),
            row(0, "0.3", "kin", "1"), row(0, "0.3", "dyn", "1")]
    by_cell = {}
    for r in rows:
        by_cell.setdefault(sweep.row_key(r), []).append(r)
    key = records.key_of
    measured = {key(rows[0]): 0.25, key(rows[3]): 0.5, key(rows[4]): 1.0}
    text = stone_size_sweep.robustness_table(by_cell, measured, {"0.5": 7.0, "0.3": 4.2})
    lines = text.splitlines()
    assert lines[2] == "| gait | method | 4.2 | 7.0 cm |"
    assert lines[4:] == ["| jump | kin | 50 | 25 (1/2) % |", "| jump | dyn | 100 | - % |"]
