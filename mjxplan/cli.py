"""Shared command-line helpers: one-line errors, typed arguments, flags generated from config
dataclasses, and the backend-dependent batching defaults of every entry point."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
import typing
from pathlib import Path


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str):                      # noqa: D102 (argparse API)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def integer(name: str, positive: bool = False, nonnegative: bool = False):
    """An argparse ``type`` that accepts integers only (and > 0 when ``positive``, >= 0 when
    ``nonnegative``)."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if positive and v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {v}")
        if nonnegative and v < 0:
            raise argparse.ArgumentTypeError(f"{name} must not be negative, got {v}")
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


def real(name: str):
    """An argparse ``type`` for numbers with a one-line error naming the option."""
    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        return v
    return parse


def attribute_docs(cls) -> dict[str, str]:
    """The ``Attributes:`` entries of a class's Google-style docstring: name -> one-line text
    (continuation lines joined). An entry may name several attributes (``a, b: text``)."""
    docs: dict[str, str] = {}
    lines = (cls.__doc__ or "").splitlines()
    inside, names, indent = False, [], None
    for line in lines:
        text = line.strip()
        if text == "Attributes:":
            inside, indent = True, None
            continue
        if not inside:
            continue
        if not text:
            names = []
            continue
        depth = len(line) - len(line.lstrip())
        if indent is None:
            indent = depth
        if depth < indent:
            break
        m = re.match(r"([A-Za-z_][\w, ]*):\s*(.*)", text)
        if depth == indent and m:
            names = [n.strip() for n in m.group(1).split(",")]
            for n in names:
                docs[n] = m.group(2)
        else:
            for n in names:
                docs[n] += " " + text
    return docs


def add_config_arguments(parser: argparse.ArgumentParser, cls, defaults: dict | None = None,
                         helps: dict | None = None) -> None:
    """One ``--flag`` per field of the frozen dataclass ``cls`` (nested dataclass fields
    flattened), typed from the annotations, help from the docstring's ``Attributes:``. An int
    flag must be positive, or non-negative where the field's default is 0 (a seed).

    Args:
      defaults: field name -> the flag's default where it is not the field's (e.g. None for
        "decided by the backend").
      helps: field name -> text appended to the docstring's help.
    """
    defaults, helps = defaults or {}, helps or {}
    hints = typing.get_type_hints(cls)
    docs = attribute_docs(cls)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            add_config_arguments(parser, kind, defaults, helps)
            continue
        flag = "--" + f.name.replace("_", "-")
        default = defaults.get(f.name, f.default)
        text = " ".join(t for t in (docs.get(f.name, ""), helps.get(f.name, "")) if t)
        text = text[:-1] if text.endswith(".") and not helps.get(f.name) else text
        shown = "" if default is None and f.name in helps else f" (default: {default})"
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                                help=f"{text} (default: {'on' if default else 'off'})"
                                .replace("%", "%%"))
            continue
        args = typing.get_args(kind)
        base = next((a for a in args if a is not type(None)), kind) if args else kind
        parse = {int: lambda: integer(flag, positive=f.default != 0, nonnegative=True),
                 float: lambda: real(flag),
                 str: lambda: str}[base]()
        parser.add_argument(flag, type=parse, default=default,
                            help=f"{text}{shown}".replace("%", "%%"))


def config_from_args(cls, args: argparse.Namespace, **overrides):
    """The ``cls`` instance whose fields (nested ones too) come from parsed ``args``."""
    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in overrides:
            values[f.name] = overrides[f.name]
        elif dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = config_from_args(hints[f.name], args)
        else:
            values[f.name] = getattr(args, f.name)
    return cls(**values)


#: Plans per verification call in lock step on an accelerator: 128 searches x 8 candidates
#: for the search CLI, 1 024 x 1 for the experiments (the paper's one candidate per call).
ACCELERATOR_PLANS_PER_CALL = 1024


@dataclasses.dataclass(frozen=True)
class Batching:
    """How searches share verification calls.

    Attributes:
      batch_envs: searches run in lock step, their candidates verified in one call.
      max_candidates: plans per search in one call (``PlannerConfig.max_candidates``).
      plants: plants each candidate is verified on in that call (``PlannerConfig.plants``).
      verify_cores: the host CPU cores a call's rollouts are split across, 0 for the default
        device (``PlannerConfig.verify_cores``).
    """

    batch_envs: int
    max_candidates: int
    plants: int = 1
    verify_cores: int = 0


#: Robust verification's plants per candidate on an accelerator (on a CPU: 1, the nominal
#: plant): a call costs about the same there whatever its size, so the plants come at little
#: cost; 16 is issue 20's floor, not yet measured against others on a GPU.
ACCELERATOR_PLANTS = 16


def use_host_cores(args: argparse.Namespace | None = None) -> None:
    """Gives this process one CPU device per core it may run on (``jax_num_cpu_devices``), so
    that verification can split a call's rollouts across them (``PlannerConfig.verify_cores``;
    XLA runs each CPU device's program on one core). Call it before JAX's backends start.
    Nothing where ``args`` (``add_distributed_arguments``' flags) ask for several processes
    (each keeps one device), ``XLA_FLAGS`` sets ``--xla_force_host_platform_device_count``,
    or the backends have started already (an entry point's ``main`` called from a process
    that ran JAX before: it keeps the devices it has; ``jax.local_devices(backend="cpu")``
    says what there is)."""
    import jax
    alone = args is None or (getattr(args, "coordinator", None) is None
                             and (getattr(args, "num_processes", 1) or 1) == 1
                             and getattr(args, "distributed", None) is None)
    if alone and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                 else os.cpu_count() or 1)
        try:
            jax.config.update("jax_num_cpu_devices", cores)
        except RuntimeError:                # backends already started: keep their devices
            pass


def default_batching(num_searches: int, batch_envs: int | None = None,
                     max_candidates: int | None = None, backend: str | None = None,
                     plants: int | None = None, verify_cores: int | None = None,
                     cores: int | None = None) -> Batching:
    """The backend-dependent batching defaults, decided here for every entry point.

    On a CPU, a rollout batch costs about its size times one plan and the first candidate
    usually passes: one search at a time, one candidate per call (seeds 0-7 at ratio 0.50:
    median search 0.5 s with 1 candidate per call, 2.8 s with 8). On an accelerator a call
    costs about the same whatever its size (about 2 s on an H100), so searches run in lock
    step, ``ACCELERATOR_PLANS_PER_CALL`` plans per call: 8 candidates per search (``batch_envs``
    = 128), or as many searches as that allows for a given ``max_candidates``. One search alone
    verifies one candidate per call there too (H200, seeds 0-9: median 2.00 s with 1, 3.01 s
    with 8: gathering 8 candidates takes about 9 iterations).

    Robust verification multiplies a call by its plants per candidate: on a CPU one (the
    nominal plant), on an accelerator ``ACCELERATOR_PLANTS``, the lock-step batch shrinking so
    that a call stays ``ACCELERATOR_PLANS_PER_CALL`` rollouts.

    On a CPU a call of several rollouts is split across the host's cores, one device each
    (``verify_cores``, as many as there are rollouts or cores; measured on the 2-core CPU, a
    call of 8 straight jump plans on randomized plants: 1.16 s split, 1.93 s on one core,
    ``benchmarks.terrain --sections verify --verify-sizes 8 --verify-plants randomized
    --verify-cores 0,2``). On an accelerator the call stays on it: beside the CUDA backend
    a call split across 16 CPU devices crashed (``Planner.verify_devices``), and the card
    against the host's cores under ``JAX_PLATFORMS=cpu`` is not measured yet
    (``gpu_session.sh host_cores``).

    Args:
      num_searches: searches asked for (a search alone verifies one candidate per call; the
        lock-step batch is no larger than this; cap it by what is left to run).
      batch_envs, max_candidates, plants, verify_cores: the user's choices (None: decide).
      backend: ``jax.default_backend()`` when None.
      cores: the process's CPU devices (None: ``jax.local_devices(backend="cpu")``).
    """
    import jax
    backend = backend or jax.default_backend()
    if backend == "cpu":
        envs = min(batch_envs or 1, max(num_searches, 1))
        k, plants = max_candidates or 1, plants or 1
        if verify_cores is None:
            cores = cores or len(jax.local_devices(backend="cpu"))
            split = min(cores, envs * k * plants)
            verify_cores = split if split > 1 else 0
        return Batching(envs, k, plants, verify_cores)
    alone = batch_envs == 1 or num_searches <= 1
    k = max_candidates or (1 if alone else 8)
    plants = plants or ACCELERATOR_PLANTS
    envs = batch_envs or max(1, ACCELERATOR_PLANS_PER_CALL // (k * plants))
    return Batching(min(envs, max(num_searches, 1)), k, plants, verify_cores or 0)


def parse_floats(text: str, name: str) -> list[float]:
    """"0.7,0.5" -> [0.7, 0.5] (``name``: the option, for the one-line error message)."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{name} must be comma-separated numbers, got {text!r}") from None


def parse_seeds(text: str, name: str = "--env-seed") -> list[int]:
    """"7" -> [7]; "0-99" -> [0, ..., 99]; "1,4,9" -> [1, 4, 9] (``name``: the option, for the
    error message)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"{name} must be an integer, a range like 0-99 or a list like "
                         f"1,4,9; got {text!r}") from None
    return seeds


def add_distributed_arguments(parser: argparse.ArgumentParser) -> None:
    """The multi-process flags every entry point takes (``distributed.Setup``; README,
    "Running on several processes or hosts")."""
    from mjxplan import distributed
    g = parser.add_argument_group("several processes or hosts (jax.distributed)")
    g.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="process 0's address, the same for every process")
    g.add_argument("--num-processes", metavar="N", type=integer("--num-processes"), default=1,
                   help="processes in all (default %(default)s: this one alone)")
    g.add_argument("--process-id", metavar="I", type=integer("--process-id"), default=0,
                   help="this process's index, 0 .. N - 1 (default %(default)s)")
    g.add_argument("--distributed", choices=["auto"], default=None,
                   help="auto: take the set-up from the cluster's environment (SLURM, Open "
                        "MPI), jax.distributed.initialize() without arguments")
    g.add_argument("--distributed-timeout", metavar="S", type=real("--distributed-timeout"),
                   default=distributed.DEFAULT_TIMEOUT,
                   help="seconds to wait for the other processes (default %(default)g)")


def start_distributed(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Joins the other processes as the parsed ``add_distributed_arguments`` flags say
    (nothing for one process); a bad set-up is ``parser.error``'s one line and exit 2. Call
    it before any JAX computation."""
    from mjxplan import distributed
    setup = distributed.Setup(args.coordinator, args.num_processes, args.process_id,
                              args.distributed == "auto", args.distributed_timeout)
    try:
        distributed.initialize(setup)
    except distributed.SetupError as e:
        parser.error(str(e))
