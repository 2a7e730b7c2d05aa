"""Speed regression check for CI: `Sim.step` throughput as a ratio to a fixed reference computation.

    python benchmarks/regression_check.py            # exit 1 if a ratio falls below half its record
    python benchmarks/regression_check.py --record   # measure and write the record file

Absolute times say more about the machine than about the code, so every configuration is timed
against a reference computation in the same process, alternately, and only the ratio
`sim drone-steps/s / reference elements/s` is compared with the one recorded in
`benchmarks/regression_record.json`. The check fails only when a ratio drops below
`TOLERANCE` (one half) of its record: shared CI machines are noisy, so a smaller drop is not
evidence of a regression. The process runs on one core, so that the number of cores does not move
the ratio. Small sizes keep it to well under a minute.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.sim_throughput import DRONE, _hover_cmd, _set_cmd  # noqa: E402
from sim import Sim  # noqa: E402

RECORD = Path(__file__).with_name("regression_record.json")
TOLERANCE = 0.5  # fail below this fraction of the recorded ratio
N_WORLDS = 1024
N_STEPS = 10
ROUNDS = 7
CONFIGS = [
    ("first_principles", "attitude", "euler"),
    ("first_principles", "state", "rk4"),
    ("so_rpy", "attitude", "euler"),
]


def reference(n: int = N_WORLDS * 16, n_steps: int = N_STEPS):
    """A jitted scan of elementwise float32 arithmetic and transcendentals over n elements.

    Its mix (multiply-adds, a square root, a sine, a division per element and step) is that of a
    small rigid-body step, so it speeds up and slows down with the machine much as the sim does.
    """

    @jax.jit
    def run(x: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
        def body(carry: tuple, _: None) -> tuple:
            x, v = carry
            a = -0.5 * x + 0.1 * jnp.sin(v) - 0.01 * v * jnp.sqrt(1.0 + v * v) / (1.0 + x * x)
            return (x + 0.002 * v, v + 0.002 * a), None

        return jax.lax.scan(body, (x, v), None, length=n_steps)[0]

    state = [jnp.linspace(-1.0, 1.0, n, dtype=jnp.float32), jnp.zeros(n, jnp.float32)]

    def call() -> None:
        state[:] = run(*state)

    return call, lambda: jax.block_until_ready(state), n * n_steps


def sim_step(dynamics: str, control: str, integrator: str):
    sim = Sim(n_worlds=N_WORLDS, n_drones=1, drone=DRONE, dynamics=dynamics, control=control, integrator=integrator)
    _set_cmd(sim, control, _hover_cmd(control, N_WORLDS, 1, dynamics))
    return lambda: sim.step(N_STEPS), lambda: jax.block_until_ready(sim.data), N_WORLDS * N_STEPS


def rate(call, block, units: int, seconds: float = 0.2) -> float:
    """Units per second over about `seconds` of back-to-back calls (after a warm-up call)."""
    call()
    block()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        call()
        n += 1
    block()
    return units * n / (time.perf_counter() - t0)


def measure() -> dict[str, float]:
    """Median over ROUNDS of sim/reference rate ratios, the two timed back to back each round.

    Runs on one core (restored afterwards): with more cores the large reference loops would speed
    up more than the sim's many small ones, and the ratio would move with the machine. Called
    before JAX's first computation, as in the script, the pinning also holds for XLA's threads.
    """
    pinned = hasattr(os, "sched_setaffinity")
    if pinned:
        cores = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(cores)})
    try:
        return _measure()
    finally:
        if pinned:
            os.sched_setaffinity(0, cores)


def _measure() -> dict[str, float]:
    ref = reference()
    ratios = {}
    for cfg in CONFIGS:
        sim = sim_step(*cfg)
        per_round = []
        for _ in range(ROUNDS):
            r_ref = rate(*ref)
            per_round.append(rate(*sim) / r_ref)
        ratios["/".join(cfg)] = statistics.median(per_round)
    return ratios


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help=f"write the measured ratios to {RECORD.name}")
    args = ap.parse_args()
    ratios = measure()
    if args.record:
        RECORD.write_text(json.dumps({
            "ratios": ratios, "date": datetime.date.today().isoformat(),
            "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "jax": jax.__version__, "backend": jax.default_backend(), "n_worlds": N_WORLDS,
        }, indent=2) + "\n")  # fmt: skip
        print(json.dumps({"bench": "regression_record", "ratios": ratios}))
        return 0
    recorded = json.loads(RECORD.read_text())["ratios"]
    failed = []
    for name, ratio in ratios.items():
        floor = TOLERANCE * recorded[name]
        ok = ratio >= floor
        print(json.dumps({"bench": "regression_check", "config": name, "ratio": ratio, "recorded": recorded[name],
                          "floor": floor, "ok": ok}))  # fmt: skip
        if not ok:
            failed.append(name)
    if failed:
        print(f"speed regression: {failed} fell below {TOLERANCE} x their recorded ratio", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
