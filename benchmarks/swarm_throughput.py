"""Swarm throughput: agent-steps/s through the PettingZoo API and through the batched form.

One JSON line per configuration:
    {"api": "pettingzoo" | "batched", "n_drones": D, "n_worlds": W, "agent_steps_per_s": ..., ...}

The PettingZoo API runs one world per env, so `n_worlds` W there means W envs stepped in a Python
loop (capped by --max-pz-worlds, since its cost is linear in W). The batched form steps all W
worlds in one jitted call. Compilation is excluded (warm-up steps); zero actions, so no drone
crashes and every step counts all W * D agents.

    python benchmarks/swarm_throughput.py                    # 8/32/128 drones, 1..1024 worlds
    python benchmarks/swarm_throughput.py --drones 8 --worlds 1 16 --steps 50
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from crazyflow_envs.swarm import BatchedSwarmEnv, parallel_env


def bench_batched(n_drones: int, n_worlds: int, steps: int, device: str) -> dict:
    env = BatchedSwarmEnv(n_worlds, n_drones, max_episode_time=1e4, device=device)
    env.reset(seed=0)
    actions = jax.device_put(np.zeros((n_worlds, n_drones, 4), np.float32), env.sim.device)
    for _ in range(3):
        env.step(actions)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(actions)  # includes the device-to-host copy of every output, as a trainer sees it
    dt = time.perf_counter() - t0
    env.close()
    return {"api": "batched", "n_drones": n_drones, "n_worlds": n_worlds, "steps": steps, "wall_s": dt,
            "agent_steps_per_s": n_drones * n_worlds * steps / dt, "device": device}  # fmt: skip


def bench_pettingzoo(n_drones: int, n_worlds: int, steps: int, device: str) -> dict:
    envs = [parallel_env(n_drones=n_drones, max_episode_time=1e4, device=device) for _ in range(n_worlds)]
    zero = np.zeros(4, np.float32)
    for i, env in enumerate(envs):
        env.reset(seed=i)
        for _ in range(3):
            env.step({a: zero for a in env.agents})
    t0 = time.perf_counter()
    for _ in range(steps):
        for env in envs:
            env.step({a: zero for a in env.agents})
    dt = time.perf_counter() - t0
    for env in envs:
        env.close()
    return {"api": "pettingzoo", "n_drones": n_drones, "n_worlds": n_worlds, "steps": steps, "wall_s": dt,
            "agent_steps_per_s": n_drones * n_worlds * steps / dt, "device": device}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--drones", type=int, nargs="+", default=[8, 32, 128])
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--max-pz-worlds", type=int, default=16)
    p.add_argument("--api", choices=["both", "pettingzoo", "batched"], default="both")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    for d in args.drones:
        for w in args.worlds:
            if args.api in ("both", "batched"):
                print(json.dumps(bench_batched(d, w, args.steps, args.device)), flush=True)
            if args.api in ("both", "pettingzoo") and w <= args.max_pz_worlds:
                print(json.dumps(bench_pettingzoo(d, w, args.steps, args.device)), flush=True)


if __name__ == "__main__":
    main()
