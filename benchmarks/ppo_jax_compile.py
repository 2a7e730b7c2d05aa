"""Compile time and size of each program of `train.py agent=ppo_jax`: `python benchmarks/ppo_jax_compile.py`.

Builds the learner as `agents.jax_training.train_jax` does (the recipe config, Hydra overrides after
`--`) and compiles its programs one after another in this process, without the persistent cache:
the env reset, the learner init, the rollout and the update (the iteration is these two, and the
device evaluation runs the same rollout program). For each it prints
the seconds to trace, lower and compile (`jax.stages`; compiling also in CPU seconds of the process,
which a busy machine inflates less), the StableHLO op count of the lowered module
and the instruction count of the optimised HLO. Then it runs one iteration and one evaluation twice
(the second of each is the run time without compiling) and prints a digest of the learner state
after one iteration, so two builds can be checked for equal numbers.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import time
from pathlib import Path

os.environ["CRAZYFLOW_JAX_CACHE"] = "off"
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

import train  # noqa: E402, F401  (registers the structured configs with Hydra)
from agents import device_eval  # noqa: E402
from agents.config import TrainSettings  # noqa: E402
from agents.jax_training import EVAL_SEED_OFFSET, make_learner  # noqa: E402
from crazyflow_envs import core  # noqa: E402

_HLO_INSTR = re.compile(r"^\s*(ROOT\s+)?%?[\w.\-]+ = ", re.M)
_MLIR_OP = re.compile(r"\b(stablehlo|chlo|mhlo|func|call)\.[a-z_]+\b|\bcall @")


def stages(name: str, fn: object, *args: object) -> tuple[dict, object]:
    """Trace, lower and compile `jax.jit(fn)` for `args`; the timings, the sizes and the compiled program."""
    t0 = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2, c2 = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    t3, c3 = time.perf_counter(), time.process_time()
    row = {
        "program": name, "trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2, "compile_cpu_s": c3 - c2,
        "mlir_ops": len(_MLIR_OP.findall(lowered.as_text())), "hlo_instr": len(_HLO_INSTR.findall(compiled.as_text())),
    }  # fmt: skip
    return row, compiled


def digest(tree: object) -> str:
    """sha1 of every leaf's bytes (typed keys as their key data): equal digests, equal numbers."""
    h = hashlib.sha1()
    for x in jax.tree.leaves(tree):
        x = jax.random.key_data(x) if jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key) else x
        h.update(np.asarray(jax.device_get(x)).tobytes())
    return h.hexdigest()[:16]


def ppo_jax_settings(seed: int, overrides: list[str]) -> TrainSettings:
    """`train.py agent=ppo_jax seed=SEED OVERRIDES...`'s settings, composed as Hydra does."""
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["agent=ppo_jax", f"seed={seed}", *overrides])
    return OmegaConf.to_object(cfg)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides (after --)")
    args = parser.parse_args()
    settings = ppo_jax_settings(args.seed, args.overrides)
    learner, env = make_learner(settings)  # compiles the reset through the env; timed again below
    rows = []
    reset = core.compiled_reset(core.reset_worlds, core.observe, env.cfg)
    row, _ = stages("env reset", reset, env.state, env.sim.default_data, None)  # env.reset(): every world
    rows.append(row)
    key = jax.random.key(settings.seed)
    row, init = stages("learner init", learner.init, key, env.state)
    rows.append(row)
    state = init(key, env.state)
    default_sim = env.sim.default_data
    # The trainer's two programs (`PPO.programs`): the rollout, then GAE and the updates.
    row, rollout = stages("rollout", learner.rollout, state, default_sim, np.bool_(True))
    rows.append(row)
    after_rollout = rollout(state, default_sim, np.bool_(True))
    row, update = stages("update", learner.update, *after_rollout)
    rows.append(row)
    iteration, eval_rollout = learner.programs()
    obs_keys = tuple(env.single_observation_space.spaces)
    evaluate = device_eval.make_device_evaluator(
        eval_rollout,
        obs_keys,
        settings.env.id,
        settings.eval_episodes,
        settings.seed + EVAL_SEED_OFFSET,
        settings.env.kwargs,
    )
    state1, metrics = iteration(state, default_sim)  # compiles the trainer's rollout and update
    jax.block_until_ready(state1)
    t0 = time.perf_counter()
    evaluate(state1)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = evaluate(state1)
    second = time.perf_counter() - t0
    rows.append({"program": "evaluation (first call - second; its rollout is training's)", "compile_s": first - second})
    t0 = time.perf_counter()
    state2, _ = iteration(state1, default_sim)
    jax.block_until_ready(state2)
    iter_s = time.perf_counter() - t0
    for r in rows:
        print(json.dumps(r))
    total = sum(r["trace_s"] + r["lower_s"] + r["compile_s"] for r in rows if "trace_s" in r)
    print(json.dumps({
        "reset+init+rollout+update_s": total, "iteration_run_s": iter_s, "evaluation_run_s": second,
        "state_after_1": digest(state1), "metrics_after_1": {k: float(v) for k, v in metrics.items()},
        "evaluation": result, "load_1min": os.getloadavg()[0],
    }))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
