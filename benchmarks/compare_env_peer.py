"""Env throughput through `gymnasium.make_vec`, ours against the peer, interleaved in one run.

    python benchmarks/compare_env_peer.py [--rounds 3] [--num-envs 1024] [--peer-python ../peer-venv/bin/python]

Each round runs the same workload in a fresh process on each side (order flipping between rounds):
DroneReachPos-v0 with random actions at 500 Hz env rate (1 sim substep, the peer's default) and at
50 Hz (10 substeps, our default). Prints every record and then one `compare_env` line per workload
with the median ratio of physics steps per second (env steps x substeps).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEER_DIR = ROOT.parent / "shared" / "peer"
# Both sides convert every step's outputs to NumPy, as a NumPy or Torch learner needs them.
_CALL = "print(json.dumps({mod}.bench_gym('DroneReachPos-v0', {{n}}, {args})))"
OURS = "import json, benchmarks.env_throughput as b; " + _CALL.format(mod="b", args="False, {kw}")
PEER = "import json, crazyflow_bench as cb; " + _CALL.format(mod="cb", args="True, env_kwargs={kw}")


def run(python: str, code: str, path: Path) -> dict:
    """One measurement in a fresh interpreter; its last stdout line is the JSON record."""
    env = dict(os.environ, PYTHONPATH=str(path))
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode or not lines:
        return {"error": out.stderr[-400:]}
    return json.loads(lines[-1])


def physics_rate(rec: dict) -> float:
    """Physics (sim) steps per second of a gym_vec record."""
    return rec["env_steps_per_s_median"] * (rec.get("sim_substeps_per_env_step") or 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--peer-python", default=str(ROOT.parent / "peer-venv" / "bin" / "python"))
    ns = ap.parse_args()
    workloads = {"500Hz_1_substep": "{'freq': 500}", "50Hz_10_substeps": "{'freq': 50}"}
    ratios: dict[str, list[float]] = {k: [] for k in workloads}
    for r in range(ns.rounds):
        for name, kw in workloads.items():
            sides = [("ours", sys.executable, OURS, ROOT), ("peer", ns.peer_python, PEER, PEER_DIR)]
            recs = {}
            for side, python, code, path in sides if r % 2 == 0 else sides[::-1]:
                recs[side] = run(python, code.format(n=ns.num_envs, kw=kw), path)
                print(json.dumps({"side": side, "workload": name, "round": r} | recs[side]), flush=True)
            if "error" not in recs["ours"] and "error" not in recs["peer"]:
                ratios[name].append(physics_rate(recs["ours"]) / physics_rate(recs["peer"]))
    for name, values in ratios.items():
        print(json.dumps({"bench": "compare_env", "workload": name, "num_envs": ns.num_envs,
                          "physics_steps_ratio_median": statistics.median(values) if values else None,
                          "per_round": values}))  # fmt: skip


if __name__ == "__main__":
    main()
