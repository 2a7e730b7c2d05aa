"""The built-in stages per component, for the fused GPU step (`sim/fused.py`): layout operations only.

The public `SimData` keeps the component axis last, `(W, D, 3)` and so on. A GPU kernel that keeps
a drone's state in registers needs every component as its own array (lane) instead: the fused
kernel loads each component of the state, the controller memories and the parameters as one lane
per drone of its block, runs the stages of `sim/stages.py` on tuples of such lanes through the
kit `SOA` below, and stores what changed back into the public layout.

A tuple `Vec` stands for an array whose last axis is split; a tuple of tuples `Mat` for a split
`(..., 3, 3)` matrix, `m[i][j]` being entry (i, j). The physics is not written here: the dynamics
models, the integrators and the controller laws are the array functions of `sim.dynamics`,
`sim.integration` and `sim.control.mellinger` (or a registered model's), and `sim.lanes.lane_form`
derives their per-component form from the traced array function, operation for operation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim.control import mellinger
from sim.lanes import Vec, lane_form
from sim.stages import ArrayKit, StageFn, integrate_step, twin


def _select(due: jax.Array | None, new: Vec | jax.Array, old: Vec | jax.Array) -> Vec | jax.Array:
    if due is None:
        return new
    if isinstance(new, tuple):
        return tuple(jnp.where(due, a, b) for a, b in zip(new, old, strict=True))
    return jnp.where(due, new, old)


def _where(cond: jax.Array, new: float | jax.Array, old: Vec) -> Vec:
    return tuple(jnp.where(cond, new, x) for x in old)


def _put(v: Vec, i: int, x: jax.Array) -> Vec:
    return (*v[:i], x, *v[i + 1 :])


def _clip(v: Vec, lo: jax.Array, hi: jax.Array) -> Vec:
    return tuple(jnp.clip(x, lo, hi) for x in v)


#: `sim.stages.ArrayKit` on tuples of per-drone lanes. `any_due` takes `max`, which Triton lowers
#: where it does not lower `any`.
SOA = ArrayKit(
    take=lambda v, a, b: tuple(v[a:b]),
    component=lambda v, i: v[i],
    put=_put,
    scalar=lambda x: x[0],
    select=_select,
    where=_where,
    clip=_clip,
    any_due=lambda due: jnp.max(due.astype(jnp.int32)) > 0,
    dynamics=lambda model: lane_form(model.deriv),
    integrate=lambda model, integrator, dt: lane_form(integrate_step(model, integrator, dt, loop=True)),
    state2attitude=lane_form(mellinger.state2attitude),
    body_rate2attitude=lane_form(mellinger.body_rate2attitude),
    attitude2force_torque=lane_form(mellinger.attitude2force_torque),
    force_torque2rotor_vel=lane_form(mellinger.force_torque2rotor_vel),
    lower=lane_form,
)


def soa_stages(stages: tuple[StageFn, ...]) -> tuple[StageFn, ...] | None:
    """The struct-of-arrays twins of `stages`, or None if any stage is not a built-in one."""
    out = [twin(stage, SOA) for stage in stages]
    return None if any(stage is None for stage in out) else tuple(out)


__all__ = ["SOA", "soa_stages"]
