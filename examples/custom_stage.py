"""Custom pipeline stages: a steady wind as a step stage, mass randomization as a reset stage.

    python examples/custom_stage.py

A step stage is a pure function `SimData -> SimData`; `sim.step_pipeline` is an ordered dict of
them, composed into one jitted step by `sim.build_step_fn()`. Reset stages `(data, mask) -> data`
run after the masked worlds were restored to their defaults (`sim.build_reset_fn()`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sim import Control, Sim, SimData
from sim.randomize import randomize_mass
from sim.stages import StageFn


def make_wind_stage(force: tuple[float, float, float]) -> StageFn:
    """Step stage that applies a constant world-frame force [N] to every drone."""
    wind = jnp.asarray(force, jnp.float32)

    def wind_stage(data: SimData) -> SimData:
        s = data.states
        return data.replace(states=s.replace(force=jnp.broadcast_to(wind, s.force.shape)))

    return wind_stage


def main(duration: float = 3.0, n_worlds: int = 4) -> np.ndarray:
    """Hover `n_worlds` drones of random mass in a 0.03 N wind; return their positions [m]."""
    sim = Sim(n_worlds=n_worlds, control=Control.state)
    print("default stages:", list(sim.step_pipeline))
    # Stages run in dict order: the wind must be set before "integrate" reads the state.
    sim.step_pipeline = {"wind": make_wind_stage((0.03, 0.0, 0.0)), **sim.step_pipeline}
    sim.build_step_fn()
    sim.reset_pipeline["randomize_mass"] = randomize_mass(0.8, 1.2)
    sim.build_reset_fn()
    sim.reset()

    cmd = np.zeros((sim.n_worlds, sim.n_drones, 13), np.float32)
    cmd[..., 2] = 0.5  # hover at 0.5 m
    for _ in range(int(duration * sim.control_freq)):
        sim.state_control(cmd)
        sim.step(sim.freq // sim.control_freq)
    pos = np.asarray(sim.data.states.pos[:, 0])
    for w in range(sim.n_worlds):
        print(f"world {w}: mass {float(sim.data.params.mass[w, 0, 0]) * 1e3:.1f} g, position {np.round(pos[w], 3)} m")
    sim.close()
    return pos


if __name__ == "__main__":
    main()
