"""Fly a drone in a circle past a smiley made of boxes and look through its first-person camera.

Shows how to extend the scene through `sim.spec`, switch cameras and read RGB and depth pixels.
Headless: set MUJOCO_GL=egl (or osmesa) and save the last frame with --save frame.png.

    python examples/rendering/cameras.py --save cameras.png
"""

from __future__ import annotations

import argparse
import os
import sys
import time

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")  # must be set before mujoco is imported

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim import Control, Dynamics, Integrator, Sim  # noqa: E402

BOX_XML = """
<mujoco>
  <worldbody>
    <body name="cube">
      <geom type="box" size="0.05 0.05 0.05" rgba="1 0.85 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def control(t: float, t_tot: float) -> np.ndarray:
    """State command: a circle of 1 m radius around the smiley, climbing, yaw turning with it."""
    phi = 2 * np.pi * t / t_tot + np.pi
    cmd = np.zeros((1, 1, 13))
    cmd[..., :2] = np.cos(phi), np.sin(phi)  # x, y
    cmd[..., 2] = 0.1 + 0.5 * t / t_tot  # z
    cmd[..., 9] = 1.9 * np.pi * t / t_tot  # yaw
    return cmd


def add_smiley(sim: Sim) -> None:
    """Attach seven boxes (two eyes, a mouth) to the world through `sim.spec`, then rebuild MuJoCo."""
    box_spec = mujoco.MjSpec.from_string(BOX_XML)
    frame = sim.spec.worldbody.add_frame()
    boxes = [(0.0, -0.15, 0.6), (0.0, 0.15, 0.6)]  # eyes
    boxes += [(0.0, -0.2, 0.4), (0.0, 0.2, 0.4), (0.0, -0.1, 0.3), (0.0, 0.0, 0.3), (0.0, 0.1, 0.3)]  # mouth
    for i, pos in enumerate(boxes):
        box = frame.attach_body(box_spec.body("cube"), "smiley_", f":{i}")
        box.pos = pos
    sim.build_mjx()
    sim.build_reset_fn()


def main(frames: int = 250, save: str | None = None) -> None:
    sim = Sim(
        n_drones=1, control=Control.state, integrator=Integrator.rk4, dynamics=Dynamics.first_principles,
        drone="cf2x_T350",
    )  # fmt: skip
    add_smiley(sim)
    sim.reset()
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=sim.data.states.pos.at[...].set([-1.0, 0, 0])))

    duration, fps, resolution = 5.0, 50, (160, 120)
    timings = []
    for _ in range(frames):
        t = float(sim.data.core.steps[0, 0]) / sim.freq
        sim.state_control(control(t, duration))
        sim.step(sim.freq // fps)
        t0 = time.perf_counter()
        # camera: "fpv_cam:0" (first person), "track_cam:0" (follows the drone), "global_cam", or an id
        rgb, depth = sim.render("rgbd_tuple", width=resolution[0], height=resolution[1], camera="fpv_cam:0")
        timings.append(time.perf_counter() - t0)
    if save:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
        ax1.imshow(rgb)
        ax1.set_title("RGB (fpv_cam:0)")
        im = ax2.imshow(np.where(depth < 5.0, depth, np.nan), cmap="viridis")
        ax2.set_title("Depth [m]")
        fig.colorbar(im, ax=ax2)
        for ax in (ax1, ax2):
            ax.axis("off")
        fig.tight_layout()
        fig.savefig(save)
    sim.close()
    t_mean = float(np.mean(timings))
    print(f"Average render time {t_mean * 1000:.2f} ms, equivalent to {1 / t_mean:.1f} fps")
    print("For batched depth images, see raycasting.py.")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=250, help="frames to simulate and render (50 per second)")
    parser.add_argument("--save", default=None, help="save the last RGB and depth frame to this PNG")
    args = parser.parse_args()
    main(frames=args.frames, save=args.save)
