"""Throughput of scene queries (contacts, ray-cast depth) and of `sim.step` with and without a scene.

Prints one JSON object per line. Each timing is the median wall time of repeated calls after a
warm-up call (compilation excluded); poses change before every query, so each includes the copy of
the poses to MJX.

    python benchmarks/scene_throughput.py [--worlds 1 64 1024] [--resolution 32 24]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sim import Sim
from sim.sensors import render_depth


def timed(fn, min_time: float = 0.5, max_reps: int = 50) -> float:
    fn()  # warm-up: compile
    times = []
    while sum(times) < min_time and len(times) < max_reps:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def add_obstacles(sim: Sim) -> None:
    for i, pos in enumerate(([1.0, 0.0, 0.5], [0.0, 1.5, 0.3], [-1.2, -0.8, 1.0])):
        body = sim.spec.worldbody.add_body(name=f"obstacle:{i}", pos=pos)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.2, 0.2])
    sim.build_mjx()


def jiggle(sim: Sim) -> None:
    """New poses (a fresh array), so the next query has to copy them to MJX."""
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=sim.data.states.pos + 1e-4))


def emit(**row) -> None:
    print(json.dumps(row), flush=True)


def bench_contacts(n_worlds: int) -> None:
    for path in ("analytic", "mjx"):
        sim = Sim(n_worlds=n_worlds, n_drones=2)
        if path == "mjx":
            add_obstacles(sim)

        def query(sim: Sim = sim) -> None:
            jiggle(sim)
            sim.contacts("drones").block_until_ready()

        t = timed(query)
        emit(bench="contacts", path=path, n_worlds=n_worlds, n_drones=2, s_per_call=t, worlds_per_s=n_worlds / t)
        sim.close()


def bench_depth(n_worlds: int, resolution: tuple[int, int]) -> None:
    sim = Sim(n_worlds=n_worlds)
    add_obstacles(sim)
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=sim.data.states.pos.at[..., 2].set(0.5)))

    def query() -> None:
        jiggle(sim)
        render_depth(sim, "fpv_cam:0", resolution).block_until_ready()

    t = timed(query)
    rays = n_worlds * resolution[0] * resolution[1]
    emit(bench="depth", n_worlds=n_worlds, resolution=list(resolution), n_geoms=int(sim.mj_model.ngeom), s_per_call=t,
         images_per_s=n_worlds / t, rays_per_s=rays / t)  # fmt: skip
    sim.close()


def bench_step(n_worlds: int, n_steps: int = 100, rounds: int = 3) -> None:
    """Same configuration with and without a built scene; rounds interleave the variants (best median kept)."""
    cmd = np.zeros((n_worlds, 1, 13), np.float32)
    cmd[..., 2] = 1.0
    sims = {}
    for variant in ("no_scene", "scene_built", "scene_built_after_queries"):
        sim = sims[variant] = Sim(n_worlds=n_worlds)
        if variant != "no_scene":
            add_obstacles(sim)
        if variant == "scene_built_after_queries":
            sim.contacts("drones").block_until_ready()
            render_depth(sim, "fpv_cam:0", (8, 6)).block_until_ready()
        sim.state_control(cmd)
    best = dict.fromkeys(sims, np.inf)
    for _ in range(rounds):
        for variant, sim in sims.items():

            def run(sim: Sim = sim) -> None:
                sim.step(n_steps)
                jax.block_until_ready(sim.data)

            best[variant] = min(best[variant], timed(run, min_time=0.3))
    for variant, t in best.items():
        emit(bench="step", variant=variant, n_worlds=n_worlds, n_steps=n_steps, s_per_call=t,
             steps_per_s=n_worlds * n_steps / t)  # fmt: skip
        sims[variant].close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--resolution", type=int, nargs=2, default=[32, 24], help="depth image width height [px]")
    args = parser.parse_args()
    emit(bench="env", jax=jax.__version__, mujoco=mujoco.__version__, device=str(jax.devices()[0]),
         cpu=platform.processor() or platform.machine(), dtype=str(jnp.zeros(()).dtype))  # fmt: skip
    for w in args.worlds:
        bench_contacts(w)
    for w in args.worlds:
        bench_depth(w, tuple(args.resolution))
    for w in args.worlds:
        bench_step(w)


if __name__ == "__main__":
    main()
