"""The fused GPU step against the XLA step, its throughput and its first compile, per configuration.

JSON lines. Needs one NVIDIA GPU (the fused Pallas kernel runs there only); the sim alone, so
only jax, numpy and scipy have to be installed.

    python benchmarks/fused_check.py compare      # fused vs XLA, 50 steps from a perturbed state
    python benchmarks/fused_check.py throughput   # Sim.step(10) at 2**20 worlds: drone-steps/s
    python benchmarks/fused_check.py compile      # first step(10) (compile) of every built-in config

For a before/after check of a change, run `throughput` with PYTHONPATH at each tree, one after
the other in one lease (BENCHMARKS.md, seventh session).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sim import Sim

ROOT = Path(__file__).resolve().parents[1]


def perturbed(sim: Sim):
    """The sim's data lifted 0.5 m, with per-drone velocities and body rates."""
    w, d = sim.n_worlds, sim.n_drones
    k = jnp.arange(w * d, dtype=jnp.float32).reshape(w, d, 1) / (w * d)
    s = sim.data.states
    ang = jnp.concatenate([0.5 * k, -0.3 * k, 0.2 * k], -1)
    s = s.replace(pos=s.pos.at[..., 2].add(0.5), vel=s.vel + 0.1 * k, ang_vel=s.ang_vel + ang)
    return sim.data.replace(states=s)


def command(sim: Sim) -> np.ndarray:
    """A command of the sim's control mode that moves every drone."""
    w, d = sim.n_worlds, sim.n_drones
    weight = float(sim.data.params.mass[0, 0, 0]) * 9.81
    if sim.control == "state":
        c = np.zeros((w, d, 13), np.float32)
        c[..., 2] = 1.0
        return c
    rates = [0.3, -0.2, 0.5] if sim.control == "body_rate" else [0.05, -0.03, 0.1]
    if sim.control in ("body_rate", "attitude"):
        return np.tile(np.array([*rates, 1.2 * weight], np.float32), (w, d, 1))
    raise ValueError(f"no test command for control={sim.control!r}")


def compare(dynamics: str, control: str, integrator: str) -> dict:
    out = {}
    for kernel in ("pallas", "xla"):
        sim = Sim(300, 2, dynamics=dynamics, control=control, integrator=integrator, device="gpu", step_kernel=kernel)
        sim.data = perturbed(sim)
        getattr(sim, f"{sim.control.value}_control")(command(sim))
        sim.step(50)
        out[kernel] = np.asarray(sim.data.states.pos), np.asarray(sim.data.states.quat)
    err = max(float(np.max(np.abs(a - b))) for a, b in zip(out["pallas"], out["xla"], strict=True))
    return {"check": "fused_vs_xla", "dynamics": dynamics, "control": control, "integrator": integrator,
            "max_abs_diff": err}  # fmt: skip


def throughput(dynamics: str, control: str, integrator: str, n_worlds: int = 1 << 20) -> dict:
    sim = Sim(n_worlds=n_worlds, dynamics=dynamics, control=control, integrator=integrator, device="gpu")
    t0 = time.perf_counter()
    sim.step(10)
    jax.block_until_ready(sim.data.states.pos)
    first = time.perf_counter() - t0
    rates = []
    for _ in range(7):
        t = time.perf_counter()
        for _ in range(10):
            sim.step(10)
        jax.block_until_ready(sim.data.states.pos)
        rates.append(n_worlds * 100 / (time.perf_counter() - t))
    return {"bench": "fused_step10", "dynamics": dynamics, "control": control, "integrator": integrator,
            "kernel": sim.step_kernel, "drone_steps_per_s_median": float(np.median(rates)), "first_step_s": first,
            "device": jax.devices()[0].device_kind}  # fmt: skip


def first_compile(dynamics: str, control: str, integrator: str) -> dict:
    sim = Sim(n_worlds=4096, dynamics=dynamics, control=control, integrator=integrator, device="gpu")
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        sim.step(10)
        jax.block_until_ready(sim.data.states.pos)
        times.append(time.perf_counter() - t0)
    return {"bench": "fused_first_compile", "dynamics": dynamics, "control": control, "integrator": integrator,
            "kernel": sim.step_kernel, "first_step10_s": times[0], "second_step10_s": times[1]}  # fmt: skip


def built_in_configs() -> list[tuple[str, str, str]]:
    """(dynamics, control, integrator) of every built-in fused kernel: each model's controls on euler, two on rk4."""
    from sim.models import dynamics_model

    models = ("first_principles", "so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag")
    configs = [(dyn, c.value, "euler") for dyn in models for c in dynamics_model(dyn).controls()]
    return configs + [("first_principles", "attitude", "rk4"), ("first_principles", "state", "rk4")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=("compare", "throughput", "compile"))
    args = parser.parse_args()
    if args.mode == "compare":
        path = ROOT / "examples/dynamics/ground_effect.py"  # registers the user model "ground_effect"
        spec = importlib.util.spec_from_file_location("ground_effect", path)
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
        configs = [("first_principles", "body_rate", "rk4"), ("first_principles", "body_rate", "euler"),
                   ("ground_effect", "attitude", "euler"), ("first_principles", "state", "rk4"),
                   ("so_rpy", "attitude", "euler")]  # fmt: skip
        run = compare
    elif args.mode == "throughput":
        configs = [("first_principles", "attitude", "euler"), ("so_rpy", "attitude", "euler"),
                   ("first_principles", "state", "euler"), ("first_principles", "attitude", "rk4")]  # fmt: skip
        run = throughput
    else:
        configs = built_in_configs()
        run = first_compile
    for config in configs:
        print(json.dumps(run(*config)), flush=True)


if __name__ == "__main__":
    main()
