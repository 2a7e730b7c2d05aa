"""What one compiled `Sim.step(n)` costs the hardware: kernels per sim step, and bytes per drone-step.

    python benchmarks/step_cost.py [--device gpu] [--worlds 4096] [--dump FILE]

Prints one JSON line per configuration, of the XLA step (`step_kernel="xla"`: the fused GPU step is
one kernel per call by construction). Read from XLA itself, not timed:
- `kernels_per_sim_step`: fusions/custom calls inside the scan body (each is at least one GPU
  kernel launch, each reads its inputs from and writes its outputs to device memory);
- `bytes_per_drone_step1`: XLA's own `bytes accessed` of a whole step(1), divided by the number
  of worlds: the memory traffic of one unfused step, which the floor is counted against;
- `flops_per_drone_step1`: XLA's flop count, same normalisation;
- `data_bytes_per_drone`: the size of the per-world SimData leaves: what a fused kernel
  would read and write once per call (parameters included), against several times per sim step now.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from benchmarks.sim_throughput import DRONE, _hover_cmd, _set_cmd  # noqa: E402
from benchmarks.timing import emit  # noqa: E402
from sim import Sim  # noqa: E402

_KERNEL = re.compile(r"=\s*\S+\s+(fusion|custom-call|cublas|triton|copy|dynamic-update-slice)\(")


def _while_body_kernels(hlo: str) -> int:
    """Kernel-launching instructions in the body of the (largest) while loop of an optimised HLO module."""
    counts = []
    for body in set(re.findall(r"body=(%?[\w.\-]+)", hlo)):
        m = re.search(re.escape(body) + r" \(.*?\{\n(.*?)\n\}", hlo, flags=re.S)
        if m:
            counts.append(len(_KERNEL.findall(m.group(1))))
    return max(counts, default=len(_KERNEL.findall(hlo)))


def _compiled(sim: Sim, n_steps: int) -> tuple[str, dict]:
    compiled = sim.build_step_fn().lower(sim.data, n_steps=n_steps).compile()
    cost = compiled.cost_analysis()
    return compiled.as_text(), cost[0] if isinstance(cost, list) else cost


def step_cost(dynamics: str, control: str, integrator: str, n_worlds: int, device: str) -> dict:
    """Kernels of one sim step inside the loop (from step(2)'s HLO) and XLA's cost of a whole step(1).

    XLA's cost analysis of a while loop is not usable (it neither counts the body once nor by its
    trip count), so traffic and flops come from step(1): one step, plus the call's fixed work.
    """
    sim = Sim(n_worlds=n_worlds, n_drones=1, drone=DRONE, dynamics=dynamics, control=control,
              integrator=integrator, device=device, step_kernel="xla")  # fmt: skip
    _set_cmd(sim, control, _hover_cmd(control, n_worlds, 1, dynamics))
    hlo1, one = _compiled(sim, 1)
    hlo2, _ = _compiled(sim, 2)
    leaves = jax.tree.leaves(sim.data)
    data_bytes = sum(x.size * x.dtype.itemsize for x in leaves if x.ndim and x.shape[0] == n_worlds)
    return {
        "bench": "step_cost", "dynamics": dynamics, "control": control, "integrator": integrator,
        "n_worlds": n_worlds, "device": device,
        "kernels_per_sim_step": _while_body_kernels(hlo2),
        "kernels_step1": len(_KERNEL.findall(hlo1)),
        "bytes_per_drone_step1": one["bytes accessed"] / n_worlds,
        "flops_per_drone_step1": one["flops"] / n_worlds,
        "transcendentals_per_drone_step1": one.get("transcendentals", 0.0) / n_worlds,
        "data_bytes_per_drone": data_bytes / n_worlds,
        "jax": jax.__version__, "backend": jax.default_backend(),
    }  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", type=int, default=4096)
    p.add_argument("--dump", default=None, help="also write the optimised HLO of the first configuration here")
    args = p.parse_args()
    grid = [("first_principles", "attitude", "euler"), ("first_principles", "attitude", "rk4"),
            ("so_rpy", "attitude", "euler"), ("first_principles", "state", "euler")]  # fmt: skip
    for i, (dyn, ctrl, integ) in enumerate(grid):
        rec = step_cost(dyn, ctrl, integ, args.worlds, args.device)
        emit(rec)
        if args.dump and i == 0:
            sim = Sim(
                n_worlds=args.worlds, drone=DRONE, dynamics=dyn, control=ctrl, integrator=integ, device=args.device,
                step_kernel="xla",
            )
            with open(args.dump, "w") as f:
                f.write(sim.build_step_fn().lower(sim.data, n_steps=2).compile().as_text())


if __name__ == "__main__":
    main()
