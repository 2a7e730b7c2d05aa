"""Where a batched env step's time goes: the whole step and its parts, each timed on its own.

    python benchmarks/env_step_parts.py [--num-envs 1048576] [--device gpu] [--env DroneReachPos-v0]

Prints one JSON line per part, `ms_median` per call over timed trials (state and actions on the
device, each part jitted on its own and run on the env's own state):
- `env.step (NumPy actions)` / `env.step (device actions)`: `gymnasium.make_vec(...,
  jax_outputs=True).step`, fed host arrays as a user's random actions are (one host-to-device
  copy per step) or arrays already on the device;
- `core.masked_step`: the jitted env step itself (physics, evaluation, autoreset, observation);
- `physics (sim step x n_substeps)`: the action's command staged and the sim advanced;
- `physics + evaluate`: the above plus termination, reward terms and success;
- `reset_worlds (1/64 of worlds)`: the autoreset of a typical step's few ended worlds;
- `reset_worlds (no world)`: the autoreset's fixed cost when no world ended;
- `observe`: the observation of every world.
Parts overlap (the step contains the others), so they do not add up exactly; the difference
between the step and the physics is what the env layer costs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.timing import emit, timed_trials  # noqa: E402


def _ms_per_call(fn: Callable[[], object]) -> float:
    """Median ms per call of `fn` (its result blocked on), after a warm-up call that compiles it."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    out = {"last": fn()}
    jax.block_until_ready(out["last"])
    est = time.perf_counter() - t0

    def call() -> None:
        out["last"] = fn()

    return timed_trials(call, lambda: jax.block_until_ready(out["last"]), 1, est)["per_call_ms_median"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, default=16384)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--env", default="DroneReachPos-v0")
    parser.add_argument("--step-kernel", default="auto", help="the sim's step: auto, xla or pallas")
    parser.add_argument("--trace", help="also write a jax.profiler trace of 10 env steps (with a Perfetto JSON) here")
    args = parser.parse_args(argv)

    import gymnasium

    import crazyflow_envs  # noqa: F401
    from crazyflow_envs import core

    n = args.num_envs
    env = gymnasium.make_vec(args.env, num_envs=n, jax_outputs=True, device=args.device, step_kernel=args.step_kernel)
    base = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    host_actions = [rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(4)]
    dev = jax.devices(args.device)[0]
    dev_actions = [jax.device_put(a, dev) for a in host_actions]
    cfg, driver = base.cfg, base._driver
    state, default = driver.state, base.sim.default_data
    action = dev_actions[0]
    few = jax.device_put(np.arange(n) % 64 == 0, dev)
    none = jax.device_put(np.zeros(n, bool), dev)
    counter = {"i": 0}

    def env_step(actions: list) -> Callable[[], object]:
        def run() -> object:
            counter["i"] += 1
            return env.step(actions[counter["i"] % len(actions)])[:4]

        return run

    physics = jax.jit(lambda s, a: core.physics_step(cfg, s, a))
    evaluated = jax.jit(lambda s, a: core.evaluate(cfg, s, core.physics_step(cfg, s, a), a))
    reset = jax.jit(lambda s, d, m: core.reset_worlds(cfg, s, d, m))
    observe = jax.jit(lambda s: core.observe(cfg, s))
    step = core.compiled_step(core.masked_step, cfg)  # what env.step runs
    parts = {
        "env.step (NumPy actions)": env_step(host_actions),
        "env.step (device actions)": env_step(dev_actions),
        "core.masked_step": lambda: step(state, default, action),
        "physics (sim step x n_substeps)": lambda: physics(state, action),
        "physics + evaluate": lambda: evaluated(state, action),
        "reset_worlds (1/64 of worlds)": lambda: reset(state, default, few),
        "reset_worlds (no world)": lambda: reset(state, default, none),
        "observe": lambda: observe(state),
    }
    if args.trace:
        run = env_step(dev_actions)
        jax.block_until_ready(run())
        with jax.profiler.trace(args.trace, create_perfetto_trace=True):
            for _ in range(10):
                res = run()
            jax.block_until_ready(res)
    for name, fn in parts.items():
        ms = _ms_per_call(fn)
        rec = {"bench": "env_step_parts", "env_id": args.env, "num_envs": n, "part": name, "ms_median": ms}
        rec |= {"env_steps_per_s": n / ms * 1e3, "n_substeps": base.n_substeps, "step_kernel": args.step_kernel}
        emit(rec | {"device": str(dev)})


if __name__ == "__main__":
    main()
