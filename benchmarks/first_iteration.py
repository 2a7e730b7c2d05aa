"""Time of the first (compiling) and second ppo_jax iteration: `python benchmarks/first_iteration.py`.

Builds the learner and env as `train.py agent=ppo_jax` does (Hydra overrides after `--`, e.g.
`-- ++env.kwargs.device=gpu`), without the persistent compilation cache, and times the trainer's
first `iteration` call (tracing, compiling and running the rollout and the update) and the second.
`--sequential` compiles the update after the rollout's first call instead of beside its compile
(`agents.ppo_jax.compile_chain` turned off), and `CRAZYFLOW_GPU_AUTOTUNE=on` keeps XLA's GPU
autotuning, which train.py turns off: the rows of BENCHMARKS.md, "Fourteenth session". One JSON
line; run it in a fresh process per measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ["CRAZYFLOW_JAX_CACHE"] = "off"
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.jax_cache import configure_gpu_autotune, configure_gpu_memory  # noqa: E402

configure_gpu_autotune()  # as train.py does; CRAZYFLOW_GPU_AUTOTUNE=on keeps XLA's autotuning
configure_gpu_memory()
import jax  # noqa: E402

import agents.ppo_jax  # noqa: E402
from agents.jax_training import make_learner  # noqa: E402
from benchmarks.ppo_jax_compile import ppo_jax_settings  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequential", action="store_true", help="compile the update after the rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides (after --)")
    args = parser.parse_args()
    if args.sequential:
        agents.ppo_jax.compile_chain = lambda *_: None
    settings = ppo_jax_settings(args.seed, args.overrides)
    learner, env = make_learner(settings)
    state = jax.jit(learner.init)(jax.random.key(settings.seed), env.state)
    iteration, _ = learner.programs()
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        state, _ = iteration(state, env.sim.default_data)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t0)
    print(json.dumps({
        "bench": "ppo_jax_first_iteration", "sequential": args.sequential, "first_iteration_s": times[0],
        "second_iteration_s": times[1], "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "device": str(jax.devices()[0]), "load_1min": os.getloadavg()[0],
    }))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
