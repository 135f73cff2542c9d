"""Shared command-line helpers: one-line errors, typed arguments."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str):                      # noqa: D102 (argparse API)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def integer(name: str, positive: bool = False):
    """An argparse ``type`` that accepts integers only (and > 0 when ``positive``)."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if positive and v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {v}")
        return v
    return parse


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in the user's cache directory (CLIs only: library
    code never changes JAX's configuration)."""
    import jax
    path = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mjxplan" / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    except OSError:
        pass
