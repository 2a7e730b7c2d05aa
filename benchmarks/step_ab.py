"""`Sim.step(10)` throughput of a few configurations, for before/after comparisons of two trees.

    for t in old new; do PYTHONPATH=$t python benchmarks/step_ab.py --root $t so_rpy/attitude/rk4; done

Run it alternately for each tree (several rounds) on one machine and compare medians: one JSON
line per run, drone-steps/s per `dynamics/control/integrator`, median of 7 trials of ~0.4 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="the tree whose `sim` and `benchmarks` to import")
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("configs", nargs="+", help="dynamics/control/integrator, e.g. so_rpy/attitude/rk4")
    ns = ap.parse_args()
    sys.path.insert(0, ns.root)
    import jax

    from benchmarks.sim_throughput import _hover_cmd, _set_cmd
    from sim import Sim

    out = {"root": ns.root, "n_worlds": ns.worlds}
    for config in ns.configs:
        dynamics, control, integrator = config.split("/")
        sim = Sim(n_worlds=ns.worlds, dynamics=dynamics, control=control, integrator=integrator)
        _set_cmd(sim, control, _hover_cmd(control, ns.worlds, 1, dynamics))
        sim.step(10)
        jax.block_until_ready(sim.data.states.pos)
        rates = []
        for _ in range(7):
            t0, calls = time.perf_counter(), 0
            while time.perf_counter() - t0 < 0.4:
                sim.step(10)
                calls += 1
            jax.block_until_ready(sim.data.states.pos)
            rates.append(ns.worlds * 10 * calls / (time.perf_counter() - t0))
        out[config] = statistics.median(rates)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
