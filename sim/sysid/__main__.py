"""CLI: fit a model to a flight log, print the parameters and held-out error, write a drone file.

python -m sim.sysid LOG.npz|LOG.csv --dynamics so_rpy|so_rpy_rotor|so_rpy_rotor_drag|first_principles
    [--drone cf2x_L250] [--out fitted.toml] [--iterations 300] [--truth truth.toml]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sim.config import Dynamics
from sim.drone_file import load_drone_file, shipped_drone, write_drone_file
from sim.params import available_drones
from sim.sysid.fit import HORIZONS, FitConfig, PredictionError, fit
from sim.sysid.log import load_log


def _fmt(value: object) -> str:
    return np.array2string(np.asarray(value), precision=6, separator=", ", max_line_width=200)


def _err(e: PredictionError) -> str:
    final = e.pos_final * 1e3
    return f"pos {e.pos * 1e3:.2f} mm, vel {e.vel * 1e3:.1f} mm/s, att {e.att:.3f} deg, final pos {final:.2f} mm"


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m sim.sysid", description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="flight log (.npz or .csv, schema in sim/sysid/log.py)")
    parser.add_argument("--dynamics", required=True, choices=[d.value for d in Dynamics])
    parser.add_argument("--drone", default="cf2x_L250", choices=available_drones(), help="starting model and geometry")
    parser.add_argument("--out", type=Path, help="write the fitted drone file here (TOML)")
    parser.add_argument("--iterations", type=int, default=FitConfig.iterations)
    parser.add_argument(
        "--horizon", type=float, help="scored window length [s] (default: sim.sysid.fit.HORIZONS of the model)"
    )
    parser.add_argument("--held-out", type=float, default=FitConfig.held_out, help="fraction of the log kept out")
    parser.add_argument(
        "--truth", type=Path, help="drone file with the true parameters (synthetic logs): report the errors"
    )
    args = parser.parse_args(argv)
    log = load_log(args.log)
    start = shipped_drone(args.drone, args.dynamics, name=f"{args.drone}_fit")
    horizon = HORIZONS[Dynamics(args.dynamics)] if args.horizon is None else args.horizon
    cfg = FitConfig(iterations=args.iterations, horizon=horizon, held_out=args.held_out)
    print(f"log {args.log}: {len(log)} samples at {log.rate:.1f} Hz ({len(log) / log.rate:.1f} s)")
    result = fit(log, start, cfg, verbose=True)
    print(f"fit took {result.seconds:.1f} s ({cfg.iterations} iterations)")
    for key, value in result.fitted.items():
        print(f"  {key:16s} = {_fmt(value)}   (start {_fmt(result.initial[key])})")
    (tr0, tr1), (te0, te1) = result.train_error, result.held_out_error
    print(f"train error ({tr1.n_windows} windows of {cfg.horizon} s): start {_err(tr0)}; fitted {_err(tr1)}")
    print(f"held-out error ({te1.n_windows} windows of {cfg.horizon} s): start {_err(te0)}; fitted {_err(te1)}")
    if args.truth is not None:
        from sim.sysid.synthetic import recovery_errors

        truth = load_drone_file(args.truth)
        rpm_range = (
            (float(log.cmd.min()), float(log.cmd.max())) if truth.dynamics == Dynamics.first_principles else None
        )
        for key, err in recovery_errors(truth, result.fitted, rpm_range).items():
            print(f"  recovery error {key:16s}: {err:.3%}")
    if args.out is not None:
        comment = (
            f"Fitted by sim.sysid from {args.log} ({len(log)} samples at {log.rate:.1f} Hz), start {args.drone}.\n"
            f"Held-out prediction error over {cfg.horizon} s windows: {_err(te1)}."
        )
        write_drone_file(args.out, result.drone, comment)
        print(f"wrote {args.out}; fly it with sim.drone_file.make_sim({str(args.out)!r})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
