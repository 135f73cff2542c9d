"""Several processes or hosts: JAX's multi-controller model (``jax.distributed``).

One process per host (or per GPU) runs the same command with ``--coordinator HOST:PORT
--num-processes N --process-id I`` (or ``--distributed auto`` where a cluster sets the
environment JAX reads: SLURM, Open MPI); ``cli.start_distributed`` parses those flags for every
entry point and calls ``initialize`` here. What each entry point then does with the processes:

- Collection (``collect``): one global batch. Round ``k`` (PRNG key ``fold_in(key(seed), k)``)
  runs its ``--num-envs`` environments over one mesh of every process's devices; each process
  writes the environments it holds as a part file named by round and environment range
  (``shard_0000k.envsA-B.npz``: names cannot collide), and process 0 joins a round's parts
  into the usual ``shard_0000k.npz`` once every process is done. The dataset of a seed is the
  same whatever the number of processes for the same total number of devices (the per-device
  batch sets XLA's vectorisation on a CPU: other device counts differ at ~1e-4, as for one
  process; ``tests/test_collect.py``).
- Search and the experiments: seeds partitioned over processes (``share``: process ``i`` takes
  the ``i``-th, ``i + N``-th, ... of the seed list, whatever is already done, so a resume with
  any view of the results file assigns every seed to exactly one process), rows appended to
  the one ``results.csv`` under ``records.append``'s lock; process 0 prints progress and, after
  ``barrier``, the summary over every process's rows.

A bad set-up is a one-line ``SetupError``, never a hang or a traceback: before
``jax.distributed.initialize`` (whose connection failures abort the process from C++ with a
stack trace, measured on jax 0.10.2) the processes meet in a handshake on the coordinator's
port (``handshake``), which names what is wrong (no coordinator within the timeout, a process
missing, a process id taken twice, another ``--num-processes``); JAX's own rendezvous then
follows on the same port. With ``--distributed auto`` the cluster's variables are trusted and
JAX's own errors are what a wrong cluster set-up gives.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import socket
import sys
import time
from typing import Sequence, TypeVar

import numpy as np

T = TypeVar("T")

#: Seconds a process waits for the others (the handshake and JAX's rendezvous) by default.
DEFAULT_TIMEOUT = 300.0
_HELLO = "mjxplan-hello"


class SetupError(ValueError):
    """A multi-process set-up that cannot work (one-line message)."""


@dataclasses.dataclass(frozen=True)
class Setup:
    """How this process joins the others.

    Attributes:
      coordinator: HOST:PORT of process 0 (None: one process, or ``auto``).
      num_processes: processes in all (1: no distributed set-up).
      process_id: this process's index, 0 .. num_processes - 1.
      auto: let JAX detect the cluster's set-up (SLURM, Open MPI environment variables).
      timeout: seconds to wait for the other processes.
    """

    coordinator: str | None = None
    num_processes: int = 1
    process_id: int = 0
    auto: bool = False
    timeout: float = DEFAULT_TIMEOUT

    @property
    def single(self) -> bool:
        """One process, nothing to set up."""
        return not self.auto and self.num_processes == 1


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); ``[::1]:PORT`` for IPv6 literals."""
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SetupError(f"--coordinator must be HOST:PORT (a port 1-65535), got {text!r}")
    return host, int(port)


def check(setup: Setup) -> None:
    """Raises ``SetupError`` for a set-up that cannot work (before anything connects)."""
    if setup.num_processes < 1:
        raise SetupError(f"--num-processes must be positive, got {setup.num_processes}")
    if not 0 <= setup.process_id < setup.num_processes:
        raise SetupError(f"--process-id must be between 0 and --num-processes - 1 = "
                         f"{setup.num_processes - 1}, got {setup.process_id}")
    if setup.timeout <= 0:
        raise SetupError(f"--distributed-timeout must be positive, got {setup.timeout:g}")
    if setup.auto:
        if setup.coordinator is not None or setup.num_processes != 1 or setup.process_id:
            raise SetupError("--distributed auto takes the set-up from the cluster; give it "
                             "without --coordinator, --num-processes and --process-id")
        return
    if setup.num_processes > 1 and setup.coordinator is None:
        raise SetupError(f"--num-processes {setup.num_processes} needs --coordinator HOST:PORT "
                         "(process 0's address)")
    if setup.num_processes == 1 and setup.coordinator is not None:
        raise SetupError("--coordinator needs --num-processes (2 or more)")
    if setup.coordinator is not None:
        parse_address(setup.coordinator)


def initialize(setup: Setup) -> None:
    """Joins the other processes (``jax.distributed.initialize``); nothing for one process.
    Call it before any JAX computation (it must precede the backends' start).

    Raises:
      SetupError: a set-up that cannot work, no coordinator within ``setup.timeout``, a
        process missing, ... (one line).
    """
    check(setup)
    if setup.single:
        return
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")   # CPU processes
    if setup.auto:
        try:
            with _keep_sigterm():
                jax.distributed.initialize(initialization_timeout=int(setup.timeout))
        except (ValueError, RuntimeError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise SetupError(f"--distributed auto: no cluster set-up found ({first}); give "
                             "--coordinator, --num-processes and --process-id") from None
        return
    handshake(setup)
    with _keep_sigterm():
        jax.distributed.initialize(setup.coordinator, setup.num_processes, setup.process_id,
                                   initialization_timeout=max(1, int(setup.timeout)))


@contextlib.contextmanager
def _keep_sigterm():
    """Keeps this process's SIGTERM handling across ``jax.distributed.initialize``, whose
    preemption notifier otherwise catches SIGTERM and only logs it (measured: a collection
    went on after ``kill``), so that ``timeout`` and schedulers still stop a process."""
    previous = signal.getsignal(signal.SIGTERM)
    try:
        yield
    finally:
        if previous is not None:
            try:
                signal.signal(signal.SIGTERM, previous)
            except ValueError:                          # not the main thread
                pass


def handshake(setup: Setup) -> None:
    """Meets the other processes on the coordinator's port before JAX does: process 0 listens
    and waits for every other id to say hello, then answers each "go"; the others connect
    (retrying until the timeout) and wait for that answer. The peers close first, so the port
    is free again for JAX's service on process 0.

    Raises:
      SetupError: the coordinator is not reachable, a process did not come, a process id came
        twice, or the processes disagree on ``num_processes`` (within ``setup.timeout``).
    """
    host, port = parse_address(setup.coordinator)
    deadline = time.monotonic() + setup.timeout
    if setup.process_id == 0:
        _lead(setup, port, deadline)
    else:
        _join(setup, host, port, deadline)


def _lead(setup: Setup, port: int, deadline: float) -> None:
    try:
        if socket.has_dualstack_ipv6():
            server = socket.create_server(("", port), family=socket.AF_INET6,
                                          dualstack_ipv6=True)
        else:
            server = socket.create_server(("", port))
    except OSError as e:
        raise SetupError(f"process 0 cannot listen on port {port} ({e.strerror or e}); is "
                         "another run using it? Choose another --coordinator port") from None
    print(f"process 0: waiting for {setup.num_processes - 1} other process(es) on port {port} "
          f"(timeout {setup.timeout:g} s)", file=sys.stderr, flush=True)
    peers: dict[int, socket.socket] = {}
    try:
        with server:
            while len(peers) < setup.num_processes - 1:
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(range(1, setup.num_processes)) - set(peers))
                    raise SetupError(f"only {len(peers) + 1} of {setup.num_processes} processes "
                                     f"joined within {setup.timeout:g} s (missing process id(s) "
                                     f"{', '.join(map(str, missing))})")
                server.settimeout(left)
                try:
                    conn, _ = server.accept()
                except socket.timeout:
                    continue
                conn.settimeout(max(0.1, deadline - time.monotonic()))
                try:
                    words = _read_line(conn).split()
                except OSError:
                    conn.close()
                    continue
                if (len(words) != 3 or words[0] != _HELLO
                        or not (words[1].isdigit() and words[2].isdigit())):
                    conn.close()                      # not one of ours (a port scanner, ...)
                    continue
                n, pid = int(words[1]), int(words[2])
                problem = (f"process {pid} was started with --num-processes {n}, process 0 "
                           f"with {setup.num_processes}" if n != setup.num_processes else
                           f"two processes were started with --process-id {pid}"
                           if pid in peers else None)
                if problem:
                    for c in [*peers.values(), conn]:
                        _send(c, f"error {problem}")
                    conn.close()
                    raise SetupError(problem)
                peers[pid] = conn
            for c in peers.values():
                _send(c, "go")
            for c in peers.values():                  # the peers close first
                c.settimeout(max(0.1, deadline - time.monotonic()))
                try:
                    c.recv(1)
                except OSError:
                    pass
    finally:
        for c in peers.values():
            c.close()


def _join(setup: Setup, host: str, port: int, deadline: float) -> None:
    conn, last = None, None
    while conn is None:
        left = deadline - time.monotonic()
        if left <= 0:
            raise SetupError(f"no coordinator at {setup.coordinator} within "
                             f"{setup.timeout:g} s ({last or 'no answer'}); is process 0 "
                             "running there?")
        try:
            conn = socket.create_connection((host, port), timeout=min(left, 5.0))
        except OSError as e:
            last = e.strerror or str(e)
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    with conn:
        try:
            _send(conn, f"{_HELLO} {setup.num_processes} {setup.process_id}")
            conn.settimeout(max(0.1, deadline - time.monotonic()))
            answer = _read_line(conn)
        except OSError:
            answer = ""
        if answer == "go":
            return
        if answer.startswith("error "):
            raise SetupError(answer[len("error "):])
        raise SetupError(f"the coordinator at {setup.coordinator} did not let process "
                         f"{setup.process_id} join within {setup.timeout:g} s (are all "
                         f"{setup.num_processes} processes started?)")


def _send(conn: socket.socket, text: str) -> None:
    try:
        conn.sendall((text + "\n").encode())
    except OSError:
        pass


def _read_line(conn: socket.socket, limit: int = 256) -> str:
    data = b""
    while not data.endswith(b"\n") and len(data) < limit:
        chunk = conn.recv(limit)
        if not chunk:
            break
        data += chunk
    return data.decode(errors="replace").strip()


# --------------------------------------------------------------------------------------------
# Once joined.


def process_index() -> int:
    """This process's index (0 without a distributed set-up)."""
    import jax
    return jax.process_index()


def process_count() -> int:
    """The number of processes (1 without a distributed set-up)."""
    import jax
    return jax.process_count()


def is_main() -> bool:
    """This is process 0, the one that prints progress and summaries."""
    return process_index() == 0


def share(items: Sequence[T]) -> list[T]:
    """This process's share of ``items``: the ``i``-th, ``i + N``-th, ... (process ``i`` of
    ``N``). Slice the whole list, before dropping what is done, so that every item goes to
    exactly one process whatever each process sees done."""
    return list(items)[process_index()::process_count()]


#: Barrier names used so far in this process (the coordination service wants each once).
_BARRIERS: dict[str, int] = {}
#: How long ``barrier`` waits by default: the others may be hours of searches behind.
BARRIER_TIMEOUT = 7 * 24 * 3600.0


def barrier(name: str, timeout: float = BARRIER_TIMEOUT) -> None:
    """Waits until every process gets here (nothing for one process).

    JAX's coordination service barrier (the one ``jax.distributed.initialize`` started), not
    ``multihost_utils.sync_global_devices``: that one is a CPU collective, whose first use
    gives up when a process arrives more than 30 s after another (measured on jax 0.10.2:
    gloo's ``GetKeyValue() timed out``), as one still compiling does."""
    if process_count() == 1:
        return
    from jax._src import distributed as jax_distributed
    n = _BARRIERS[name] = _BARRIERS.get(name, -1) + 1
    jax_distributed.global_state.client.wait_at_barrier(f"mjxplan:{name}:{n}",
                                                        int(timeout * 1000))


def abandon(status: int) -> None:
    """Ends this process at once with ``status``, once another process has died: at a normal
    exit ``jax.distributed.shutdown`` waits for every process at its shutdown barrier, and
    with one dead, JAX's heartbeat timeout (100 s) then aborts this one from C++ with a stack
    trace (measured, jax 0.10.2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def allgather(values: np.ndarray) -> np.ndarray:
    """Every process's ``values`` (same shape and dtype everywhere), stacked: [N, ...] in
    process order ([1, ...] for one process)."""
    values = np.asarray(values)
    if process_count() == 1:
        return values[None]
    from jax.experimental import multihost_utils
    barrier("allgather")                  # the collective's set-up needs everyone within 30 s
    return np.asarray(multihost_utils.process_allgather(values))
