"""Render a recording's logged poses with matplotlib: `python docs/images/plot_recording.py FILE.rrd OUT.png`.

Reads the .rrd back with `rerun.chunk.RrdReader` (no viewer needed) and draws, per recorded world,
the drone's path, its goal and the drone (arms and rotors) at a few logged poses, next to the
`distance` reward term over sim time.
"""

from __future__ import annotations

import collections
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from crazyflow_envs import recorder  # noqa: E402
from sim.params import drone_geometry  # noqa: E402

NS = 1e9


def read(path: str) -> dict[str, dict[str, list]]:
    """{entity: {column: values}} with rows sorted by the step timeline."""
    cols: dict = collections.defaultdict(lambda: collections.defaultdict(list))
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name not in ("log_time", "rerun.controls.RowId"):
                col = batch.column(name)
                cols[chunk.entity_path][name] += (
                    col.cast("int64").to_pylist() if name == "sim_time" else col.to_pylist()
                )
    out = {}
    for entity, c in cols.items():
        order = np.argsort(c["step"], kind="stable") if "step" in c else range(len(next(iter(c.values()))))
        out[entity] = {k: [v[i] for i in order] for k, v in c.items()}
    return out


def rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body-frame points v (k, 3) by the scalar-last quaternion."""
    x, y, z, w = quat
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    return v @ r.T


def main(path: str, out: str) -> None:
    """Draw the recording at `path` into the image `out`."""
    data = read(path)
    worlds = sorted({int(e.split("/")[1].split("_")[1]) for e in data if e.startswith("/world_")})
    props = np.asarray(drone_geometry("cf2x_L250")["prop_positions"]) * 4  # drawn 4x larger to be visible
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    for i, w in enumerate(worlds):
        color = recorder._PALETTE[i % len(recorder._PALETTE)] / 255
        pose = data[f"/{recorder.DRONE.format(w=w, d=0)}"]
        pos = np.array([r[0] for r in pose["Transform3D:translation"]])
        quat = np.array([r[0] for r in pose["Transform3D:quaternion"]])
        ax.plot(*pos.T, color=color, lw=1.5, label=f"world {w}")
        for k in (0, len(pos) // 10, len(pos) // 5, len(pos) - 1):  # the start, in flight, at the end
            arms = rotate(quat[k], props) + pos[k]
            for a in arms:
                ax.plot(*np.stack([pos[k], a]).T, color="k", lw=1)
            ax.scatter(*arms[[0, 3]].T, color="tab:red", s=6)  # front rotors
        goal = np.array(data[f"/{recorder.GOAL.format(w=w)}"]["Points3D:positions"][-1][0])
        ax.scatter(*goal, marker="*", s=120, color=color, edgecolor="k")
        term = data[f"/{recorder.REWARD_TERM.format(w=w, term='distance')}"]
        ax2.plot(
            np.array(term["sim_time"]) / NS, np.array(term["Scalars:scalars"])[:, 0], color=color, label=f"world {w}"
        )
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="paths, goals (stars) and drone poses")
    ax.set_zlim(0, 2)
    ax.locator_params(nbins=5)
    ax2.set(xlabel="sim time [s]", ylabel="distance term exp(-2 d)", title="reward term from the recording")
    ax2.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
