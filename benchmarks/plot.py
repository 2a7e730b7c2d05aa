"""Draw `Sim.step` throughput against the number of worlds, ours and the peer's, CPU and GPU.

    python benchmarks/plot.py OUT.png RECORDS.jsonl [RECORDS.jsonl ...]

Reads JSON-line records as the benchmark scripts print them (`compare_peer.py --out`,
`gpu_bench.py`, the peer's GPU script): every `bench: sim_step` record of first_principles
dynamics, attitude control, euler, step(10), one drone per world. A record's side is its `side`
field ("ours" / "peer"; `compare_peer.py` and `.peer/peer_quick.py` set it) or, failing that, the
file name containing "peer"; its machine is the CPU, or for `device` "gpu" the card named in the
file's path ("h100", "h200"), with "fused" for our records of the fused Pallas step (`step_kernel`
"auto" or "pallas"; records without the field predate it). Where one configuration was measured
several times, the median is drawn.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

WORKLOAD = {"dynamics": "first_principles", "control": "attitude", "integrator": "euler", "n_steps_per_call": 10}


def machine_of(rec: dict, path: Path) -> str:
    """"CPU", or "GPU <card>[ fused]" from the record and the card named in its file's path."""
    if rec.get("device") != "gpu":
        return "CPU"
    card = next((c.upper() for c in ("h100", "h200") if c in str(path).lower()), "")
    fused = " fused" if rec.get("step_kernel") in ("auto", "pallas") else ""
    return " ".join(filter(None, ["GPU", card])) + fused


def load(paths: list[Path]) -> dict[tuple[str, str], dict[int, float]]:
    """{(side, machine): {n_worlds: median drone-steps/s}} of the plotted workload."""
    rates: dict[tuple[str, str], dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for path in paths:
        for line in path.read_text().splitlines():
            if not line.startswith("{"):
                continue
            rec = json.loads(line)
            if rec.get("bench") != "sim_step" or "drone_steps_per_s_median" not in rec:
                continue
            if any(rec.get(k, WORKLOAD[k] if k == "integrator" else None) != v for k, v in WORKLOAD.items()):
                continue
            if rec.get("n_drones", 1) != 1:
                continue
            side = rec.get("side") or ("peer" if "peer" in path.name else "ours")
            machine = machine_of(rec, path)
            rates[(side, machine)][int(rec["n_worlds"])].append(float(rec["drone_steps_per_s_median"]))
    return {k: {n: statistics.median(v) for n, v in sorted(by_n.items())} for k, by_n in rates.items()}


def plot(curves: dict[tuple[str, str], dict[int, float]], out: Path, title: str) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    names = {"ours": "crazyflow-envs (ours)", "peer": "crazyflow 0.4.0 (peer)"}
    palettes = {"ours": iter(["tab:blue", "tab:cyan", "tab:purple", "tab:green"]), "peer": iter(["tab:gray", "black"])}
    for (side, machine), points in sorted(curves.items()):
        color = next(palettes.get(side, iter([])), "tab:red")
        ax.plot(list(points), list(points.values()), marker="*" if "fused" in machine else "o", color=color,
                markersize=12 if "fused" in machine else 6, linestyle="--" if machine == "CPU" else "-",
                label=f"{names.get(side, side)}, {machine}")  # fmt: skip
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("worlds (one drone each)")
    ax.set_ylabel("drone-steps per second")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("records", type=Path, nargs="+")
    ap.add_argument("--title", default="Sim.step(10), first_principles + attitude control + euler")
    args = ap.parse_args()
    curves = load(args.records)
    if not curves:
        raise SystemExit(f"no sim_step records of {WORKLOAD} in {[str(p) for p in args.records]}")
    plot(curves, args.out, args.title)
    print(f"wrote {args.out}: {', '.join(f'{s} {m} ({len(p)} sizes)' for (s, m), p in sorted(curves.items()))}")


if __name__ == "__main__":
    main()
