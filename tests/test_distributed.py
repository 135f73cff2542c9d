"""Several processes (``mjxplan.distributed``): set-up errors, the handshake, seed shares, part
files and their merge, and two CPU processes on localhost against one.

The fast tests run no JAX computation. The ``slow`` ones start two processes of the real
commands (``XLA_FLAGS=--xla_force_host_platform_device_count=2`` each, a free port), each
compiling a collection round or a verification (minutes on the 2-core CPU), and compare what
they write with a one-process run: the collection with one process of four devices (the same
per-device batch: ``collect``'s module docstring), the search with one process.
"""

import csv
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mjxplan import collect, dataset, distributed, records

ROOT = Path(__file__).resolve().parents[1]
#: The smallest collection of four environments (one per device of 2 x 2 or 1 x 4): 3 rounds.
TINY = ["--gait", "jump", "--transitions", "20", "--num-envs", "4", "--plan-length", "2",
        "--seed", "3", "--no-progress"]
TINY_CONFIG = collect.CollectConfig(gait="jump", transitions=20, num_envs=4, plan_length=2,
                                    seed=3)
#: A cheap search: kinematic pruning, no adjustment (no networks), three rollouts at most, on
#: the ideal plant (the experiments'; measured: with one rollout, seeds 0-3 all ended unsolved).
SEARCH = ["--method", "kin", "--no-adjust", "--plant", "ideal", "--max-rollouts", "3",
          "--max-iterations", "200", "--no-picture"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    return {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
            "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}


def _start(module: str, args: list[str], n: int, port: int, logs: Path,
           timeout: float = 900) -> list[subprocess.Popen]:
    """``n`` processes of ``python -m module args`` joined at localhost:``port``."""
    logs.mkdir(parents=True, exist_ok=True)
    procs = []
    for i in range(n):
        out = open(logs / f"p{i}.log", "w")
        procs.append(subprocess.Popen(
            [sys.executable, "-m", module, *args, "--coordinator", f"localhost:{port}",
             "--num-processes", str(n), "--process-id", str(i), "--distributed-timeout",
             str(timeout)], cwd=ROOT, env=_env(2), stdout=out, stderr=subprocess.STDOUT))
    return procs


def _wait(procs, logs: Path, timeout: float = 1500, ok=(0,)) -> None:
    """Waits for every process; each must exit with a status in ``ok`` (the others are
    killed as soon as one does not)."""
    try:
        for i, p in enumerate(procs):
            try:
                rc = p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                rc = "none: it hung"
            assert rc in ok, f"process {i} exit {rc}:\n{(logs / f'p{i}.log').read_text()[-3000:]}"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _one_line_error(r: subprocess.CompletedProcess, prog: str, expect: str) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: ") and expect in lines[0], \
        r.stderr[-2000:]


# --------------------------------------------------------------------------------------------
# Set-up errors: one line, exit 2, within the timeout (no JAX computation).


@pytest.mark.parametrize("flags,expect", [
    (["--num-processes", "2", "--process-id", "2", "--coordinator", "localhost:1"],
     "--process-id must be between 0 and --num-processes - 1 = 1, got 2"),
    (["--num-processes", "0"], "--num-processes must be positive"),
    (["--num-processes", "2", "--coordinator", "localhost"], "--coordinator must be HOST:PORT"),
    (["--num-processes", "2", "--coordinator", "host:99999"], "--coordinator must be HOST:PORT"),
    (["--num-processes", "2"], "needs --coordinator"),
    (["--coordinator", "localhost:1234"], "--coordinator needs --num-processes"),
    (["--distributed", "auto", "--num-processes", "2"], "takes the set-up from the cluster"),
    (["--num-processes", "x"], "--num-processes must be an integer"),
])
def test_bad_setups_are_one_line_errors(tmp_path, flags, expect):
    r = subprocess.run([sys.executable, "-m", "mjxplan.collect", "--out", str(tmp_path / "d"),
                        *flags], capture_output=True, text=True, cwd=ROOT, env=_env(1),
                       timeout=120)
    _one_line_error(r, "python -m mjxplan.collect", expect)


@pytest.mark.parametrize("module,prog,extra", [
    ("mjxplan.collect", "python -m mjxplan.collect", ["--out", "{tmp}/d"]),
    ("mjxplan.search", "python -m mjxplan.search", ["--out", "{tmp}/s"]),
    ("experiments.stone_size_sweep", "python -m experiments.stone_size_sweep",
     ["--out", "{tmp}/e"]),
    ("experiments.heuristics", "python -m experiments.heuristics", ["--out", "{tmp}/e"]),
])
def test_unreachable_coordinator_is_a_one_line_error_within_the_timeout(tmp_path, module, prog,
                                                                        extra):
    """Process 1 with nobody at the coordinator's address, and process 0 with nobody joining:
    each gives up after ``--distributed-timeout`` with one line (jax.distributed.initialize
    alone aborts with a C++ stack trace there)."""
    port = _free_port()
    base = [sys.executable, "-m", module, *[a.format(tmp=tmp_path) for a in extra],
            "--coordinator", f"localhost:{port}", "--num-processes", "2",
            "--distributed-timeout", "2"]
    t0 = time.monotonic()
    r = subprocess.run(base + ["--process-id", "1"], capture_output=True, text=True, cwd=ROOT,
                       env=_env(1), timeout=120)
    _one_line_error(r, prog, f"no coordinator at localhost:{port} within 2 s")
    r = subprocess.run(base + ["--process-id", "0"], capture_output=True, text=True, cwd=ROOT,
                       env=_env(1), timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and lines[0].startswith("process 0: waiting for 1 other"), r.stderr
    assert len(lines) == 2 and lines[1] == (
        f"{prog}: error: only 1 of 2 processes joined within 2 s (missing process id(s) 1)")
    assert time.monotonic() - t0 < 100


def _handshakes(setups: list[distributed.Setup]) -> list[str | None]:
    """Runs ``distributed.handshake`` of each set-up in its own thread; each one's error."""
    errors: list[str | None] = [None] * len(setups)

    def run(i):
        try:
            distributed.handshake(setups[i])
        except distributed.SetupError as e:
            errors[i] = str(e)
    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(setups))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a handshake hung"
    return errors


def test_handshake_meets_every_process_and_names_what_is_wrong():
    port = _free_port()
    addr = f"localhost:{port}"
    assert _handshakes([distributed.Setup(addr, 3, i, timeout=20) for i in (2, 0, 1)]) == [
        None] * 3
    # the port is free again afterwards (JAX's service binds it next)
    with socket.create_server(("", port)):
        pass
    errors = _handshakes([distributed.Setup(addr, 2, 0, timeout=20),
                          distributed.Setup(addr, 3, 1, timeout=20)])
    assert errors == ["process 1 was started with --num-processes 3, process 0 with 2"] * 2
    errors = _handshakes([distributed.Setup(addr, 3, 0, timeout=5),
                          distributed.Setup(addr, 3, 1, timeout=5),
                          distributed.Setup(addr, 3, 1, timeout=5)])
    assert errors[0] == "two processes were started with --process-id 1", errors
    assert errors.count(errors[0]) >= 2 and all(errors), errors     # nobody goes on


def test_share_gives_every_seed_to_one_process(monkeypatch):
    seeds = list(range(11))
    shares = []
    for i in range(3):
        monkeypatch.setattr(distributed, "process_index", lambda i=i: i)
        monkeypatch.setattr(distributed, "process_count", lambda: 3)
        shares.append(distributed.share(seeds))
    assert shares[0] == [0, 3, 6, 9] and sorted(sum(shares, [])) == seeds


# --------------------------------------------------------------------------------------------
# Part files and their merge (no JAX computation: arrays written by hand).


def _arrays(rows: int, offset: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(offset)
    return {k: (rng.random((rows,) + shape) > 0.5 if dtype == np.bool_
                else rng.random((rows,) + shape).astype(dtype))
            for k, (shape, dtype) in dataset.FIELDS.items()}


def test_parts_of_a_round_merge_into_its_whole_shard(tmp_path):
    """A round's parts (environments [0, 2) and [2, 4) of 4, two transitions each) tile it and
    merge in environment order; a round missing a part stays unmerged and not done; a whole
    shard wins over stale parts, which the merge removes."""
    cfg, out = TINY_CONFIG, tmp_path
    a, b = _arrays(4, 0), _arrays(4, 1)
    dataset.write_shard(collect.part_path(out, 0, 2, 4), b)          # written out of order
    dataset.write_shard(collect.part_path(out, 0, 0, 2), a)
    dataset.write_shard(collect.part_path(out, 1, 0, 2), a)          # round 1: half of it
    dataset.write_shard(dataset.shard_path(out, 2), _arrays(8, 2))   # round 2: whole ...
    dataset.write_shard(collect.part_path(out, 2, 0, 2), a)          # ... and a stale part
    (out / "shard_00001.envs2-4.npz.tmp.npz").write_bytes(b"killed mid-write")
    assert collect.round_files(out, cfg, 0) == [collect.part_path(out, 0, 0, 2),
                                               collect.part_path(out, 0, 2, 4)]
    assert collect.round_files(out, cfg, 1) is None
    assert collect.merge_parts(out, cfg) == 1
    merged = dataset.read_shard(dataset.shard_path(out, 0))
    for k in dataset.FIELDS:
        np.testing.assert_array_equal(merged[k], np.concatenate([a[k], b[k]]))
    names = sorted(p.name for p in out.iterdir())
    assert names == ["shard_00000.npz", "shard_00001.envs0-2.npz",
                     "shard_00001.envs2-4.npz.tmp.npz", "shard_00002.npz"], names
    assert collect.round_files(out, cfg, 1) is None


# --------------------------------------------------------------------------------------------
# Records merge.


def test_records_merge_joins_per_process_files_once(tmp_path):
    def rec(seed, ok):
        return records.SearchRecord(seed, "jump", 0.5, "kin", False, 0, 0, ok, 3, 1, 1, 0.5,
                                    0.1, device="cpu")
    for name, seeds in (("p0.csv", (0, 2)), ("p1.csv", (1, 3, 2))):
        for s in seeds:
            records.append(tmp_path / name, rec(s, s != 3))
    out = tmp_path / "results.csv"
    assert records.main(["merge", str(out), str(tmp_path / "p0.csv"),
                         str(tmp_path / "p1.csv")]) == 0
    assert [r["env_seed"] for r in records.read(out)] == ["0", "2", "1", "3"]
    assert records.merge(out, [tmp_path / "p1.csv"]) == 0                  # again: nothing
    with open(out) as f:
        assert next(csv.reader(f)) == list(records.FIELDS)
    r = subprocess.run([sys.executable, "-m", "mjxplan.records", "merge", str(out),
                        str(tmp_path / "none.csv")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "does not exist" in r.stderr


# --------------------------------------------------------------------------------------------
# Two processes against one (slow: each process compiles).

# robot.load places its MJX models on this process's device (jax.local_devices()[0]): with
# put_model's default, jax.devices()[0], process 1 could not read them (measured). The three
# tests below passed on a copy of the tree with that change (2-core CPU shared with other jobs:
# collection and kill 15.5 min together, kill and search 17.5 min).


@pytest.fixture(scope="module")
def one_process_dataset(tmp_path_factory):
    """The tiny dataset from one process of four devices."""
    out = tmp_path_factory.mktemp("one") / "ds"
    r = subprocess.run([sys.executable, "-m", "mjxplan.collect", *TINY, "--out", str(out)],
                       cwd=ROOT, env=_env(4), capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    return dataset.load(out)[0]


def _assert_same_dataset(out: Path, reference: dict) -> None:
    names = sorted(p.name for p in out.iterdir())
    assert names == ["manifest.json"] + [dataset.shard_path(out, k).name
                                         for k in range(TINY_CONFIG.rounds)], names
    arrays, manifest = dataset.load(out)
    assert manifest["num_envs"] == 4 and len(arrays["label"]) == 20
    for k in dataset.FIELDS:
        np.testing.assert_array_equal(arrays[k], reference[k], err_msg=k)


@pytest.mark.slow
def test_two_processes_collect_the_one_process_dataset(tmp_path, one_process_dataset):
    out, logs = tmp_path / "ds", tmp_path / "logs"
    _wait(_start("mjxplan.collect", [*TINY, "--out", str(out)], 2, _free_port(), logs), logs)
    _assert_same_dataset(out, one_process_dataset)
    report = (logs / "p0.log").read_text()
    assert "devices                               4 x cpu (2 processes)" in report, report
    assert "transitions" not in (logs / "p1.log").read_text()         # process 0 reports


@pytest.mark.slow
def test_a_killed_process_resumes_without_losing_or_repeating_a_round(tmp_path,
                                                                      one_process_dataset):
    """Process 1 is killed (SIGKILL) once it has written its part of the first round; the
    job's other process stops too, then the same command runs again: every round once, equal
    to the one-process dataset."""
    out, logs = tmp_path / "ds", tmp_path / "logs"
    args = [*TINY, "--out", str(out)]
    procs = _start("mjxplan.collect", args, 2, _free_port(), logs)
    first = collect.part_path(out, 0, 2, 4)
    deadline = time.monotonic() + 1500
    while not first.exists() and time.monotonic() < deadline:
        assert procs[1].poll() is None, (logs / "p1.log").read_text()[-3000:]
        time.sleep(0.05)
    procs[1].send_signal(signal.SIGKILL)
    procs[1].wait()
    # Process 0 stops too, as JAX decides: measured, its next round fails (Gloo: connection
    # reset), a one-line error and exit 1 at once (distributed.abandon).
    try:
        rc = procs[0].wait(timeout=150)
        log = (logs / "p0.log").read_text()
        assert rc == 1 and "\nerror: the collection across 2 processes stopped" in log, (
            rc, log[-3000:])
        assert "Traceback" not in log and "heartbeat timeout" not in log, log[-3000:]
    except subprocess.TimeoutExpired:           # or it waits: a scheduler ends it, SIGTERM
        procs[0].send_signal(signal.SIGTERM)    # stops it (JAX's preemption notifier only
        assert procs[0].wait(timeout=60) == -signal.SIGTERM          # logged it)
    written = sorted(p.name for p in out.glob("shard_*.npz"))
    assert collect.part_path(out, 0, 2, 4).name in written
    assert not (out / "shard_00002.npz").exists()                     # stopped mid-collection
    _wait(_start("mjxplan.collect", args, 2, _free_port(), tmp_path / "logs2"),
          tmp_path / "logs2")
    _assert_same_dataset(out, one_process_dataset)


def _rows(path: Path) -> list[tuple]:
    """The rows' key and outcome fields (not wall time, device or commit), by seed."""
    keep = [f for f in records.FIELDS if f not in ("wall_seconds", "device", "commit")]
    return sorted(tuple(r[f] for f in keep) for r in records.read(path))


@pytest.mark.slow
def test_two_processes_search_the_one_process_rows(tmp_path):
    seeds = ["--env-seed", "0-3", *SEARCH]
    logs = tmp_path / "logs"
    _wait(_start("mjxplan.search", [*seeds, "--out", str(tmp_path / "two")], 2, _free_port(),
                 logs), logs, ok=(0, 1))                  # 1: no plan among its seeds
    r = subprocess.run([sys.executable, "-m", "mjxplan.search", *seeds, "--out",
                        str(tmp_path / "one")], cwd=ROOT, env=_env(2), capture_output=True,
                       text=True, timeout=1500)
    assert r.returncode in (0, 1), r.stderr[-3000:]
    two, one = _rows(tmp_path / "two" / "results.csv"), _rows(tmp_path / "one" / "results.csv")
    assert len(one) == 4 and two == one
    p0, p1 = (logs / "p0.log").read_text(), (logs / "p1.log").read_text()
    found = sum(row[records.FIELDS.index("success")] == "1" for row in one)
    assert f"{found} / 4 plans found over 2 processes; 4 of the 4 seeds in" in p0, p0
    searched = lambda log: re.findall(r"^env(\d+): ", log, re.M)      # noqa: E731
    assert searched(p0) == ["0", "2"] and searched(p1) == [], (p0, p1)   # process 0 prints


def test_experiments_run_this_process_share_and_count_every_process(monkeypatch, capsys):
    """``sweep.run_share``: process 1 of 2 runs the seeds 1, 3, ... of every cell, prints
    nothing, and returns the searches of both processes (gathered)."""
    import argparse

    from experiments import sweep
    calls = []

    def run(cells, seeds, csv_path, *options, progress):
        calls.append((cells, seeds, options))
        progress("a line process 1 must not print")
        return len(cells) * len(seeds)
    monkeypatch.setattr(sweep, "run", run)
    monkeypatch.setattr(distributed, "process_index", lambda: 1)
    monkeypatch.setattr(distributed, "process_count", lambda: 2)
    monkeypatch.setattr(distributed, "allgather", lambda v: np.stack([v + 5, v]))
    args = argparse.Namespace(batch_envs=None, max_iterations=50, max_candidates=1,
                              max_rollouts=None)
    cells = [sweep.Cell("jump", 0.5, "kin"), sweep.Cell("jump", 0.5, "dyn")]
    assert sweep.run_share(cells, list(range(7)), Path("x.csv"), args) == 2 * 3 + (2 * 3 + 5)
    assert calls == [(cells, [1, 3, 5], (None, 50, 1, None))]
    assert capsys.readouterr().out == ""


_JOIN = """
import sys, time
from mjxplan import distributed
distributed.initialize(distributed.Setup(sys.argv[1], 2, int(sys.argv[2]), timeout=60))
print("joined", flush=True)
time.sleep(300)
"""


def test_sigterm_still_stops_a_joined_process():
    """After ``jax.distributed.initialize`` (whose preemption notifier only logs SIGTERM),
    SIGTERM ends the process: ``distributed.initialize`` restored its handling."""
    addr = f"localhost:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", _JOIN, addr, str(i)], cwd=ROOT,
                              env=_env(1), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True) for i in (0, 1)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "joined"
        procs[0].send_signal(signal.SIGTERM)
        assert procs[0].wait(timeout=30) == -signal.SIGTERM
    finally:
        for p in procs:
            p.kill()
            p.wait()


_LOAD_ALONE = """
import sys, time
from mjxplan import distributed, networks
distributed.initialize(distributed.Setup(sys.argv[1], 2, int(sys.argv[2]), timeout=60))
if distributed.process_index() == 1:
    networks.load_default("trot", "predictor")
    print("loaded", flush=True)
else:
    time.sleep(45)
distributed.barrier("test: the load is done")
print("done", flush=True)
"""


@pytest.mark.slow
def test_one_process_loads_a_checkpoint_while_the_other_does_not():
    """``networks.load`` involves its own process alone: process 1 loads a network while
    process 0 sleeps 45 s (orbax's default read syncs every process, and failed after gloo's
    30 s timeout when one process loaded alone: ``experiments.robustness``, two processes)."""
    addr = f"localhost:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", _LOAD_ALONE, addr, str(i)], cwd=ROOT,
                              env=_env(1), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for i in (0, 1)]
    try:
        outs = [p.communicate(timeout=180) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], [err[-2000:] for _, err in outs]
    assert outs[1][0].split() == ["loaded", "done"] and outs[0][0].split() == ["done"]
