"""Wall time of `train.py agent=ppo_jax` and `agent=apg` to the success threshold: `python benchmarks/train_jax.py`.

Runs each agent's `train.py` in a fresh process (cold: no persistent JAX compilation cache, so
compiling is included) into a temporary run folder with `record=false`, times the whole process
and reads its summary.json. Prints one JSON line per run and a table at the end. Extra Hydra
overrides go after `--`, e.g. `python benchmarks/train_jax.py --agents apg -- agent.kwargs.horizon=16`.
Set JAX_PLATFORMS=cpu (or cuda) to choose the device; the summary records the one used.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_once(agent: str, seed: int, overrides: list[str], out_dir: Path) -> dict:
    run_dir = out_dir / f"{agent}-seed{seed}"
    cmd = [sys.executable, str(ROOT / "train.py"), f"agent={agent}", f"seed={seed}", "record=false",
           f"hydra.run.dir={run_dir}", *overrides]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    process_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{agent} failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    return summary | {"process_s": process_s, "overrides": overrides}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["ppo_jax", "apg"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--out", type=Path, default=None, help="keep the run folders here (default: a temp dir)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every run (after --)")
    args = parser.parse_args()
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="train_jax_"))
    rows = []
    for agent in args.agents:
        for seed in args.seeds:
            row = run_once(agent, seed, args.overrides, out_dir)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()}")
    print(f"{'agent':8} {'seed':>4} {'success':>7} {'steps':>9} {'process s':>9} {'train.py wall s':>15} "
          f"{'1st iter s':>10} {'eval s':>6} {'train steps/s':>13}  device")  # fmt: skip
    for r in rows:
        print(f"{r['agent']:8} {r['seed']:>4} {r['success_rate']:>7.3f} {r['env_steps']:>9} {r['process_s']:>9.1f} "
              f"{r['wall_s']:>15.1f} {r['first_iteration_s']:>10.1f} {r['eval_s']:>6.1f} "
              f"{r['train_steps_per_s'] or 0:>13.0f}  {r['device']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
