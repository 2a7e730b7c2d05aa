"""Wall time of `train.py agent=ppo_jax` and `agent=apg` to the success threshold: `python benchmarks/train_jax.py`.

`--agents ppo` times the SB3 default (`python train.py`) the same way; columns its summary lacks read 0.

Runs each agent's `train.py` in a fresh process into a temporary run folder with `record=false`,
times the whole process and reads its summary.json. `--cache off` (the default) turns train.py's
persistent JAX compilation cache off, so every run compiles everything; `--cache first-second`
gives each seed an empty cache of its own and runs it twice: the first run compiles and fills the
cache (what a new user waits for), the second finds everything compiled. Prints one JSON line per
run, then a table with the median over the seeds of each agent and run. Extra Hydra overrides go
after `--`, e.g. `python benchmarks/train_jax.py --agents apg -- agent.kwargs.horizon=16`.
Set JAX_PLATFORMS=cpu (or cuda) to choose the device; the summary records the one used.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: summary.json fields that the table shows (median over seeds), and the process time.
COLUMNS = ("success_rate", "env_steps", "process_s", "wall_s", "first_iteration_s", "eval_s", "train_steps_per_s")


def run_once(agent: str, seed: int, overrides: list[str], run_dir: Path, cache_home: Path | None) -> dict:
    """One `train.py` process; `cache_home` is its XDG_CACHE_HOME, None for no compilation cache."""
    cmd = [sys.executable, str(ROOT / "train.py"), f"agent={agent}", f"seed={seed}", "record=false",
           f"hydra.run.dir={run_dir}", *overrides]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_home is None:
        env["CRAZYFLOW_JAX_CACHE"] = "off"
    else:
        env.pop("CRAZYFLOW_JAX_CACHE", None)
        env["XDG_CACHE_HOME"] = str(cache_home)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    process_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{agent} failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    return summary | {"process_s": process_s, "overrides": overrides, "load_1min": os.getloadavg()[0]}


def median_rows(rows: list[dict]) -> list[dict]:
    """One row per (agent, run): the median over its seeds of each column."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["agent"], r["run"]), []).append(r)
    out = []
    for (agent, run), group in groups.items():
        med = {c: statistics.median(r.get(c) or 0 for r in group) for c in COLUMNS}
        loads = [r["load_1min"] for r in group]
        out.append({"agent": agent, "run": run, "seeds": [r["seed"] for r in group], **med,
                    "load": (min(loads), max(loads)), "device": group[0].get("device", "-")})  # fmt: skip
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["ppo_jax", "apg"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--cache", choices=["off", "first-second"], default="off",
                        help="off: no compilation cache; first-second: per seed an empty cache, run twice")  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="keep the run folders here (default: a temp dir)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every run (after --)")
    args = parser.parse_args()
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="train_jax_"))
    rows = []
    for agent in args.agents:
        for seed in args.seeds:
            name = f"{agent}-seed{seed}"
            if args.cache == "off":
                runs = [("no cache", out_dir / name, None)]
            else:
                cache = out_dir / f"{name}-cache"
                runs = [("first", out_dir / f"{name}-first", cache), ("second", out_dir / f"{name}-second", cache)]
            for run, run_dir, cache_home in runs:
                row = run_once(agent, seed, args.overrides, run_dir, cache_home) | {"run": run}
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; medians over seeds")
    print(f"{'agent':8} {'run':8} {'seeds':>7} {'success':>7} {'steps':>9} {'process s':>9} {'train.py wall s':>15} "
          f"{'1st iter s':>10} {'eval s':>6} {'train steps/s':>13} {'load (1 min)':>12}  device")  # fmt: skip
    for r in median_rows(rows):
        seeds, load = ",".join(map(str, r["seeds"])), f"{r['load'][0]:.1f}-{r['load'][1]:.1f}"
        print(f"{r['agent']:8} {r['run']:8} {seeds:>7} {r['success_rate']:>7.3f} {r['env_steps']:>9.0f} "
              f"{r['process_s']:>9.1f} {r['wall_s']:>15.1f} {r['first_iteration_s']:>10.1f} {r['eval_s']:>6.1f} "
              f"{r['train_steps_per_s']:>13.0f} {load:>12}  {r['device']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
