"""Size of the fused kernel's body per configuration: `python kernel_eqns.py` from the repo root (CPU).

Traces the fused step(10) through Pallas' interpreter and counts the equations of its
`pallas_call` body, nested ones included: the "kernel body" column of BENCHMARKS.md, "Fifteenth
session".
"""

import collections

import jax

from sim import Sim
from sim.sim import make_refresh_deriv
from sim.step import compile_step

KINDS = ("cond", "scan", "select_n", "broadcast_in_dim", "sqrt")


def _bodies(eqn: object) -> list:
    """The jaxprs nested in an equation's parameters."""
    out = []
    for v in eqn.params.values():
        for x in v if isinstance(v, (tuple, list)) else [v]:
            body = x if hasattr(x, "eqns") else getattr(x, "jaxpr", None)
            if body is not None and hasattr(body, "eqns"):
                out.append(body)
    return out


def count(jaxpr: object, counts: collections.Counter) -> collections.Counter:
    for eqn in jaxpr.eqns:
        counts[eqn.primitive.name] += 1
        for body in _bodies(eqn):
            count(body, counts)
    return counts


def find_kernel(jaxpr: object) -> object:
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            return eqn.params["jaxpr"]
        for body in _bodies(eqn):
            found = find_kernel(body)
            if found is not None:
                return found
    return None


for dynamics, control in [("so_rpy", "attitude"), ("first_principles", "force_torque"),
                          ("first_principles", "attitude"), ("first_principles", "body_rate"),
                          ("first_principles", "state")]:  # fmt: skip
    s = Sim(n_worlds=256, dynamics=dynamics, control=control)
    step = compile_step(tuple(s.step_pipeline.values()), make_refresh_deriv(s.dynamics), "interpret", None)
    counts = count(find_kernel(jax.make_jaxpr(step.advance, static_argnums=1)(s.data, 10).jaxpr), collections.Counter())
    print(dynamics, control, "kernel equations", sum(counts.values()), {k: counts[k] for k in KINDS})
