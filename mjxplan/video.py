"""Animations of verified plans: MuJoCo's offscreen renderer, written as a GIF (Pillow, which
the ``viz`` extra's matplotlib brings).

MuJoCo picks its OpenGL backend when ``mujoco`` is first imported (``MUJOCO_GL``), and the
search has imported it long before a video is asked for. So ``write_gif`` renders in a child
process (``python -m mjxplan.video FRAMES.npz OUT.gif``) under the first backend that works:
the caller's ``MUJOCO_GL`` if set, else ``egl`` (machines with a GPU driver), else ``osmesa``
(software rendering on a CPU-only machine; needs the system's OSMesa library, e.g.
``apt install libosmesa6`` on Debian/Ubuntu), else ``glfw`` (a desktop with a display).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

BACKENDS = ("egl", "osmesa", "glfw")


def write_gif(path: str | Path, terrain_json: dict, qpos: np.ndarray, fps: float,
              width: int = 400, height: int = 260) -> str:
    """Renders the robot at each ``qpos`` [F, nq] on the terrain (``terrain.to_json`` dict)
    to the GIF ``path``; returns the OpenGL backend used.

    Raises:
      RuntimeError: no backend could render (one line: the backends tried, the last error).
    """
    path = Path(path)
    tried = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else list(BACKENDS)
    with tempfile.TemporaryDirectory() as tmp:
        frames = Path(tmp) / "frames.npz"
        np.savez(frames, qpos=np.asarray(qpos, np.float64), fps=fps, width=width,
                 height=height, terrain=json.dumps(terrain_json))
        last = ""
        for backend in tried:
            env = dict(os.environ, MUJOCO_GL=backend)
            env.pop("PYOPENGL_PLATFORM", None)
            r = subprocess.run([sys.executable, "-m", "mjxplan.video", str(frames), str(path)],
                               env=env, capture_output=True, text=True)
            if r.returncode == 0:
                return backend
            lines = [ln for ln in (r.stderr or "").strip().splitlines() if ln.strip()]
            last = lines[-1] if lines else f"exit status {r.returncode}"
    raise RuntimeError(f"could not render the video with MUJOCO_GL={'/'.join(tried)} "
                       f"(last error: {last}); on a machine without a GPU install OSMesa "
                       "(e.g. apt install libosmesa6)")


def _render(frames_path: str, out: str) -> None:
    """The child process: renders the frames and writes the GIF."""
    import mujoco
    from PIL import Image

    from mjxplan import robot as robot_lib
    from mjxplan import terrain as terrain_lib

    f = np.load(frames_path)
    terrain = terrain_lib.from_json(json.loads(str(f["terrain"])))
    robot = robot_lib.load(num_stones=terrain.num_stones)
    world = terrain_lib.world_model(robot, terrain)
    m = robot.mj_model
    m.geom_pos[:] = np.asarray(world.geom_pos)
    m.geom_size[:] = np.asarray(world.geom_size)
    m.geom_rbound[:] = np.asarray(world.geom_rbound)
    # MuJoCo C skips geom_pos for geoms compiled at their body's frame (the floor plane).
    m.geom_sameframe[:] = 0
    d = mujoco.MjData(m)
    width, height = int(f["width"]), int(f["height"])
    m.vis.global_.offwidth, m.vis.global_.offheight = max(width, 640), max(height, 480)
    renderer = mujoco.Renderer(m, height, width)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -25.0
    centers = np.asarray(terrain.centers)[np.asarray(terrain.present)]
    y_mid, z_top = float(centers[:, 1].mean()), float(centers[:, 2].mean())
    images = []
    for q in f["qpos"]:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        cam.lookat[:] = (d.qpos[0], y_mid, z_top + 0.15)
        renderer.update_scene(d, cam)
        images.append(Image.fromarray(renderer.render()))
    renderer.close()
    images[0].save(out, save_all=True, append_images=images[1:], loop=0,
                   duration=int(round(1000.0 / float(f["fps"]))), optimize=True)


if __name__ == "__main__":
    _render(sys.argv[1], sys.argv[2])
