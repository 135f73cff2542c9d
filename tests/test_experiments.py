"""experiments/: per-cell summaries of the sweep CSV, resumable bookkeeping, CLI errors (no
search runs here: the searches themselves are tested in test_search_*.py)."""

import math
import signal
import subprocess
import sys

import pytest

from experiments import heuristics, stone_size_sweep, sweep
from mjxplan import records


def _rows(path, cell, outcomes, plant=sweep.PLANT):
    """Writes one record per (seed, success, rollouts, seconds, error cm) like sweep.run (on
    ``plant``, with the experiments' networks)."""
    for seed, ok, rollouts, seconds, err in outcomes:
        records.append(path, records.SearchRecord(
            seed, cell.gait, cell.size_ratio, cell.pruning, cell.adjust, cell.alpha, cell.beta,
            ok, 3, rollouts, rollouts, seconds, float(err) if err else math.nan, device="cpu",
            plant=plant, networks=sweep.NETWORKS))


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
    assert "| jump | kin | 7.0 | 1 | 100 | 2.00 | 1.50 | 3 | 0.30 |" in text
    assert "ppo" not in text
    h = sweep.Cell("trot", 0.5, "dyn+adjust", 0.4, 0.2)
    _rows(tmp_path / "heuristics.csv", h, [(0, True, 2, 1.5, "0.3")])
    table = heuristics.table(tmp_path / "heuristics.csv", {0}, 0.5, "dyn+adjust")
    assert "| α=0.4, β=0.2 (ours, 1) | 100% | 2.00 | 1.50 | 3.0 | 0.30 |" in table
    assert "| α=0.4, β=0.2 (paper) | 52% | 3.11 | 13.90 | 513.4 | 1.16 |" in table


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
    assert "| trot | dyn+adjust | 7.0 | 1 | 100 | 2.00 | 1.50 | 3 | 0.30 |" in text
    assert "| trot | ppo | 7.0 | 2 | 50 | - | - | - | - |" in text
    assert text.index("dyn+adjust | 7.0") < text.index("ppo | 7.0")


@pytest.mark.parametrize("main, args, expect", [
    (stone_size_sweep.main, ["--ratios", "0.5,big"], "--ratios must be"),
    (stone_size_sweep.main, ["--ratios", "3"], "out of range"),
    (stone_size_sweep.main, ["--methods", "dyn,fast"], "unknown method 'fast'"),
    (stone_size_sweep.main, ["--gaits", "walk"], "unknown gait 'walk'"),
    (stone_size_sweep.main, ["--plot-only", "--policy", "/nonexistent/ppo.csv"],
     "--policy /nonexistent/ppo.csv: no such file"),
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
    assert ("up to 8 at once" in sweep.footer(path, "Sweep")
            and "2 searches in that wall time, 82.50 s each" in sweep.footer(path, "Sweep"))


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
