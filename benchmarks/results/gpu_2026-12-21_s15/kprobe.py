"""The fused step's first compile, timed apart: `python kprobe.py DYNAMICS CONTROL N_STEPS [NUM_WARPS]`.

One JSON line with `jit(advance).trace`, `.lower` and `.compile` times at 4,096 worlds on one GPU
(run from the repo root, a fresh process per line): the table "Why the fused kernel's first compile
is long" of BENCHMARKS.md, "Fifteenth session".
"""

import json
import sys
import time

import jax

import sim.fused
from sim import Sim

dynamics, control, n_steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
if len(sys.argv) > 4:
    sim.fused.NUM_WARPS = int(sys.argv[4])
s = Sim(n_worlds=4096, dynamics=dynamics, control=control, device="gpu", step_kernel="pallas")
advance = jax.jit(lambda d: s._step.advance(d, n_steps))
t0 = time.perf_counter()
traced = advance.trace(s.data)
t1 = time.perf_counter()
lowered = traced.lower()
t2 = time.perf_counter()
compiled = lowered.compile()
t3 = time.perf_counter()
jax.block_until_ready(jax.tree.leaves(compiled(s.data)))
print(json.dumps({
    "dyn": dynamics, "ctl": control, "n": n_steps, "warps": sim.fused.NUM_WARPS,
    "trace_s": round(t1 - t0, 3), "lower_s": round(t2 - t1, 3), "compile_s": round(t3 - t2, 3),
}))  # fmt: skip
