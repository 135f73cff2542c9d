"""What the experiment scripts share: running search cells over seeds into a resumable CSV,
and summarising it.

A *cell* is one search setting (gait, stone size ratio, method, adjustment, alpha, beta). ``run``
searches every (cell, seed) not yet in the CSV, batched across seeds (``Planner.search_many``)
and with one compilation per gait and adjustment (``Planner.variant``), and appends one row per
search as it ends, so an interrupted sweep keeps every finished search and a rerun does the
rest. Each cell's process time (compilation included) goes to a ``*_runs.csv`` beside it, so the
whole sweep's wall time adds up across resumed runs and machines.

Summary statistics follow the paper: success rate over all searches; verification rollouts
("#NMPC calls"), search time, iterations and contact error are means over the successful
searches (what it took to find a feasible plan).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import math
import time
from pathlib import Path
from typing import Callable, Iterable

import jax
import numpy as np

from benchmarks import common
from mjxplan import cli
from mjxplan import gait as gait_lib
from mjxplan import search as search_lib
from mjxplan import terrain as terrain_lib

FIELDS = ("gait", "size_ratio", "stone_side_cm", "method", "adjust", "alpha", "beta",
          "env_seed", "success", "iterations", "verification_rollouts", "verification_calls",
          "wall_seconds", "contact_error_cm", "device")
RUN_FIELDS = ("date", "machine", "commit", "gait", "size_ratio", "method", "alpha", "beta",
              "searches", "process_seconds", "compile_seconds")
#: Method labels of the paper's figure: pruning, with or without target adjustment.
METHODS = {"kin": ("kin", False), "kin+adjust": ("kin", True), "dyn": ("dyn", False),
           "dyn+adjust": ("dyn", True)}
#: The paper's Table 2 (smallest stones, 7 cm; dyn + adjust): success %, #NMPC calls,
#: time s, iterations, contact error cm.
PAPER_TABLE2 = {("jump", 0.0, 0.0): (80, 5.27, 12.05, 270.4, 1.25),
                ("jump", 0.2, 0.4): (77, 2.54, 4.61, 107.7, 1.14),
                ("trot", 0.0, 0.0): (56, 3.6, 14.5, 360.5, 1.19),
                ("trot", 0.4, 0.2): (52, 3.11, 13.9, 513.4, 1.16)}


@dataclasses.dataclass(frozen=True)
class Cell:
    gait: str
    size_ratio: float
    method: str                 # a key of METHODS
    alpha: float = 0.0
    beta: float = 0.0

    @property
    def pruning(self) -> str:
        return METHODS[self.method][0]

    @property
    def adjust(self) -> bool:
        return METHODS[self.method][1]

    def key(self) -> tuple[str, ...]:
        return (self.gait, f"{self.size_ratio:g}", self.method, f"{self.alpha:g}",
                f"{self.beta:g}")


def row_key(row: dict) -> tuple[str, ...]:
    return (row["gait"], row["size_ratio"], row["method"], row["alpha"], row["beta"])


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def _append(path: Path, fields: tuple[str, ...], row: list) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(fields)
        w.writerow(row)


def runs_path(csv_path: Path) -> Path:
    return csv_path.with_name(csv_path.stem + "_runs.csv")


def run(cells: Iterable[Cell], seeds: list[int], csv_path: Path, batch_envs: int | None = None,
        max_iterations: int = 10000, progress: Callable[[str], None] = print) -> int:
    """Searches every (cell, seed) missing from ``csv_path``; returns the number run."""
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    done: dict[tuple, set[int]] = {}
    for r in read_rows(csv_path):
        done.setdefault(row_key(r), set()).add(int(r["env_seed"]))
    device = jax.devices()[0].device_kind
    # One compiled size for every cell (a resumed cell with few seeds left reuses it); no
    # larger than the seeds asked for (100 seeds in a 128 batch would simulate 28 repeats).
    batch = min(batch_envs or (1 if jax.default_backend() == "cpu" else 128), len(seeds))
    planners: dict[tuple[str, bool], search_lib.Planner] = {}
    total = 0
    for cell in cells:
        todo = [s for s in seeds if s not in done.get(cell.key(), set())]
        if not todo:
            continue
        base = planners.get((cell.gait, cell.adjust))
        if base is None:
            base = planners[(cell.gait, cell.adjust)] = search_lib.Planner(
                search_lib.SearchConfig(gait=cell.gait, method="dyn", adjust=cell.adjust,
                                        max_iterations=max_iterations))
        planner = base.variant(method=cell.pruning, alpha=cell.alpha, beta=cell.beta)
        t0, compile0 = time.perf_counter(), planner.compile_seconds
        side = 100 * cell.size_ratio * terrain_lib.TerrainConfig().base_side
        found = 0

        def write(seed: int, r: search_lib.SearchResult) -> None:
            nonlocal found
            found += r.success
            err = "" if math.isnan(r.contact_error) else f"{100 * r.contact_error:.3f}"
            _append(csv_path, FIELDS, [*cell.key()[:2], f"{side:.2f}", cell.method,
                                       str(cell.adjust), *cell.key()[3:], seed, int(r.success),
                                       r.iterations, r.verification_rollouts,
                                       r.verification_calls, f"{r.wall_seconds:.3f}", err,
                                       device])

        for lo in range(0, len(todo), batch):
            chunk = todo[lo:lo + batch]
            terrains = [terrain_lib.from_seed(s, cell.size_ratio) for s in chunk]
            if batch == 1:
                write(chunk[0], planner.search(terrains[0]))
            else:
                planner.compile_many(terrains[0], batch)
                planner.search_many(terrains, on_result=lambda i, r, c=chunk: write(c[i], r))
        seconds = time.perf_counter() - t0
        total += len(todo)
        _append(runs_path(csv_path), RUN_FIELDS, [
            datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
            common.machine(), common.commit(), *cell.key()[:3], *cell.key()[3:], len(todo),
            f"{seconds:.1f}", f"{planner.compile_seconds - compile0:.1f}"])
        progress(f"{cell.gait} {cell.method} ratio {cell.size_ratio:g} alpha {cell.alpha:g} "
                 f"beta {cell.beta:g}: {found} / {len(todo)} found, {seconds:.0f} s")
    return total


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
    """Per cell key (gait, ratio, method, alpha, beta) -> Summary, over ``seeds`` (all)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if seeds is None or int(r["env_seed"]) in seeds:
            groups.setdefault(row_key(r), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r["success"] == "1"]
        mean = (lambda f: float(np.mean([float(r[f]) for r in ok])) if ok else float("nan"))
        out[key] = Summary(len(rs), 100.0 * len(ok) / len(rs), mean("verification_rollouts"),
                           mean("wall_seconds"), mean("iterations"), mean("contact_error_cm"))
    return out


def sweep_seconds(csv_path: Path) -> tuple[float, list[str]]:
    """Total process seconds of the runs that filled ``csv_path`` and their machines."""
    runs = read_rows(runs_path(csv_path))
    machines = sorted({r["machine"] for r in runs})
    return sum(float(r["process_seconds"]) for r in runs), machines


def add_common_arguments(p: cli.Parser) -> None:
    """The options both experiment scripts take (seeds, gaits, batching, budget, output)."""
    p.add_argument("--seeds", default="0-99", help="environment seeds (default %(default)s)")
    p.add_argument("--gaits", default="jump,trot")
    p.add_argument("--batch-envs", type=cli.integer("--batch-envs", True), default=None,
                   help="seeds searched in lock step (default: 1 on a CPU, 128 on an "
                        "accelerator)")
    p.add_argument("--max-iterations", type=cli.integer("--max-iterations", True),
                   default=search_lib.SearchConfig().max_iterations)
    p.add_argument("--out", default="experiments/results", help="directory of the results")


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


def parse_floats(text: str, name: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{name} must be comma-separated numbers, got {text!r}") from None
