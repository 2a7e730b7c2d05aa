"""Interrupt train.py at several points of a run, then resume each with the command it prints.

    python benchmarks/interrupt_resume.py [--agents ppo ppo_jax] [--points 5]

A run is interrupted (SIGINT, every third one SIGTERM) at start-up (0.5 s and 3 s after it claims
its folder: importing, building the env, compiling) and during training (after its 1st, 2nd, ...
evaluation). Each case counts as clean if the exit status is 128 + the signal, stderr holds
exactly one `interrupted at N steps; resume with: ...` line and no traceback; and as resumed if
that command, run as printed, ends with status 0 and a summary of at least the budget in the
same folder. Prints one JSON line per case and a total.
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
HINT = re.compile(r"^interrupted at (\d+) steps; resume with: (python train\.py resume=\S+)$", re.MULTILINE)
TINY = ["record=false", "env.num_envs=16", "eval_episodes=8", "eval_every=256", "checkpoint_every=100000",
        "agent.kwargs.n_steps=16", "agent.kwargs.n_epochs=1"]  # fmt: skip
PER_AGENT = {"ppo": ["agent.kwargs.batch_size=128"], "ppo_jax": ["agent=ppo_jax"]}


def _wait(pred, proc: subprocess.Popen, timeout: float = 600) -> bool:  # noqa: ANN001
    t0 = time.monotonic()
    while not pred():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.05)
    return True


def one_case(agent: str, point: str, sig: int, folder: Path, env: dict) -> dict:
    """Interrupt one run at `point` ("startup:<s>" or "eval:<n>") and resume it."""
    budget = 4096 if agent == "ppo" else 16384  # ppo_jax runs 16,384 steps in under a second
    cmd = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={folder}", f"agent.total_timesteps={budget}",
           *TINY, *PER_AGENT[agent]]  # fmt: skip
    err = folder.with_suffix(".stderr")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err.open("w"), env=env, cwd=ROOT)
    kind, arg = point.split(":")
    if kind == "startup":
        _wait(lambda: (folder / "config.yaml").exists(), proc)
        time.sleep(float(arg))
    else:
        evals = folder / "evaluations.json"
        _wait(lambda: evals.exists() and len(json.loads(evals.read_text() or "[]")) >= int(arg), proc)
    proc.send_signal(sig)
    t0 = time.monotonic()
    proc.wait(timeout=600)
    stop_s = time.monotonic() - t0
    text = err.read_text()
    hints = HINT.findall(text.replace("\r", "\n"))
    clean = proc.returncode == 128 + sig and len(hints) == 1 and "Traceback" not in text
    case = {"agent": agent, "point": point, "signal": signal.Signals(sig).name, "rc": proc.returncode,
            "clean": clean, "stop_s": round(stop_s, 1), "steps": int(hints[0][0]) if hints else None}  # fmt: skip
    if proc.returncode == 0:
        case["note"] = "finished before the signal"
        return case
    if hints:
        resume = [sys.executable, *hints[0][1].split()[1:]]  # the printed command, with this interpreter
        out = subprocess.run(resume, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
        summary = folder / "summary.json"
        done = out.returncode == 0 and summary.exists() and json.loads(summary.read_text())["env_steps"] >= budget
        case["resumed"] = bool(done)
    return case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", nargs="+", default=["ppo", "ppo_jax"])
    ap.add_argument("--points", type=int, default=5, help="points per agent (startup 0.5 s, 3 s, then evaluations)")
    ns = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    points = ["startup:0.5", "startup:3"] + [f"eval:{n}" for n in range(1, 100)]
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        for agent in ns.agents:
            for i, point in enumerate(points[: ns.points]):
                sig = signal.SIGTERM if i % 3 == 2 else signal.SIGINT
                case = one_case(agent, point, sig, Path(tmp) / f"{agent}-{i}", env)
                print(json.dumps(case), flush=True)
                cases.append(case)
    interrupted = [c for c in cases if c["rc"] != 0]
    print(json.dumps({"bench": "interrupt_resume", "cases": len(cases), "interrupted": len(interrupted),
                      "clean_exits": sum(c["clean"] for c in interrupted),
                      "resumed": sum(c.get("resumed", False) for c in interrupted)}))  # fmt: skip


if __name__ == "__main__":
    main()
