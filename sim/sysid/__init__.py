"""System identification: fit a dynamics model's parameters to a flight log through the simulator.

`sim.sysid.log` defines the log schema, `sim.sysid.fit` the fit (it needs `optax`, part of the
`train` extra), `sim.sysid.synthetic` makes logs with known parameters to validate it. The CLI:
`python -m sim.sysid LOG.npz --dynamics so_rpy --out fitted.toml`.
"""

from sim.sysid.fit import FIT_FIELDS, FitConfig, FitResult, PredictionError, fit
from sim.sysid.log import FlightLog, load_log, make_log, save_log

__all__ = [
    "FIT_FIELDS",
    "FitConfig",
    "FitResult",
    "FlightLog",
    "PredictionError",
    "fit",
    "load_log",
    "make_log",
    "save_log",
]
