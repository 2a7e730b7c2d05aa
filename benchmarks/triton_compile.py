"""Where the fused GPU kernel's first compile goes, measured on a CPU: Triton's own compiler, stage by stage.

    pip install triton                  # once; its wheel brings the NVIDIA toolchain (ptxas), no GPU needed
    python benchmarks/triton_compile.py [--config first_principles:attitude:euler ...] [--passes 3]

For each configuration the fused `step(10)` kernel (4,096 worlds) is lowered for CUDA on this
machine: `jax.export` lowers the step for the "cuda" platform, Pallas emits the kernel's Triton IR
on the way (captured here; the export itself then stops, a Triton call has no serialisation
guarantee), and Triton compiles that IR for sm_90 the way XLA does on a card: ttir -> ttgir ->
llir -> ptx -> cubin. One JSON line per configuration: seconds per stage, the slowest MLIR passes
(Triton's `MLIR_ENABLE_TIMING`), the kernel's memory operations (`tt.load` / `tt.store`) and its
operation count after the first stage.

Read with BENCHMARKS.md "Fused kernel compile": on this CPU the totals track the first compile
measured on an H100/H200, and nearly all of it is one pass, TritonGPUCoalesce, which for every
memory operation walks the whole kernel's dependence slice (MLIR's `getSlice`): its cost grows with
the number of memory operations times about the square of the kernel's size.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: The stage-by-stage compile, run in its own interpreter: Triton's MLIR context and JAX's must not share a process.
_COMPILE = r"""
import json, os, re, sys, time, contextlib, io
from triton.backends.compiler import GPUTarget
from triton.backends.nvidia.compiler import CUDABackend
from triton._C.libtriton import ir
backend = CUDABackend(GPUTarget("cuda", 90, 32))
options = backend.parse_options({"num_warps": int(sys.argv[2]), "num_stages": 1})
from triton.compiler import compiler
stages, language = {}, getattr(compiler, "Language", None)
backend.add_stages(stages, options, language.TRITON) if language else backend.add_stages(stages, options)
ctx = ir.context(); ir.load_dialects(ctx); backend.load_dialects(ctx)
src = ir.parse_mlir_module(sys.argv[1], ctx); src.context = ctx
out, meta = {"stage_s": {}}, {}
for name, fn in stages.items():
    t = time.perf_counter()
    src = fn(src, meta)
    out["stage_s"][name] = round(time.perf_counter() - t, 3)
    if name == "ttir":
        text = str(src)
        out["memory_ops"] = len(re.findall(r"\btt\.(load|store)\b", text))
        out["ops"] = len(re.findall(r"^\s+(%|tt\.|scf\.)", text, flags=re.M))
print("RESULT " + json.dumps(out))
"""


def _triton_ir(dynamics: str, control: str, integrator: str, n_worlds: int) -> str:
    """The fused step(10) kernel of one configuration as Triton IR text, lowered for CUDA on this machine."""
    import jax
    from jax._src.pallas.triton import lowering

    from sim import Sim
    from sim.stages import make_refresh_deriv
    from sim.step import make_advance

    captured: list[str] = []
    lower = lowering.lower_jaxpr_to_triton_module

    def capture(*args: object, **kwargs: object) -> object:
        result = lower(*args, **kwargs)
        captured.append(result.module.operation.get_asm(enable_debug_info=False))
        return result

    lowering.lower_jaxpr_to_triton_module = capture
    try:
        sim = Sim(n_worlds=n_worlds, dynamics=dynamics, control=control, integrator=integrator, step_kernel="xla")
        advance = make_advance(tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics), "pallas")
        try:
            jax.export.export(jax.jit(lambda d: advance(d, 10)), platforms=["cuda"])(sim.data)
        except ValueError:
            pass  # raised after lowering: a Triton call cannot be serialised
    finally:
        lowering.lower_jaxpr_to_triton_module = lower
    if not captured:
        raise RuntimeError(f"{dynamics}/{control}/{integrator}: no Triton kernel was lowered (a user stage?)")
    return captured[-1]


def _passes(stderr: str, top: int) -> list[tuple[str, float]]:
    """The `top` slowest passes of Triton's MLIR timing reports."""
    found = re.findall(r"^\s+([0-9.]+) \(\s*[0-9.]+%\)\s+(\w+)\s*$", stderr, flags=re.M)
    times: dict[str, float] = {}
    for sec, name in found:
        if name not in ("Total", "Rest"):
            times[name] = times.get(name, 0.0) + float(sec)
    return sorted(((k, round(v, 3)) for k, v in times.items()), key=lambda kv: -kv[1])[:top]


def main(argv: list[str] | None = None) -> None:
    from benchmarks.fused_check import built_in_configs
    from benchmarks.timing import emit
    from sim.fused import NUM_WARPS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", nargs="*", help="DYNAMICS:CONTROL:INTEGRATOR (default: every built-in one)")
    parser.add_argument("--n-worlds", type=int, default=4096)
    parser.add_argument("--passes", type=int, default=3, help="how many of the slowest MLIR passes to report")
    parser.add_argument("--triton-python", default=sys.executable, help="an interpreter with `triton` installed")
    args = parser.parse_args(argv)

    configs = [tuple(c.split(":")) for c in args.config] if args.config else built_in_configs()
    with tempfile.TemporaryDirectory() as tmp:
        for dynamics, control, integrator in configs:
            path = os.path.join(tmp, "kernel.ttir")
            with open(path, "w") as f:
                f.write(_triton_ir(dynamics, control, integrator, args.n_worlds))
            t0 = time.perf_counter()
            env = os.environ | {"MLIR_ENABLE_TIMING": "1", "TRITON_DEFAULT_FP_FUSION": "1"}
            cmd = [args.triton_python, "-c", _COMPILE, path, str(NUM_WARPS)]
            done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            wall = time.perf_counter() - t0
            line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
            if done.returncode or not line:
                raise RuntimeError(f"Triton compile failed for {dynamics}/{control}: {done.stderr[-2000:]}")
            rec = {"bench": "triton_compile", "dynamics": dynamics, "control": control, "integrator": integrator}
            rec |= json.loads(line[0][len("RESULT ") :]) | {"compile_s": round(wall, 3)}
            emit(rec | {"slowest_passes": _passes(done.stderr, args.passes), "n_worlds": args.n_worlds})


if __name__ == "__main__":
    main()
