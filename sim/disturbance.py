"""External disturbances as an optional step stage."""

from __future__ import annotations

import jax

from sim.stages import StageFn
from sim.state import SimData


def make_disturbance_stage(force_std: float = 0.0, torque_std: float = 0.0) -> StageFn:
    """Step stage drawing a fresh Gaussian world-frame force [N] and torque [N m] every sim step.

    Insert it before the integration stage:

        sim.step_pipeline = {"disturbance": make_disturbance_stage(0.01), **sim.step_pipeline}
        sim.build_step_fn()
    """
    if not (force_std >= 0 and torque_std >= 0):
        raise ValueError(f"force_std and torque_std must be >= 0, got {force_std}, {torque_std}")

    def disturbance_stage(data: SimData) -> SimData:
        key, k_f, k_t = jax.random.split(data.core.rng_key, 3)
        s = data.states
        force = force_std * jax.random.normal(k_f, s.force.shape, s.force.dtype)
        torque = torque_std * jax.random.normal(k_t, s.torque.shape, s.torque.dtype)
        return data.replace(states=s.replace(force=force, torque=torque), core=data.core.replace(rng_key=key))

    return disturbance_stage
