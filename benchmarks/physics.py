"""Raw MJX physics throughput: Go2 on flat ground under a joint PD holding the home pose.

Measures physics steps/s (robots x steps / wall time) at several batch sizes, compile time
apart, median of repeats, and appends the table to BENCHMARKS.md.

    python -m benchmarks.physics                 # batches 1, 64, 512 (the CPU set)
    python -m benchmarks.physics --batches 1 1024 4096 16384
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from benchmarks import common
from mjxplan import robot as robot_lib
from mjxplan import rollout


def measure(batch: int, steps: int, repeats: int) -> tuple[float, float]:
    """Returns (steps per second, compile seconds) for ``batch`` robots and ``steps`` steps."""
    go2 = robot_lib.load()
    d0 = rollout.init_data(go2)
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d0)
    run = jax.jit(jax.vmap(lambda d: rollout.pd_hold(go2, d, steps)[0].qpos))
    compile_s, run_s, qpos = common.timed(run, data, repeats=repeats)
    assert bool(jnp.all(jnp.isfinite(qpos))), "physics diverged"
    return batch * steps / run_s, compile_s


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64, 512])
    p.add_argument("--robot-steps", type=int, default=100_000,
                   help="total robot-steps per timed call (steps = this / batch, at least 200)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    rows = []
    for b in args.batches:
        steps = max(200, args.robot_steps // b)
        rate, compile_s = measure(b, steps, args.repeats)
        rows.append([b, steps, f"{rate:,.0f}", f"{compile_s:.1f}"])
        print(f"batch {b:>6}: {rate:>12,.0f} steps/s  (compile {compile_s:.1f} s)", flush=True)
    print(common.append("Raw MJX physics (flat ground, joint PD hold)",
                        ["batch", "steps per call", "physics steps/s", "compile s"], rows,
                        notes="2 ms step, Newton solver, 4 iterations, 8 line-search "
                              "iterations, pyramidal cone, 9 collision pairs."))


if __name__ == "__main__":
    main()
