"""Batched, differentiable JAX simulator of Crazyflie quadrotors."""

from sim.config import ConfigError, Control, Dynamics, Integrator
from sim.sim import Sim
from sim.state import SimData

__all__ = ["ConfigError", "Control", "Dynamics", "Integrator", "Sim", "SimData"]
