"""Shared helpers of the benchmark scripts: timing, machine description, BENCHMARKS.md rows."""

from __future__ import annotations

import datetime
import os
import statistics
import time
from pathlib import Path

import jax

from mjxplan import records

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS_MD = ROOT / "BENCHMARKS.md"


def machine() -> str:
    """The machine measured (``records.machine``), with the ``XLA_FLAGS`` it ran under when
    any are set (they change what a GPU measures)."""
    flags = os.environ.get("XLA_FLAGS", "").strip()
    return records.machine() + (f" · XLA_FLAGS={flags}" if flags else "")


def commit() -> str:
    """The git commit measured, read when the benchmark started (``records.commit``)."""
    return _COMMIT


def timed(fn, *args, repeats: int = 3):
    """Compiles ``fn`` (first call) and times ``repeats`` further calls.

    Returns:
      (compile_seconds, median_run_seconds, last_output)
    """
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s - statistics.median(runs), statistics.median(runs), out


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def append(title: str, header: list[str], rows: list[list], notes: str = "",
           path: Path | None = None) -> str:
    """Appends a dated section with the table to BENCHMARKS.md and returns its text."""
    path = path or Path(os.environ.get("MJXPLAN_BENCHMARKS_MD", BENCHMARKS_MD))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = (f"\n## {title}\n\n{stamp} · {machine()} · commit {commit()}\n\n"
            f"{markdown_table(header, rows)}\n")
    if notes:
        text += f"\n{notes}\n"
    if not path.exists():
        path.write_text("# Benchmarks\n\nAppended by the scripts in `benchmarks/`; never edited by hand.\n")
    with path.open("a") as f:
        f.write(text)
    return text


_COMMIT = records.commit()
