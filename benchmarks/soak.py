"""Soak run: many env steps at a fixed batch, watching for NaN, memory drift and quaternion drift.

    python benchmarks/soak.py [--steps 1000000] [--num-envs 64] [--every 50000]

Prints JSON lines: one `soak_progress` record every `--every` env steps (RSS, max quaternion-norm
error, non-finite counts, resets) and a final `soak` record.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.timing import emit  # noqa: E402


def rss_mib() -> float:
    """Current resident set size of this process [MiB]."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(total_env_steps: int, num_envs: int, every: int, seed: int = 0) -> dict:
    """Run random actions for `total_env_steps` env steps (summed over envs) and report drift."""
    import gymnasium
    import numpy as np

    import crazyflow_envs  # noqa: F401

    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=num_envs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    calls = max(1, total_env_steps // num_envs)
    report = max(1, every // num_envs)
    nonfinite_obs = nonfinite_reward = episodes = 0
    max_quat_err = 0.0
    rss = []
    t0 = time.perf_counter()
    for i in range(1, calls + 1):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (num_envs, 4)).astype(np.float32))
        nonfinite_obs += int(sum((~np.isfinite(v)).sum() for v in obs.values()))
        nonfinite_reward += int((~np.isfinite(reward)).sum())
        episodes += int((term | trunc).sum())
        quat = np.asarray(env.unwrapped.state.sim.states.quat)
        max_quat_err = max(max_quat_err, float(np.abs(np.linalg.norm(quat, axis=-1) - 1.0).max()))
        if i % report == 0 or i == calls:
            rss.append(rss_mib())
            emit({"bench": "soak_progress", "env_steps": i * num_envs, "rss_mib": rss[-1],
                  "max_quat_norm_err": max_quat_err, "nonfinite_obs": nonfinite_obs, "episodes": episodes})  # fmt: skip
    wall = time.perf_counter() - t0
    half = rss[len(rss) // 2 :]
    return {
        "bench": "soak",
        "env_steps": calls * num_envs,
        "num_envs": num_envs,
        "wall_s": wall,
        "episodes": episodes,
        "nonfinite_obs": nonfinite_obs,
        "nonfinite_reward": nonfinite_reward,
        "max_quat_norm_err": max_quat_err,
        "rss_first_mib": rss[0],
        "rss_last_mib": rss[-1],
        "rss_growth_second_half_mib": (half[-1] - half[0]) if len(half) > 1 else 0.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--every", type=int, default=50_000)
    ns = ap.parse_args()
    emit(soak(ns.steps, ns.num_envs, ns.every))


if __name__ == "__main__":
    main()
