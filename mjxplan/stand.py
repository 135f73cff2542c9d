"""``python -m mjxplan.stand``: the Go2 model summary, then the robot stands for 2 s in MJX.

An entry point, not a library module: it sits above ``robot`` and ``rollout`` (the demo once
lived in ``robot.main``, which made ``robot`` import ``rollout`` and closed an import cycle).
"""

from __future__ import annotations

import argparse
import contextlib
import io

import jax
import mujoco
import numpy as np

from mjxplan import robot as robot_lib
from mjxplan import rollout

with contextlib.redirect_stdout(io.StringIO()):
    # mujoco.mjx prints a notice about its optional Warp backend on import; keep stdout clean.
    from mujoco.mjx._src import collision_driver as _mjx_collision


def collision_pairs(m: mujoco.MjModel) -> list[tuple[str, str]]:
    """The geom pairs that MJX checks for contact every step, as (name, name)."""
    def name(g):
        return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
    return [(name(g1), name(g2)) for g1, g2, _ in _mjx_collision.geom_pairs(m)]


def main(argv: list[str] | None = None) -> int:
    """``python -m mjxplan.stand``: prints the model summary and stands the robot for 2 s in MJX."""
    scenes = robot_lib.SCENES
    parser = argparse.ArgumentParser(prog="python -m mjxplan.stand", description=main.__doc__)
    parser.add_argument("--scene", default="flat", help=f"one of {', '.join(scenes)}")
    args = parser.parse_args(argv)
    if args.scene not in scenes:
        parser.error(f"unknown scene {args.scene!r}; expected one of {', '.join(scenes)}")

    go2 = robot_lib.load(args.scene)
    m = go2.mj_model
    pairs = collision_pairs(m)
    print(f"Go2 ({args.scene}): {go2.mass:.4f} kg, nq={m.nq}, nv={m.nv}, nu={m.nu}, "
          f"timestep {m.opt.timestep * 1000:.1f} ms")
    print(f"collision pairs checked by MJX: {len(pairs)}")
    print("nominal stance (base frame, m):")
    for leg, p in zip(robot_lib.LEGS, go2.nominal_feet):
        print(f"  {leg}: ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f})")
    steps = int(round(2.0 / m.opt.timestep))
    _, base = jax.jit(lambda d: rollout.pd_hold(go2, d, steps))(rollout.init_data(go2))
    base = np.asarray(base)
    print(f"MJX joint-PD stand, 2 s: base height {base[-1, 2]:.4f} m, "
          f"xy drift {np.linalg.norm(base[-1, :2] - base[steps // 2, :2]) * 100:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
