"""SB3 PPO env steps per second against the number of PyTorch threads, JAX envs in the same process.

    python benchmarks/sb3_threads.py [--threads 1 2]

Each thread count runs in a fresh process: a warm-up rollout + update, then three timed
rollouts of 256 envs x 64 steps with 10 epochs of 4 minibatches (the default PPO recipe).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, sys, time, torch
torch.set_num_threads({threads})
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
from agents.vec_env import make_sb3_vec_env
venv = VecNormalize(VecMonitor(make_sb3_vec_env("DroneReachPos-v0", 256, seed=0)))
model = PPO("MlpPolicy", venv, n_steps=64, batch_size=4096, n_epochs=10, learning_rate=1e-3,
            policy_kwargs=dict(net_arch=[64, 64], activation_fn=torch.nn.Tanh), verbose=0)
model.learn(16384)
t = time.perf_counter()
model.learn(3 * 16384, reset_num_timesteps=False)
print(json.dumps({{"bench": "sb3_threads", "torch_threads": {threads},
                  "env_steps_per_s": 3 * 16384 / (time.perf_counter() - t)}}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ns = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for n in ns.threads:
        out = subprocess.run([sys.executable, "-c", CHILD.format(threads=n)], capture_output=True, text=True, env=env)
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
        failed = {"bench": "sb3_threads", "torch_threads": n, "error": out.stderr[-300:]}
        print(lines[-1] if lines else json.dumps(failed))


if __name__ == "__main__":
    main()
