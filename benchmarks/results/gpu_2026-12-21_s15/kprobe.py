"""First compile of the fused step: python kprobe.py DYN CTL N [NUM_WARPS] -> one JSON line."""
import json, sys, time
import jax
import sim.fused as F
from sim import Sim
dyn, ctl, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
if len(sys.argv) > 4:
    F.NUM_WARPS = int(sys.argv[4])
s = Sim(n_worlds=4096, dynamics=dyn, control=ctl, device="gpu", step_kernel="pallas")
adv = jax.jit(lambda d: s._step.advance(d, n))
t0 = time.perf_counter(); tr = adv.trace(s.data); t1 = time.perf_counter(); lo = tr.lower(); t2 = time.perf_counter()
ex = lo.compile(); t3 = time.perf_counter()
ex(s.data); jax.block_until_ready(jax.tree.leaves(ex(s.data)))
print(json.dumps({"dyn": dyn, "ctl": ctl, "n": n, "warps": F.NUM_WARPS, "trace_s": round(t1 - t0, 3), "lower_s": round(t2 - t1, 3), "compile_s": round(t3 - t2, 3)}), flush=True)
