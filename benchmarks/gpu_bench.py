"""GPU grid of the simulator and env benchmarks (the peer's `crazyflow_gpu_bench.py` grid, ours).

python benchmarks/gpu_bench.py [deadline_s] [--quick] [--kernel auto|xla|pallas] [--no-env] [--control C]
JSON lines; --quick: 1,048,576 worlds only; --kernel: `Sim(step_kernel=...)` (auto: the fused
Pallas step on one GPU); --no-env: the simulator only; --control: that control mode's rows only.
"""

from __future__ import annotations

import functools
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

import benchmarks.sim_throughput as st  # noqa: E402
from benchmarks.env_throughput import bench_gym  # noqa: E402
from benchmarks.timing import emit  # noqa: E402
from sim import Sim, fused  # noqa: E402

GRID = [
    ("first_principles", "attitude", "euler", [1, 1024, 16384, 131072, 1048576], 10),
    ("first_principles", "attitude", "rk4", [1024, 131072, 1048576], 10),
    ("so_rpy", "attitude", "euler", [131072, 1048576], 10),
    ("first_principles", "state", "euler", [131072, 1048576], 10),
    ("first_principles", "attitude", "euler", [1048576], 100),
]


QUICK_GRID = [(dyn, ctrl, integ, [1048576], n) for dyn, ctrl, integ, _, n in GRID]


def main(
    deadline_s: float, quick: bool = False, kernel: str = "auto", env: bool = True, control: str | None = None
) -> None:
    emit({"bench": "env", "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]})
    Sim.__init__ = functools.partialmethod(Sim.__init__, device="gpu", step_kernel=kernel)
    st.TRIAL_S = 0.5
    deadline = time.time() + deadline_s
    for dyn, ctrl, integ, worlds, n_steps in QUICK_GRID if quick else GRID:
        if control is not None and ctrl != control:
            continue
        for w in worlds:
            if time.time() > deadline:
                break
            try:
                rec = st.bench_sim_step(dyn, ctrl, w, 1, n_steps, integ)
            except Exception as e:  # noqa: BLE001  (one failure must not end the run)
                rec = {"bench": "sim_step", "dynamics": dyn, "n_worlds": w, "error": repr(e)[:300]}
            emit(rec | {"device": "gpu", "step_kernel": kernel, "block": fused.BLOCK, "warps": fused.NUM_WARPS})
    for n in ([1048576] if quick else [1024, 16384, 131072, 1048576]) if env else []:
        if time.time() > deadline:
            break
        try:
            emit(bench_gym("DroneReachPos-v0", n, True, {"device": "gpu"}) | {"step_kernel": kernel})
        except Exception as e:  # noqa: BLE001
            emit({"bench": "gym_vec", "num_envs": n, "error": repr(e)[:300]})


if __name__ == "__main__":
    args = sys.argv[1:]
    kernel = args[args.index("--kernel") + 1] if "--kernel" in args else "auto"
    # Launch-shape experiments: --block drones per kernel instance, --warps per instance.
    if "--block" in args:
        fused.BLOCK = int(args[args.index("--block") + 1])
    if "--warps" in args:
        fused.NUM_WARPS = int(args[args.index("--warps") + 1])
    deadline = float(args[0]) if args and not args[0].startswith("--") else 300.0
    control = args[args.index("--control") + 1] if "--control" in args else None
    main(deadline, quick="--quick" in args, kernel=kernel, env="--no-env" not in args, control=control)
