"""Cost of recording a few worlds of a large batch: `python benchmarks/record_overhead.py`.

Steps one DroneReachPos-v0 env of `--num-envs` worlds with a fixed action, plain and wrapped in
`RecordRollout` (recording `--record` worlds to a temporary .rrd file, flushed and closed inside
the timed region), alternating the two for `--repeats` rounds. Prints one JSON line per round and a
summary line. The overhead is min(recorded) / min(plain) - 1: on a shared machine the fastest round
is the one least disturbed by other processes (timeit's rule); the median of the per-round ratios is
printed too. Exits 1 if the overhead exceeds `--max-overhead`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import jax
import numpy as np

import crazyflow_envs  # noqa: F401
from crazyflow_envs.record import RecordRollout


def rollout(env: gymnasium.vector.VectorEnv, actions: np.ndarray, steps: int) -> float:
    """Seconds for reset + `steps` steps + close of the wrapper (not of the base env)."""
    t0 = time.perf_counter()
    env.reset(seed=0)
    for _ in range(steps):
        env.step(actions)
    if isinstance(env, RecordRollout):
        env.recorder.close()
    jax.block_until_ready(env.unwrapped.state)
    return time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--record", type=int, default=4, help="recorded worlds")
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--max-overhead", type=float, default=0.20)
    args = parser.parse_args()
    os.environ["RERUN"] = "on"
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=args.num_envs, device=args.device)
    actions = np.zeros((args.num_envs, 4), np.float32)
    base = {"num_envs": args.num_envs, "recorded_worlds": args.record, "steps": args.steps, "device": args.device,
            "backend": jax.default_backend()}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        rollout(env, actions, 20)  # compile
        rollout(RecordRollout(env, path, worlds=range(args.record)), actions, 20)
        ratios, plains, recs = [], [], []
        for r in range(args.repeats):
            plain = rollout(env, actions, args.steps)
            recorded = rollout(RecordRollout(env, path, worlds=range(args.record)), actions, args.steps)
            ratios.append(recorded / plain - 1.0)
            plains.append(plain)
            recs.append(recorded)
            print(json.dumps(base | {"round": r, "plain_s": round(plain, 4), "recorded_s": round(recorded, 4),
                                     "overhead": round(ratios[-1], 4), "rrd_bytes": path.stat().st_size}))  # fmt: skip
    overhead = min(recs) / min(plains) - 1.0
    ok = overhead < args.max_overhead
    print(json.dumps(base | {"summary": True, "plain_step_ms": round(min(plains) / args.steps * 1e3, 3),
                             "recorded_step_ms": round(min(recs) / args.steps * 1e3, 3), "overhead": round(overhead, 4),
                             "median_round_overhead": round(float(np.median(ratios)), 4),
                             "max_overhead": args.max_overhead, "pass": ok}))  # fmt: skip
    env.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
