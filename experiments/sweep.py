"""What the experiment scripts share: running search cells over seeds into a resumable CSV,
and summarising it.

A *cell* is one search setting (gait, stone size ratio, method, adjustment, alpha, beta). ``run``
searches every (cell, seed) not yet in the CSV, the cells of one gait and adjustment together:
one compilation (one ``Planner``, a ``SearchConfig`` per cell) and one lock-step batch across
cells and seeds (``Planner.search_many``). It appends one ``records.SearchRecord`` per search as
it ends, so an interrupted sweep keeps every finished search and a rerun does the rest; several
processes may fill one CSV.
Each group's process time (compilation included) goes to a ``*_runs.csv`` beside it, so the
sweep's wall time adds up across resumed runs, concurrent processes and machines.

Several processes (``--coordinator HOST:PORT --num-processes N --process-id I``, or
``--distributed auto``; ``mjxplan.distributed``): ``run_share`` partitions the seeds
(``distributed.share``), every process appending to the one CSV; process 0 prints progress and
writes the tables once every process is done.

Summary statistics follow the paper: success rate over all searches; verification rollouts
("#NMPC calls"), search time, iterations and contact error are means over the successful
searches (what it took to find a feasible plan).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import functools
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from mjxplan import cli
from mjxplan import distributed
from mjxplan import gait as gait_lib
from mjxplan import records
from mjxplan import search as search_lib
from mjxplan import terrain as terrain_lib

DATE_FORMAT = "%Y-%m-%d %H:%M:%S"           # UTC, when a group's run ended
#: One row per run of a group of cells (one gait and adjustment, searched together).
RUN_FIELDS = ("date", "machine", "commit", "gait", "adjust", "size_ratios", "methods",
              "alpha_beta", "searches", "batch_envs", "max_candidates", "process_seconds",
              "compile_seconds", "max_rollouts")        # the last one added later: older
                                                        # files' rows end before it
#: Method labels of the paper's figure (``records.method_label``): pruning, with or without
#: target adjustment.
METHODS = {records.method_label(m, a): (m, a) for m in ("kin", "dyn") for a in (False, True)}
#: The paper's Table 2 (smallest stones, 7 cm; dyn + adjust): success %, #NMPC calls,
#: time s, iterations, contact error cm.
PAPER_TABLE2 = {("jump", 0.0, 0.0): (80, 5.27, 12.05, 270.4, 1.25),
                ("jump", 0.2, 0.4): (77, 2.54, 4.61, 107.7, 1.14),
                ("trot", 0.0, 0.0): (56, 3.6, 14.5, 360.5, 1.19),
                ("trot", 0.4, 0.2): (52, 3.11, 13.9, 513.4, 1.16)}


@dataclasses.dataclass(frozen=True)
class ExperimentSetting:
    """What the experiments' searches verify on and prune with, recorded in every row.

    Attributes:
      name: the setting's name in tables (``SETTINGS``' key, or ``custom``).
      plant: the plant candidates are verified on first (``PlannerConfig.plant``).
      kinematics: the kinematic envelope (paper or compact).
      networks: the network set (``PlannerConfig.networks``).
      plants: K, plants per candidate (robust verification); None: the backend's default
        (``cli.default_batching``: 1 on a CPU, ``cli.ACCELERATOR_PLANTS`` on an accelerator),
        decided by ``resolved``.
      plant_quorum: plants that must succeed (None: ``verify.default_quorum(K)``).
    """

    name: str
    plant: str
    kinematics: str
    networks: str
    plants: int | None = 1
    plant_quorum: int | None = None

    def resolved(self, backend: str | None = None) -> "ExperimentSetting":
        """The setting with K and the quorum decided for ``backend`` (default JAX's)."""
        from mjxplan import verify as verify_lib
        k = self.plants or cli.default_batching(1, plants=None, backend=backend).plants
        q = verify_lib.check_plants(self.plant, k, self.plant_quorum)
        return dataclasses.replace(self, plants=k, plant_quorum=q)

    def describe(self) -> str:
        k = "K as the machine chose" if self.plants is None else (
            f"K = {self.plants}" + (f", quorum {self.plant_quorum}" if self.plant_quorum
                                    and self.plants > 1 else ""))
        return (f"{self.name} setting: {self.plant} plant, {k}, {self.kinematics} envelope, "
                f"{self.networks} networks")


#: The experiments' settings: ``ideal``, the committed results' (the controller's own model
#: measured exactly, one plant, the compact envelope, networks trained on the ideal plant);
#: ``realistic`` (issue 21): the nominal plant, robust verification with the machine's K,
#: the paper's envelope, the networks trained on randomized plants.
SETTINGS = {"ideal": ExperimentSetting("ideal", "ideal", "compact", "ideal", 1, 1),
            "realistic": ExperimentSetting("realistic", "nominal", "paper", "randomized", None,
                                           None)}


@dataclasses.dataclass(frozen=True)
class Cell:
    gait: str
    size_ratio: float
    method: str                 # a key of METHODS
    alpha: float = 0.0
    beta: float = 0.0
    experiment: ExperimentSetting = SETTINGS["ideal"]

    @property
    def pruning(self) -> str:
        return METHODS[self.method][0]

    @property
    def adjust(self) -> bool:
        return METHODS[self.method][1]

    def key(self) -> tuple[str, ...]:
        """The cell's key in summaries: gait, ratio, method label, alpha, beta."""
        return (self.gait, f"{self.size_ratio:g}", self.method, f"{self.alpha:g}",
                f"{self.beta:g}")

    @functools.cached_property
    def setting(self) -> records.Setting:
        """The cell's search setting (its records' shared fields; K decided, ``resolved``),
        the networks' fingerprint read once per cell."""
        e = self.experiment
        if e.plants is None or e.plant_quorum is None:
            raise ValueError("resolve the experiment setting's K first (ExperimentSetting."
                             "resolved)")
        return records.Setting(self.gait, self.size_ratio, self.pruning, self.adjust,
                               self.alpha, self.beta, plant=e.plant, plants=e.plants,
                               plant_quorum=e.plant_quorum, kinematics=e.kinematics,
                               networks=e.networks).fingerprinted()


def in_setting(row: dict, setting: ExperimentSetting = SETTINGS["ideal"]) -> bool:
    """The records row was searched in ``setting`` (its plant, envelope and networks; its K
    and quorum where the setting names them): the tables summarise those rows only, so
    searches of another setting in the same CSV do not mix into them."""
    return (row["plant"] == setting.plant and row["kinematics"] == setting.kinematics
            and row["networks"] == setting.networks
            and (setting.plants is None or row["plants"] == str(setting.plants))
            and (setting.plant_quorum is None or setting.plants is None
                 or row["plant_quorum"] == str(setting.plant_quorum)))


def setting_rows(csv_path: Path, setting: ExperimentSetting) -> list[dict]:
    """The rows of ``csv_path`` searched in ``setting`` (``in_setting``) with the networks
    shipped now: rows whose ``networks_hash`` is another checkpoint's are left out, and how
    many is printed (a network set retrained since: those searches run again). A one-line
    ValueError when the file has rows but none of this setting (a table of nothing would
    overwrite the file's own), or, where the setting leaves K to the machine, rows of several
    K (they would count a seed twice)."""
    rows = records.read(csv_path)
    mine = [r for r in rows if in_setting(r, setting)]
    if rows and not mine:
        have = sorted({f"{r['plant']} plant, K = {r['plants']}, {r['kinematics']} envelope, "
                       f"{r['networks']} networks" for r in rows})
        raise ValueError(f"{csv_path} has no rows of the {setting.describe()}; it has: "
                         f"{'; '.join(have)} (say --setting ideal, or the options)")
    ks = {(r["plants"], r["plant_quorum"]) for r in mine}
    if len(ks) > 1:
        raise ValueError(f"{csv_path} holds rows of several K ({plants_of(mine)}) for the "
                         f"{setting.name} setting; choose one with --plants K")
    current = current_networks(mine, setting.networks)
    fresh, stale = [], []
    for r in mine:
        (fresh if r["networks_hash"] == current[_nets_key(r)] else stale).append(r)
    if stale:
        cells = sorted({" ".join(row_key(r)[:3]) for r in stale})
        print(f"{csv_path}: left out {len(stale)} rows searched with other checkpoints than "
              f"the {setting.networks} networks' now (networks_hash): {'; '.join(cells)}",
              file=sys.stderr)
    return fresh


def _nets_key(row: dict) -> tuple[str, str, bool]:
    return row["gait"], row["method"], row["adjust"] == "True"


def current_networks(rows: list[dict], networks: str) -> dict[tuple[str, str, bool], str]:
    """(gait, method, adjust) of ``rows`` -> the fingerprint of the checkpoints such a search
    of the set ``networks`` loads now (``networks.fingerprint``)."""
    from mjxplan import networks as networks_lib
    return {k: networks_lib.fingerprint(k[0], networks, k[1], k[2])
            for k in {_nets_key(r) for r in rows}}


def plants_of(rows: list[dict]) -> str:
    """The K (quorum) values of ``rows``, for table footers: "K = 16 (quorum 12)"."""
    ks = sorted({(int(r["plants"]), int(r["plant_quorum"])) for r in rows})
    return ", ".join(f"K = {k}" + (f" (quorum {q})" if k > 1 else "") for k, q in ks) or "-"


def row_key(row: dict) -> tuple[str, ...]:
    """The cell key (``Cell.key``) of a records row."""
    return (row["gait"], row["size_ratio"],
            records.method_label(row["method"], row["adjust"] == "True"), row["alpha"],
            row["beta"])


def read_rows(path: Path) -> list[dict]:
    """The rows of a runs CSV (none when it does not exist)."""
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def runs_path(csv_path: Path) -> Path:
    return csv_path.with_name(csv_path.stem + "_runs.csv")


def run(cells: Iterable[Cell], seeds: list[int], csv_path: Path, batch_envs: int | None = None,
        max_iterations: int = 10000, max_candidates: int = 1, max_rollouts: int | None = None,
        progress: Callable[[str], None] = print) -> int:
    """Searches every (cell, seed) missing from ``csv_path``; returns the number run.

    Cells of one gait and adjustment share one planner (compiled once) and, with
    ``batch_envs`` > 1 (default 1 on a CPU, 1024 on an accelerator), run together in lock step
    (``Planner.search_many``) up to ``batch_envs`` searches at once, so one verification call
    serves many cells and seeds. ``max_candidates`` plans per search and call (default 1, as
    the paper verifies one candidate at a time: rollouts then count its NMPC calls);
    ``max_rollouts`` caps each search's verified plans (``SearchConfig.max_rollouts``).
    """
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    done = records.done_keys(csv_path)
    groups: dict[tuple[str, bool], list[tuple[Cell, int]]] = {}
    for cell in cells:
        for s in seeds:
            if cell.setting.key(s) not in done:
                groups.setdefault((cell.gait, cell.adjust), []).append((cell, s))
    total = 0
    for (gait, adjust), jobs in groups.items():
        exp = jobs[0][0].experiment
        if any(c.experiment != exp for c, _ in jobs):
            raise ValueError("the cells of one run share one experiment setting")
        batching = cli.default_batching(len(jobs), batch_envs, max_candidates,
                                        plants=exp.plants)
        batch = batching.batch_envs
        planner = search_lib.Planner(search_lib.PlannerConfig(
            gait=gait, adjust=adjust, max_candidates=batching.max_candidates, plant=exp.plant,
            plants=exp.plants, plant_quorum=exp.plant_quorum, networks=exp.networks,
            verify_cores=batching.verify_cores))
        configs = {cell: search_lib.SearchConfig(
            method=cell.pruning, alpha=cell.alpha, beta=cell.beta,
            max_iterations=max_iterations, max_rollouts=max_rollouts,
            kinematics=exp.kinematics) for cell, _ in jobs}
        t0 = time.perf_counter()
        found: dict[Cell, list[int]] = {}

        def write(job: tuple[Cell, int], r: search_lib.SearchResult) -> None:
            cell, seed = job
            f = found.setdefault(cell, [0, 0])
            f[0] += r.success
            f[1] += 1
            records.append(csv_path, cell.setting.record(r, seed))

        terrains = [terrain_lib.from_seed(s, cell.size_ratio) for cell, s in jobs]
        recorded = []

        def record_run() -> None:
            """Appends this group's runs row, once (at its end, or from the SIGTERM handler)."""
            if recorded:
                return
            recorded.append(True)
            records.append_row(runs_path(csv_path), RUN_FIELDS, [
                datetime.datetime.now(datetime.timezone.utc).strftime(DATE_FORMAT),
                records.machine(), records.commit(), gait, str(adjust),
                " ".join(sorted({f"{c.size_ratio:g}" for c in configs})),
                " ".join(sorted({c.method for c in configs})),
                " ".join(sorted({f"{c.alpha:g}/{c.beta:g}" for c in configs})),
                sum(n for _, n in found.values()), batch, batching.max_candidates,
                f"{time.perf_counter() - t0:.1f}", f"{planner.compile_seconds:.1f}",
                max_rollouts or ""])

        _STOP_HOOK[:] = [record_run]
        try:
            planner.search_all(terrains, [configs[c] for c, _ in jobs], batch,
                               lambda i, r: write(jobs[i], r))
        finally:                    # also on an exception
            record_run()
            _STOP_HOOK.clear()
        seconds = time.perf_counter() - t0
        searches = sum(n for _, n in found.values())
        total += searches
        for cell, (ok, n) in found.items():
            progress(f"{cell.gait} {cell.method} ratio {cell.size_ratio:g} alpha "
                     f"{cell.alpha:g} beta {cell.beta:g}: {ok} / {n} found")
        progress(f"{gait} adjust {adjust}: {searches} searches, {batch} at once, "
                 f"{seconds:.0f} s ({planner.compile_seconds:.0f} s compiling)")
    return total


def run_share(cells: Iterable[Cell], seeds: list[int], csv_path: Path, args) -> int:
    """``run`` over this process's share of ``seeds`` (all of them for one process) with the
    parsed ``add_common_arguments`` options, progress printed by process 0 only; waits for
    every process and returns the searches run by all of them."""
    say = print if distributed.is_main() else (lambda *_: None)
    n = run(list(cells), distributed.share(seeds), csv_path, args.batch_envs,
            args.max_iterations, args.max_candidates, args.max_rollouts, progress=say)
    return int(distributed.allgather(np.array([n])).sum())      # every process is done


@dataclasses.dataclass(frozen=True)
class Summary:
    """One cell's statistics (means over successful searches, see the module docstring)."""
    searches: int
    success_pct: float
    rollouts: float
    seconds: float
    iterations: float
    contact_error_cm: float


def summarize(rows: list[dict], seeds: set[int] | None = None) -> dict[tuple, Summary]:
    """Per cell key (gait, ratio, method, alpha, beta) -> Summary, over ``seeds`` (all); a
    (cell, seed) present twice (two processes that overlapped) counts once."""
    groups: dict[tuple, list[dict]] = {}
    for r in records.unique(rows):              # a search run twice counts once (the first)
        if seeds is None or int(r["env_seed"]) in seeds:
            groups.setdefault(row_key(r), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r["success"] == "1"]
        # (a field left empty, as a policy's contact error, is no number: NaN)
        mean = (lambda f: float(np.mean([float(r[f] or "nan") for r in ok])) if ok
                else float("nan"))
        out[key] = Summary(len(rs), 100.0 * len(ok) / len(rs), mean("verification_rollouts"),
                           mean("wall_seconds"), mean("iterations"), mean("contact_error_cm"))
    return out


def sweep_seconds(csv_path: Path) -> tuple[float, list[str]]:
    """Wall seconds of the runs that filled ``csv_path`` (runs that overlapped in time, as
    concurrent processes do, count once) and their machines."""
    runs = read_rows(runs_path(csv_path))
    machines = sorted({r["machine"] for r in runs})
    total, spans = 0.0, []
    for r in runs:
        secs = float(r["process_seconds"])
        try:
            end = datetime.datetime.strptime(r["date"], DATE_FORMAT).timestamp()
            spans.append((end - secs, end))
        except ValueError:              # older rows, stamped to the minute: added as they are
            total += secs
    last = -math.inf
    for lo, hi in sorted(spans):
        total += max(0.0, hi - max(lo, last))
        last = max(last, hi)
    return total, machines


def number(x: float, spec: str) -> str:
    """``x`` formatted by ``spec`` for a table; "-" where it is NaN (a mean over no successful
    search)."""
    return "-" if x != x else format(x, spec)


def batches_by_machine(csv_path: Path) -> dict[str, int]:
    """The most searches run in lock step on each machine by the runs that filled
    ``csv_path``."""
    batches: dict[str, int] = {}
    for r in read_rows(runs_path(csv_path)):
        batches[r["machine"]] = max(batches.get(r["machine"], 1), int(r.get("batch_envs") or 1))
    return batches


def largest_batch(csv_path: Path) -> int:
    """The most searches run in lock step by the runs that filled ``csv_path`` (1: none)."""
    return max(batches_by_machine(csv_path).values(), default=1)


def footer(csv_path: Path, name: str) -> str:
    """The tables' closing sentences: ``name``'s wall time (``sweep_seconds``), machines,
    verification budgets and, for lock-step runs, what a search's time then means."""
    seconds, machines = sweep_seconds(csv_path)
    caps = sorted({r.get("max_rollouts") or "" for r in read_rows(runs_path(csv_path))},
                  key=lambda c: (c == "", int(c or 0)))
    budget = " / ".join(f"{c} rollouts" if c else "none" for c in caps) or "none"
    text = (f"{name} wall time {seconds / 60:.1f} min in total, compilation included "
            f"({'; '.join(machines)}); verification budget per search: {budget}.")
    batches = batches_by_machine(csv_path)
    batch = max(batches.values(), default=1)
    if batch > 1:
        searches = sum(c.searches for c in summarize(records.read(csv_path)).values())
        alone = sorted(m for m, b in batches.items() if b == 1)
        text += (f" Searches ran in lock step, up to {batch} at once, on "
                 f"{', '.join(sorted(m for m, b in batches.items() if b > 1))}"
                 + (f" (one at a time on {', '.join(alone)})" if alone else "")
                 + ": a search's time there counts the whole of every verification call it "
                 "shared (the time to its answer, not its cost); "
                 f"{searches} searches in that wall time, "
                 f"{seconds / max(searches, 1):.2f} s each on average.")
    return text


#: The running group's ``record_run`` (see ``run``), for the SIGTERM handler.
_STOP_HOOK: list[Callable[[], None]] = []


def stop_on_sigterm() -> None:
    """On SIGTERM (``timeout``, a batch scheduler) records the running group's time in the
    runs CSV and exits at once with status 143 (the rows of finished searches are written
    already). Exiting from the handler itself, not by raising: an exception raised there can
    land in a garbage-collector callback, where Python ignores it and the run goes on."""
    def stop(*_):
        for hook in list(_STOP_HOOK):
            hook()
        sys.stdout.flush()
        os._exit(143)
    signal.signal(signal.SIGTERM, stop)


def add_common_arguments(p: cli.Parser) -> None:
    """The options both experiment scripts take (seeds, gaits, batching, budget, output)."""
    p.add_argument("--seeds", default="0-99", help="environment seeds (default %(default)s)")
    p.add_argument("--gaits", default="jump,trot")
    p.add_argument("--batch-envs", type=cli.integer("--batch-envs", True), default=None,
                   help="searches in lock step (default: 1 on a CPU, 1024 on an "
                        "accelerator)")
    p.add_argument("--max-candidates", type=cli.integer("--max-candidates", True), default=1,
                   help="plans per search in one verification call (default %(default)s, "
                        "as the paper: rollouts then count its NMPC calls)")
    p.add_argument("--max-iterations", type=cli.integer("--max-iterations", True),
                   default=search_lib.SearchConfig().max_iterations)
    p.add_argument("--max-rollouts", type=cli.integer("--max-rollouts", True), default=None,
                   help="verification budget per search (default: no cap, as the paper)")
    p.add_argument("--out", default="experiments/results", help="directory of the results")
    g = p.add_argument_group("setting (what candidates are verified on; recorded in every row)")
    g.add_argument("--setting", default="realistic", choices=list(SETTINGS),
                   help="realistic: " + SETTINGS["realistic"].describe().split(": ", 1)[1]
                        + "; ideal: the committed results' (" + SETTINGS["ideal"].describe()
                        .split(": ", 1)[1] + "); default %(default)s. The options below "
                        "override a part of it")
    g.add_argument("--plant", help="the plant candidates are verified on first")
    g.add_argument("--plants", type=cli.integer("--plants", True),
                   help="K, plants per candidate (realistic: 1 on a CPU, "
                        f"{cli.ACCELERATOR_PLANTS} on an accelerator)")
    g.add_argument("--plant-quorum", type=cli.integer("--plant-quorum", True),
                   help="plants that must succeed (default three quarters of K)")
    g.add_argument("--kinematics", help="kinematic envelope: paper or compact")
    g.add_argument("--networks", help="network set (randomized, ideal) or a train --out "
                                      "directory")
    cli.add_distributed_arguments(p)


def experiment_of(args) -> ExperimentSetting:
    """The experiment setting of parsed ``add_common_arguments`` options (K left to the
    machine where neither the setting nor ``--plants`` names it); a one-line ValueError for
    an unusable combination."""
    from mjxplan import plant as plant_lib
    from mjxplan import verify as verify_lib
    from mjxplan.search.kinematics import KinematicLimits
    e = SETTINGS[args.setting]
    over = {k: v for k, v in (("plant", args.plant), ("plants", args.plants),
                              ("plant_quorum", args.plant_quorum),
                              ("kinematics", args.kinematics),
                              ("networks", args.networks)) if v is not None}
    if over:
        e = dataclasses.replace(e, name="custom" if set(over) - {"plants", "plant_quorum"}
                                else e.name, **over)
        if "plants" in over and "plant_quorum" not in over:
            e = dataclasses.replace(e, plant_quorum=None)
    plant_lib.check_kind(e.plant)
    KinematicLimits.named(e.kinematics)
    from mjxplan import networks as networks_lib
    if e.networks not in networks_lib.NETWORK_SETS and not Path(e.networks).is_dir():
        raise ValueError(f"--networks {e.networks}: not a shipped set "
                         f"({', '.join(networks_lib.NETWORK_SETS)}) nor a directory")
    if e.plants is not None:
        verify_lib.check_plants(e.plant, e.plants, e.plant_quorum)
    elif e.plant_quorum is not None:
        raise ValueError("--plant-quorum needs --plants")
    return e


def parse_gaits(text: str) -> list[str]:
    """"jump,trot" -> ["jump", "trot"]; a ValueError names an unknown gait."""
    gaits = [g for g in text.split(",") if g]
    for g in gaits:
        gait_lib.get(g)
    return gaits


def check_methods(methods: list[str]) -> list[str]:
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown method {bad[0]!r}; expected {', '.join(METHODS)}")
    return methods


