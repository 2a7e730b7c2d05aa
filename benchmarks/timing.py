"""Shared timing helpers of the benchmark scripts: JSON-line output and median-of-trials rates."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable

TRIALS = 7  # timed trials per measurement; the median is reported
TRIAL_S = 0.25  # target wall time of one trial [s]
MEASURE_CAP_S = 45.0  # hard cap on the timed part of one measurement [s]


def emit(rec: dict) -> None:
    """Print one record as a JSON line."""
    print(json.dumps(rec), flush=True)


def timed_trials(
    fn: Callable[[], None], block: Callable[[], None], units_per_call: float, est_call_s: float,
    trial_s: float = TRIAL_S,
) -> dict:  # fmt: skip
    """Median, min and max of `units_per_call / seconds` over TRIALS trials of about `trial_s` s each."""
    calls = max(1, int(trial_s / max(est_call_s, 1e-7)))
    rates, per_call = [], []
    t_start = time.perf_counter()
    for _ in range(TRIALS):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        block()
        dt = time.perf_counter() - t0
        rates.append(units_per_call * calls / dt)
        per_call.append(dt / calls)
        if time.perf_counter() - t_start > MEASURE_CAP_S:
            break
    return {
        "median": statistics.median(rates),
        "min": min(rates),
        "max": max(rates),
        "per_call_ms_median": statistics.median(per_call) * 1e3,
        "trials": len(rates),
        "calls_per_trial": calls,
    }
