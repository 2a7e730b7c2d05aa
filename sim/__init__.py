"""Batched, differentiable JAX simulator of Crazyflie quadrotors."""

from sim.host import split_host_cpu

split_host_cpu()  # before anything starts JAX's CPU backend (sim/host.py)

from sim.config import ConfigError, Control, Dynamics, Integrator  # noqa: E402
from sim.sim import Sim  # noqa: E402
from sim.state import SimData  # noqa: E402

__all__ = ["ConfigError", "Control", "Dynamics", "Integrator", "Sim", "SimData"]
