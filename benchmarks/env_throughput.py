"""Env steps per second through `gymnasium.make_vec`, as JSON lines like the peer's `gym_vec` records.

    python benchmarks/env_throughput.py [--quick] [--num-envs 1 64 1024 16384]

Each record has env_steps_per_s_* and physics_steps_per_s_median (= env steps x sim substeps per
env step), so envs with different control rates compare on the physics they simulate.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.timing import emit, timed_trials  # noqa: E402


def bench_gym(env_id: str, num_envs: int, jax_outputs: bool, env_kwargs: dict) -> dict:
    import gymnasium
    import jax
    import numpy as np

    import crazyflow_envs  # noqa: F401

    rec = {"bench": "gym_vec", "impl": "crazyflow_envs", "env_id": env_id, "num_envs": num_envs,
           "to_numpy": not jax_outputs, "env_kwargs": env_kwargs}  # fmt: skip
    t0 = time.perf_counter()
    env = gymnasium.make_vec(env_id, num_envs=num_envs, jax_outputs=jax_outputs, **env_kwargs)
    t1 = time.perf_counter()
    obs, _ = env.reset(seed=0)
    jax.block_until_ready(obs)
    t2 = time.perf_counter()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(16)]
    state = {"i": 0, "last": None}

    def step() -> None:
        state["last"] = env.step(actions[state["i"] % 16])
        state["i"] += 1

    def block() -> None:
        jax.block_until_ready(state["last"][:4])

    step()
    block()
    t3 = time.perf_counter()
    te = time.perf_counter()
    for _ in range(5):
        step()
    block()
    stats = timed_trials(step, block, num_envs, (time.perf_counter() - te) / 5)
    substeps = env.unwrapped.n_substeps
    rec.update({
        "env_steps_per_s_median": stats["median"],
        "env_steps_per_s_min": stats["min"],
        "env_steps_per_s_max": stats["max"],
        "physics_steps_per_s_median": stats["median"] * substeps,
        "per_call_ms_median": stats["per_call_ms_median"],
        "trials": stats["trials"],
        "calls_per_trial": stats["calls_per_trial"],
        "sim_substeps_per_env_step": substeps,
        "make_vec_s": t1 - t0,
        "first_reset_s": t2 - t1,
        "first_step_s": t3 - t2,
        "reward_finite": bool(np.isfinite(np.asarray(state["last"][1])).all()),
        "device": str(jax.devices()[0]),
    })  # fmt: skip
    env.close()
    return rec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="ReachPos only, 1 and 1024 envs")
    parser.add_argument("--num-envs", type=int, nargs="+", default=None)
    parser.add_argument("--jax-outputs", action="store_true", help="only the JAX-output variant")
    args = parser.parse_args()
    import crazyflow_envs

    emit({"bench": "env", "python": platform.python_version(), "machine": platform.machine(),
          "cpu_count": os.cpu_count()})  # fmt: skip
    ids = ["DroneReachPos-v0"] if args.quick else list(crazyflow_envs.ENV_IDS)
    sizes = args.num_envs or ([1, 1024] if args.quick else [1, 64, 1024, 16384])
    variants = [True] if args.jax_outputs else [False, True]
    for env_id in ids:
        for n in sizes:
            for jax_outputs in variants:
                # 1 substep at 500 Hz is the peer's default env; 10 substeps at 50 Hz is ours.
                for kwargs in ({}, {"freq": 500}) if env_id == "DroneReachPos-v0" else ({},):
                    try:
                        emit(bench_gym(env_id, n, jax_outputs, kwargs))
                    except Exception as e:  # noqa: BLE001  (one failure must not end the run)
                        emit({"bench": "gym_vec", "env_id": env_id, "num_envs": n, "error": f"{type(e).__name__}: {e}"})


if __name__ == "__main__":
    main()
