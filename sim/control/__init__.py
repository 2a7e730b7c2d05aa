"""Controllers of the simulator, usable inside the sim or standalone as pure functions.

Example:
    >>> from sim.control import parametrize, state2attitude
    >>> ctrl = parametrize(state2attitude, "cf2x_L250")
"""

from __future__ import annotations

import functools
from collections.abc import Callable

from sim.control.mellinger import (
    MellingerParams,
    attitude2force_torque,
    force_torque2rotor_vel,
    load_mellinger_params,
    state2attitude,
)

__all__ = [
    "MellingerParams",
    "attitude2force_torque",
    "force_torque2rotor_vel",
    "load_mellinger_params",
    "parametrize",
    "state2attitude",
]


def parametrize(fn: Callable, drone: str) -> Callable:
    """Bind the Mellinger gains of `drone` (e.g. "cf2x_L250") to controller function `fn`."""
    return functools.partial(fn, params=load_mellinger_params(drone))
