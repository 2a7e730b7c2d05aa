#!/usr/bin/env python
"""CPU/GPU throughput of our simulator, as JSON lines matching the peer's benchmark records.

Prints one JSON object per line with the `bench` names and fields of the `sim_step`,
`sim_step_latency`, `cold_start` and `peak_rss` records of `../shared/peer/crazyflow_bench.py`,
so that `compare_peer.py` can pair them:

    python benchmarks/sim_throughput.py            # full grid (about 5 minutes on 2 cores)
    python benchmarks/sim_throughput.py --quick    # 1 and 4096 worlds only
    python benchmarks/sim_throughput.py --worker   # read requests as JSON lines on stdin

Timings follow the peer's method: after warm-up, TRIALS trials of about TRIAL_S seconds each,
`jax.block_until_ready` after every trial, median reported. The JAX persistent compilation cache
stays off here, so `cold_start` measures real compiles.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

SCRIPT = os.path.abspath(__file__)
sys.path.insert(0, os.path.dirname(os.path.dirname(SCRIPT)))  # the repository root, for `import sim`
from benchmarks.timing import emit, timed_trials  # noqa: E402

TRIALS = 7
TRIAL_S = 0.25
MEASURE_CAP_S = 45.0
DRONE = "cf2x_L250"
N_WORLDS = (1, 16, 256, 4096, 16384)
DYNAMICS = ("first_principles", "so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag")
CONTROLS = ("attitude", "state")
INTEGRATORS = ("euler", "rk4")


def _vm_hwm_mib() -> float | None:
    """Peak resident set size of this process in MiB (VmHWM, reset at exec unlike ru_maxrss)."""
    try:
        with open("/proc/self/status") as f:
            for ln in f:
                if ln.startswith("VmHWM:"):
                    return int(ln.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _hover_cmd(control: str, n_worlds: int, n_drones: int, dynamics: str):
    """Hover at 1 m: a state setpoint, or the weight as collective thrust (same as the peer)."""
    import numpy as np

    from sim.params import make_params

    if control == "state":
        cmd = np.zeros((n_worlds, n_drones, 13), dtype=np.float32)
        cmd[..., 2] = 1.0
        return cmd
    if control == "attitude":
        mass = float(make_params(DRONE, dynamics, 1, 1).mass[0, 0, 0])
        cmd = np.zeros((n_worlds, n_drones, 4), dtype=np.float32)
        cmd[..., 3] = mass * 9.81
        return cmd
    raise ValueError(control)


def _set_cmd(sim, control: str, cmd) -> None:
    getattr(sim, f"{control}_control")(cmd)


def _timed_trials(fn, block, units_per_call: float, est_call_s: float) -> dict:
    """The shared median-of-trials timing, with this module's (patchable) trial length."""
    return timed_trials(fn, block, units_per_call, est_call_s, trial_s=TRIAL_S)


def bench_sim_step(
    dynamics: str, control: str, n_worlds: int, n_drones: int, n_steps: int, integrator: str = "euler"
) -> dict:
    import jax

    from sim import Sim

    rec = {"bench": "sim_step", "dynamics": dynamics, "control": control, "integrator": integrator,
           "drone": DRONE, "n_worlds": n_worlds, "n_drones": n_drones, "n_steps_per_call": n_steps,
           "sim_freq_hz": 500}  # fmt: skip
    t0 = time.perf_counter()
    sim = Sim(n_worlds=n_worlds, n_drones=n_drones, drone=DRONE, dynamics=dynamics, control=control,
              integrator=integrator)  # fmt: skip
    t1 = time.perf_counter()
    sim.reset()
    jax.block_until_ready(sim.data)
    t2 = time.perf_counter()
    _set_cmd(sim, control, _hover_cmd(control, n_worlds, n_drones, dynamics))
    sim.step(n_steps)
    jax.block_until_ready(sim.data)
    t3 = time.perf_counter()
    sim.step(n_steps)
    jax.block_until_ready(sim.data)
    t3b = time.perf_counter()
    te = time.perf_counter()
    for _ in range(3):
        sim.step(n_steps)
    jax.block_until_ready(sim.data)
    est = (time.perf_counter() - te) / 3
    stats = _timed_trials(lambda: sim.step(n_steps), lambda: jax.block_until_ready(sim.data),
                          n_worlds * n_drones * n_steps, est)  # fmt: skip
    pos = sim.data.states.pos
    rec.update({
        "drone_steps_per_s_median": stats["median"],
        "drone_steps_per_s_min": stats["min"],
        "drone_steps_per_s_max": stats["max"],
        "per_call_ms_median": stats["per_call_ms_median"],
        "trials": stats["trials"],
        "calls_per_trial": stats["calls_per_trial"],
        "in_process_ctor_s": t1 - t0,
        "in_process_first_reset_s": t2 - t1,
        "in_process_first_step_s": t3 - t2,
        "in_process_second_step_s": t3b - t3,
        "step_fn_cache_entries": int(sim._step._cache_size()),
        "finite_state": bool(jax.numpy.isfinite(pos).all()),
        "mean_z_after": float(pos[..., 2].mean()),
    })  # fmt: skip
    sim.close()
    return rec


def bench_step_latency(dynamics: str, control: str) -> list[dict]:
    import jax

    from sim import Sim

    out = []
    sim = Sim(n_worlds=1, n_drones=1, drone=DRONE, dynamics=dynamics, control=control)
    sim.reset()
    cmd = _hover_cmd(control, 1, 1, dynamics)
    _set_cmd(sim, control, cmd)
    sim.step(1)
    jax.block_until_ready(sim.data)
    for variant, fn in (
        ("step(1)", lambda: sim.step(1)),
        ("control+step(1)", lambda: (_set_cmd(sim, control, cmd), sim.step(1))),
    ):
        fn()
        jax.block_until_ready(sim.data)
        te = time.perf_counter()
        for _ in range(20):
            fn()
        jax.block_until_ready(sim.data)
        est = (time.perf_counter() - te) / 20
        stats = _timed_trials(fn, lambda: jax.block_until_ready(sim.data), 1, est)
        out.append({"bench": "sim_step_latency", "variant": variant, "dynamics": dynamics, "control": control,
                    "drone": DRONE, "n_worlds": 1, "n_drones": 1,
                    "latency_us_median": stats["per_call_ms_median"] * 1e3, "calls_per_s_median": stats["median"],
                    "trials": stats["trials"], "calls_per_trial": stats["calls_per_trial"]})  # fmt: skip
    sim.close()
    return out


def child_cold(dynamics: str, control: str, n_worlds: int) -> dict:
    t0 = time.perf_counter()
    import jax

    from sim import Sim

    t1 = time.perf_counter()
    sim = Sim(n_worlds=n_worlds, n_drones=1, drone=DRONE, dynamics=dynamics, control=control)
    t2 = time.perf_counter()
    sim.reset()
    jax.block_until_ready(sim.data)
    t3 = time.perf_counter()
    _set_cmd(sim, control, _hover_cmd(control, n_worlds, 1, dynamics))
    sim.step(10)
    jax.block_until_ready(sim.data)
    t4 = time.perf_counter()
    sim.step(10)
    jax.block_until_ready(sim.data)
    t5 = time.perf_counter()
    sim.step(10)
    jax.block_until_ready(sim.data)
    t6 = time.perf_counter()
    sim.step(1)
    jax.block_until_ready(sim.data)
    t7 = time.perf_counter()
    return {"bench": "cold_start", "dynamics": dynamics,
            "control": control, "drone": DRONE, "n_worlds": n_worlds, "import_s": t1 - t0, "sim_ctor_s": t2 - t1,
            "first_reset_s": t3 - t2, "first_step10_s": t4 - t3, "second_step10_s": t5 - t4,
            "third_step10_s": t6 - t5, "first_step1_s": t7 - t6, "ctor_reset_first_step10_s": t4 - t1,
            "ctor_to_steady_state_s": t6 - t1,
            "note": "fresh interpreter, no persistent compilation cache; step(1) is a separate compile "
                    "(n_steps is static)"}  # fmt: skip


def child_rss(kind: str, n_worlds: int) -> dict:
    import jax

    from sim import Sim

    rss_import = _vm_hwm_mib()
    control = {"sim": "attitude", "sim_state": "state"}[kind]
    sim = Sim(n_worlds=n_worlds, n_drones=1, drone=DRONE, dynamics="first_principles", control=control)
    sim.reset()
    _set_cmd(sim, control, _hover_cmd(control, n_worlds, 1, "first_principles"))
    for _ in range(20):
        sim.step(10)
    jax.block_until_ready(sim.data)
    return {"bench": "peak_rss", "kind": kind, "n_worlds": n_worlds,
            "what": f"Sim(first_principles, {control}), reset, 20 x step(10)", "peak_rss_mib": _vm_hwm_mib(),
            "peak_rss_after_import_mib": rss_import,
            "getrusage_ru_maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "method": "VmHWM of /proc/self/status in a fresh subprocess"}  # fmt: skip


def run_child(args: list[str], timeout: float = 120.0) -> dict:
    """Run `--child args` in a fresh interpreter; return (and emit) its record."""
    cmd = [sys.executable, SCRIPT, "--child", *args]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        rec = {"bench": "child_error", "args": args, "error": f"timeout after {timeout}s"}
    else:
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            rec = {"bench": "child_error", "args": args, "rc": p.returncode, "stderr_tail": p.stderr[-800:]}
        else:
            rec = json.loads(lines[-1])
            rec["child_wall_s"] = time.perf_counter() - t0
    emit(rec)
    return rec


def env_info() -> dict:
    import importlib.metadata as md

    import jax

    vers = {}
    for pkg in ("crazyflow-envs", "jax", "jaxlib", "numpy"):
        try:
            vers[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            vers[pkg] = None
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"bench": "env", "versions": vers, "python": platform.python_version(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "jax_devices": [str(d) for d in jax.devices()],
            "jax_x64": bool(jax.config.jax_enable_x64), "trials": TRIALS, "trial_s": TRIAL_S}  # fmt: skip


def grid(quick: bool) -> list[tuple]:
    """(dynamics, control, n_worlds, n_drones, n_steps, integrator) of the throughput grid."""
    sizes = (1, 4096) if quick else N_WORLDS
    return [(d, c, n, 1, 10, i) for i in INTEGRATORS for c in CONTROLS for d in DYNAMICS for n in sizes]


def worker() -> None:
    """Serve requests `{"fn": name, "args": [...]}` from stdin, one JSON record (or list) per line."""
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        try:
            out = globals()[req["fn"]](*req["args"])
        except Exception as e:  # noqa: BLE001
            out = {"bench": "error", "request": req, "error": f"{type(e).__name__}: {e}"[:500]}
        print(json.dumps(out), flush=True)


def main(quick: bool) -> None:
    t_all = time.perf_counter()
    emit(env_info())
    for args in (("first_principles", "attitude", "1"), ("first_principles", "attitude", "4096"),
                 ("so_rpy", "attitude", "1"), ("first_principles", "state", "1")):  # fmt: skip
        run_child(["cold", *args])
    for cfg in grid(quick):
        try:
            emit(bench_sim_step(*cfg))
        except Exception as e:  # noqa: BLE001
            emit({"bench": "sim_step", "config": cfg, "error": f"{type(e).__name__}: {e}"[:500]})
    for dyn in DYNAMICS:
        for ctrl in CONTROLS:
            for rec in bench_step_latency(dyn, ctrl):
                emit(rec)
    for kind, n in (("sim", 1), ("sim", 4096), ("sim_state", 4096)):
        run_child(["rss", kind, str(n)])
    emit({"bench": "done", "total_wall_s": time.perf_counter() - t_all})


def _cli() -> None:
    ap = argparse.ArgumentParser(description="Throughput of the crazyflow-envs simulator (JSON lines).")
    ap.add_argument("--quick", action="store_true", help="only 1 and 4096 worlds")
    ap.add_argument("--worker", action="store_true", help="serve JSON requests from stdin")
    ap.add_argument("--child", nargs="+", default=None, help=argparse.SUPPRESS)
    ns = ap.parse_args()
    if ns.worker:
        worker()
    elif ns.child is None:
        main(ns.quick)
    elif ns.child[0] == "cold":
        emit(child_cold(ns.child[1], ns.child[2], int(ns.child[3])))
    elif ns.child[0] == "rss":
        emit(child_rss(ns.child[1], int(ns.child[2])))
    else:
        raise SystemExit(f"unknown child {ns.child[0]}")


if __name__ == "__main__":
    _cli()
