#!/usr/bin/env python
"""Measure our simulator and the peer (`crazyflow` 0.4.0) alternately in one run; print ratios.

    python benchmarks/compare_peer.py [--quick] [--out results.jsonl]

Both sides run as long-lived worker processes (ours: `sim_throughput.py --worker` in this venv;
the peer: the functions of `../shared/peer/crazyflow_bench.py` in `../peer-venv`), and every
configuration is measured on both back to back, the order flipping each time, so that load from
other processes on a shared machine hits both sides alike. Cold-start and memory records come from
fresh interpreters of each script's `--child` mode. Records are matched on their configuration
keys and printed as ratios ours / peer.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OURS = [sys.executable, str(HERE / "sim_throughput.py")]
PEER_PY = ROOT.parent / "peer-venv" / "bin" / "python"
PEER_SCRIPT = ROOT.parent / "shared" / "peer" / "crazyflow_bench.py"

# The peer's functions served from its own venv: stdout of the library goes to stderr, records to
# the real stdout, run in a scratch folder (MuJoCo writes MUJOCO_LOG.TXT into the working folder).
PEER_WORKER = r"""
import contextlib, importlib.util, json, os, sys, tempfile
spec = importlib.util.spec_from_file_location("crazyflow_bench", sys.argv[1])
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)
os.chdir(tempfile.mkdtemp(prefix="peer_bench_"))
out = sys.stdout
with contextlib.redirect_stdout(sys.stderr):
    bench._quiet_import_crazyflow()
    for line in sys.stdin:
        req = json.loads(line)
        try:
            res = getattr(bench, req["fn"])(*req["args"])
        except Exception as e:
            res = {"bench": "error", "request": req, "error": f"{type(e).__name__}: {e}"[:500]}
        out.write(json.dumps(res) + "\n")
        out.flush()
"""

KEYS = {
    "sim_step": ("dynamics", "control", "integrator", "n_worlds", "n_drones", "n_steps_per_call"),
    "sim_step_latency": ("variant", "dynamics", "control"),
    "cold_start": ("dynamics", "control", "n_worlds"),
    "peak_rss": ("kind", "n_worlds"),
}
DYNAMICS = ("first_principles", "so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag")


class Worker:
    """A benchmark process answering one JSON request per line."""

    def __init__(self, cmd: list[str], cwd: Path):
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def call(self, fn: str, *args) -> list[dict]:
        self.proc.stdin.write(json.dumps({"fn": fn, "args": list(args)}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker died on {fn}{args}")
        res = json.loads(line)
        return res if isinstance(res, list) else [res]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def child(cmd: list[str], args: list[str], timeout: float = 180.0) -> dict:
    """A record from a fresh interpreter of a benchmark script's `--child` mode."""
    t0 = time.perf_counter()
    p = subprocess.run([*cmd, "--child", *args], capture_output=True, text=True, timeout=timeout, cwd="/tmp")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return {"bench": "child_error", "args": args, "rc": p.returncode, "stderr_tail": p.stderr[-800:]}
    rec = json.loads(lines[-1])
    rec["child_wall_s"] = time.perf_counter() - t0
    return rec


def plan(quick: bool) -> tuple[list[tuple], list[tuple], list[list[str]], list[list[str]]]:
    steps = [(d, c, 4096, 1, 10, "euler") for c in ("attitude", "state") for d in DYNAMICS]
    steps += [("first_principles", c, 4096, 1, 10, "rk4") for c in ("attitude", "state")]
    if not quick:
        steps += [("first_principles", "attitude", n, 1, 10, "euler") for n in (1, 16, 256, 16384)]
        steps += [("so_rpy", "attitude", 4096, 1, 10, "rk4")]
    latency = [(d, "attitude") for d in DYNAMICS] + [("first_principles", "state")]
    if quick:
        latency = [("first_principles", "attitude"), ("first_principles", "state")]
    cold = [["cold", "first_principles", "attitude", "1"], ["cold", "first_principles", "attitude", "4096"],
            ["cold", "so_rpy", "attitude", "1"], ["cold", "first_principles", "state", "1"]]  # fmt: skip
    rss = [["rss", "sim", "1"], ["rss", "sim", "4096"], ["rss", "sim_state", "4096"]]
    return steps, latency, cold, rss


def median(xs: list[float]) -> float:
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def key(rec: dict) -> tuple:
    return (rec["bench"], *(rec.get(k) for k in KEYS.get(rec["bench"], ())))


def interleave(pairs, run_ours, run_peer, records: list[dict]) -> None:
    for i, item in enumerate(pairs):
        order = [("ours", run_ours), ("peer", run_peer)]
        for side, fn in order if i % 2 == 0 else order[::-1]:
            for rec in fn(item):
                rec["side"] = side
                records.append(rec)
                print(json.dumps(rec), file=sys.stderr, flush=True)


VALUE = {"sim_step": "drone_steps_per_s_median", "sim_step_latency": "latency_us_median",
         "cold_start": "first_step10_s", "peak_rss": "peak_rss_mib"}  # fmt: skip


def ratios(records: list[dict]) -> list[dict]:
    """One row per configuration: medians over rounds of each side, and the median per-round ratio.

    Throughput ratios are better above 1; latency, compile time and memory ratios below 1.
    """
    by_key: dict[tuple, dict[str, list[dict]]] = {}
    for rec in records:
        if rec["bench"] in KEYS and VALUE[rec["bench"]] in rec:
            by_key.setdefault(key(rec), {}).setdefault(rec["side"], []).append(rec)
    rows = []
    for k, sides in by_key.items():
        if set(sides) != {"ours", "peer"}:
            continue
        field = VALUE[k[0]]
        ours, peer = [r[field] for r in sides["ours"]], [r[field] for r in sides["peer"]]
        per_round = [o / p for o, p in zip(ours, peer, strict=False)]
        row = {"bench": k[0], **dict(zip(KEYS[k[0]], k[1:], strict=True))}
        row.update(ours=median(ours), peer=median(peer), ratio=median(per_round), ratio_per_round=per_round)
        if k[0] == "cold_start":
            o = median([r["ctor_reset_first_step10_s"] for r in sides["ours"]])
            p = median([r["ctor_reset_first_step10_s"] for r in sides["peer"]])
            row.update(ours_ctor_reset_first_step10_s=o, peer_ctor_reset_first_step10_s=p,
                       ctor_reset_first_step10_ratio=o / p)  # fmt: skip
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4096 worlds and two latency configs only")
    ap.add_argument("--rounds", type=int, default=1, help="repeat the throughput and latency pairs this often")
    ap.add_argument("--out", type=Path, default=None, help="write raw records and ratios (JSON lines) here")
    parts = ("steps", "latency", "cold", "rss")
    ap.add_argument("--only", choices=parts, action="append", help="run only these parts (repeatable)")
    ns = ap.parse_args()
    started = datetime.datetime.now(datetime.UTC)
    planned = dict(zip(parts, plan(ns.quick), strict=True))
    steps, latency, cold, rss = (planned[p] if ns.only is None or p in ns.only else [] for p in parts)
    ours = Worker([*OURS, "--worker"], cwd=ROOT)
    peer = Worker([str(PEER_PY), "-c", PEER_WORKER, str(PEER_SCRIPT)], cwd=ROOT)
    records: list[dict] = []
    t0 = time.perf_counter()
    try:
        interleave(cold, lambda a: [child(OURS, a)], lambda a: [child([str(PEER_PY), str(PEER_SCRIPT)], a)], records)
        for r in range(ns.rounds):  # odd rounds flip the order within every pair once more
            run_steps = steps if r % 2 == 0 or not steps else [steps[-1], *steps[:-1]]
            interleave(run_steps, lambda c: ours.call("bench_sim_step", *c), lambda c: peer.call("bench_sim_step", *c),
                       records)  # fmt: skip
            interleave(latency if r % 2 == 0 else latency[::-1], lambda c: ours.call("bench_step_latency", *c),
                       lambda c: peer.call("bench_step_latency", *c), records)  # fmt: skip
        interleave(rss, lambda a: [child(OURS, a)], lambda a: [child([str(PEER_PY), str(PEER_SCRIPT)], a)], records)
    finally:
        ours.close()
        peer.close()
    rows = ratios(records)
    meta = {"bench": "compare_meta", "date_utc": started.isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
            "machine": platform.platform(), "wall_s": time.perf_counter() - t0,
            "command": " ".join(sys.argv)}  # fmt: skip
    for row in rows:
        print(json.dumps(row))
    print(json.dumps(meta))
    if ns.out:
        with ns.out.open("w") as f:
            for rec in [*records, *[{**r, "bench": "ratio", "of": r["bench"]} for r in rows], meta]:
                f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
