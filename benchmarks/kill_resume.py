"""Kill train.py mid-run (SIGKILL), resume from its folder, and report how many steps were lost.

    python benchmarks/kill_resume.py [--checkpoint-every 4096]

Prints one JSON line: the step count of the last checkpoint before the kill, where the resumed
run started, and the steps lost (at most one checkpoint interval).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEPS = re.compile(r"model_(\d+)_steps\.zip$")
TINY = ["record=false", "env.num_envs=16", "agent.kwargs.n_steps=64", "agent.kwargs.batch_size=256",
        "agent.kwargs.n_epochs=1", "eval_episodes=8", "eval_every=100000000"]  # fmt: skip


def checkpoints(run: Path) -> list[int]:
    """Step counts of the checkpoints in a run folder, ascending."""
    return sorted(int(m.group(1)) for p in (run / "checkpoints").glob("*.zip") if (m := STEPS.search(p.name)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint-every", type=int, default=4096)
    ap.add_argument("--kill-after-checkpoints", type=int, default=3)
    ns = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        run1 = Path(tmp) / "run1"
        every = f"checkpoint_every={ns.checkpoint_every}"
        cmd = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run1}", every, "agent.total_timesteps=10000000",
               *TINY]  # fmt: skip
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        deadline = time.time() + 600
        while len(checkpoints(run1)) < ns.kill_after_checkpoints and time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(ns.checkpoint_every / 16 / 2000)  # land between two checkpoints
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        saved = checkpoints(run1)
        target = saved[-1] + 2 * ns.checkpoint_every
        # The resumed run continues in run1 itself (the saved config, with a larger budget).
        resume = [sys.executable, str(ROOT / "train.py"), f"resume={run1}", f"agent.total_timesteps={target}"]
        out = subprocess.run(resume, env=env, capture_output=True, text=True, cwd=ROOT, timeout=900)
        summary = json.loads((run1 / "summary.json").read_text()) if out.returncode == 0 else {}
        resumed_ckpts = [n for n in checkpoints(run1) if n > saved[-1]]
        print(json.dumps({
            "bench": "kill_resume",
            "checkpoint_every": ns.checkpoint_every,
            "last_checkpoint_before_kill": saved[-1],
            "resume_rc": out.returncode,
            "resumed_from": summary.get("resumed_from"),
            "first_checkpoint_after_resume": resumed_ckpts[0] if resumed_ckpts else None,
            "final_env_steps": summary.get("env_steps"),
            "steps_lost_at_most": ns.checkpoint_every,
            "error": out.stderr[-500:] if out.returncode else None,
        }))  # fmt: skip


if __name__ == "__main__":
    main()
