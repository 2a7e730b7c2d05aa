"""Configuration enums, the configuration error and frequency validation."""

from __future__ import annotations

import math
import operator
from enum import Enum


class ConfigError(ValueError):
    """An invalid simulator configuration: names the argument and what was expected."""


class Dynamics(str, Enum):
    """Dynamics models (MODELS.md sections 3 and 4)."""

    first_principles = "first_principles"
    so_rpy = "so_rpy"
    so_rpy_rotor = "so_rpy_rotor"
    so_rpy_rotor_drag = "so_rpy_rotor_drag"


class Control(str, Enum):
    """Control modes: which command the user sets (MODELS.md section 6)."""

    state = "state"
    attitude = "attitude"
    body_rate = "body_rate"
    force_torque = "force_torque"
    rotor_vel = "rotor_vel"


class Integrator(str, Enum):
    """Numerical integrators (MODELS.md section 5)."""

    euler = "euler"
    symplectic_euler = "symplectic_euler"
    rk4 = "rk4"


#: Control modes that need rotor-level dynamics: they bypass the Mellinger attitude stage, or feed
#: its body-rate terms, which the fitted so_rpy* models do not have.
ROTOR_LEVEL_CONTROLS = (Control.body_rate, Control.force_torque, Control.rotor_vel)
#: Above this rate float32 time steps lose too much precision (the peer draws the same line).
MAX_FLOAT32_FREQ = 10_000


def parse_enum(enum_cls: type[Enum], value: object, argument: str) -> Enum:
    """Convert a string or enum member to `enum_cls`, or raise ConfigError naming `argument`."""
    try:
        return enum_cls(value)
    except ValueError:
        options = ", ".join(m.value for m in enum_cls)
        raise ConfigError(f"{argument}={value!r} is not valid; expected one of: {options}") from None


def as_int(value: object) -> int | None:
    """`value` as a Python int if it is an integer (Python or NumPy, not bool), else None."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return None
    try:
        return operator.index(value)  # int, np.integer and 0-d integer arrays; floats refuse
    except TypeError:
        return None


def check_count(value: object, argument: str) -> int:
    """Validate a positive integer count such as n_worlds or n_drones (NumPy integers included)."""
    n = as_int(value)
    if n is None or n < 1:
        raise ConfigError(f"{argument} must be an integer >= 1, got {value!r}")
    return n


def check_seed(value: object, argument: str) -> int:
    """Validate a seed: any non-negative integer (Python or NumPy), as Gymnasium documents seeds."""
    n = as_int(value)
    if n is None or n < 0:
        raise ConfigError(f"{argument} must be an integer >= 0, got {value!r}")
    return n


def check_freq(value: object, argument: str) -> int:
    """Validate a positive integer frequency in Hz (an integral float such as 500.0 is accepted)."""
    n = as_int(value)
    if n is None:
        if isinstance(value, bool) or not isinstance(value, float) or not math.isfinite(value) or value != int(value):
            raise ConfigError(f"{argument} must be a positive integer in Hz, got {value!r}")
        n = int(value)
    if n <= 0:
        raise ConfigError(f"{argument} must be a positive integer in Hz, got {value!r}")
    return n


def controller_period(freq: int, ctrl_freq: int, argument: str) -> int:
    """Number of sim steps between two ticks of a controller running at `ctrl_freq` Hz."""
    if ctrl_freq > freq:
        raise ConfigError(f"{argument}={ctrl_freq} Hz must not exceed freq={freq} Hz")
    if freq % ctrl_freq != 0:
        raise ConfigError(
            f"{argument}={ctrl_freq} Hz must divide freq={freq} Hz evenly "
            f"(e.g. {', '.join(str(f) for f in _divisors(freq)[-4:])})"
        )
    return freq // ctrl_freq


def _divisors(n: int) -> list[int]:
    return [d for d in range(1, n + 1) if n % d == 0]
