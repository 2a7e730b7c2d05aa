"""Depth images by ray casting through MJX: pure JAX, jit-compiled, for all worlds at once.

python examples/rendering/raycasting.py --save raycasting.png
"""

from __future__ import annotations

import argparse

import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sim import Sim  # noqa: E402
from sim.sensors import build_render_depth_fn, render_depth  # noqa: E402


def main(save: str | None = None) -> None:
    sim = Sim()
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=sim.data.states.pos.at[..., 2].set(0.2)))

    # The easiest way: render_depth. Camera 0 is fpv_cam:0; include_drone=False lets the rays pass
    # through the drone's own props. Returns (n_worlds, height, width) depth [m], inf where nothing is hit.
    dist = render_depth(sim, camera=0, resolution=(100, 100), include_drone=False)
    dist = jnp.where(dist > 1.5, jnp.nan, dist)  # cap for the plot

    # For full control or speed, build the renderer once and call it (also inside jit, on sim.mjx_data).
    # Here the tracking camera sees only the collision geometry (group 3) and the floor (group 0),
    # not the drone's visual parts (group 2).
    render_fn = build_render_depth_fn(
        sim.mjx_model, camera="track_cam:0", resolution=(200, 200), geomgroup=(1, 1, 0, 1)
    )
    dist_fn = render_fn(sim)

    if save:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
        for ax, img, title in (
            (ax1, dist[0], "fpv_cam:0, render_depth"),
            (ax2, dist_fn[0], "track_cam:0, collision geoms"),
        ):
            im = ax.imshow(img, cmap="viridis")
            ax.set_title(title)
            ax.axis("off")
            fig.colorbar(im, ax=ax, label="depth [m]")
        fig.tight_layout()
        fig.savefig(save)
    print(f"fpv depth: {float(jnp.nanmin(dist)):.3f}..{float(jnp.nanmax(dist)):.3f} m; "
          f"track depth to the collision sphere: {float(jnp.min(dist_fn)):.3f} m")  # fmt: skip
    sim.close()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--save", default=None, help="save both depth images to this PNG")
    main(save=parser.parse_args().save)
