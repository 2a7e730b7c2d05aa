"""The registry of dynamics models: what the simulator needs to know about each one.

A model is described once, by a `DynamicsModel`: its derivative (an array function, which the XLA
step runs and from which `sim.lanes.lane_form` derives the fused GPU kernel's per-component form),
the command it consumes, the parameter table it reads and its hover thrust. Everything that depends on
the model (which controller stages run, which command the integrator reads, which control modes
are allowed, the hover point the env actions centre on) asks this descriptor instead of branching
on a model's name. A user's model registered with `register_dynamics` runs through `Sim`, on the
XLA step and in the fused kernel, with no other edit (`examples/dynamics/ground_effect.py`):

    register_dynamics(DynamicsModel("ground_effect", ground_effect, Control.rotor_vel, "first_principles"))
    sim = Sim(dynamics="ground_effect", control="attitude")
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim import dynamics as dyn
from sim.config import ROTOR_LEVEL_CONTROLS, ConfigError, Control, Dynamics
from sim.params import SimParams, rpm_for_thrust
from sim.state import SimData


def weight(params: SimParams) -> jax.Array:
    """Weight m |g| per world and drone, (..., 1) [N]."""
    return params.mass * jnp.linalg.norm(params.gravity, axis=-1, keepdims=True)


def _fitted_hover_thrust(params: SimParams) -> jax.Array:
    """The fitted models' thrust command whose modelled thrust offset + gain * cmd is the weight."""
    return (weight(params) - params.thrust_offset) / params.thrust_gain


def _hover_rpm(params: SimParams) -> jax.Array:
    """Rotor speeds that carry the weight, (..., 4) [RPM]: first principles' rotor state in hover."""
    return jnp.broadcast_to(rpm_for_thrust(params.thrust_coef, weight(params) / 4), params.mass.shape[:-1] + (4,))


def _hover_thrust_state(params: SimParams) -> jax.Array:
    """so_rpy_rotor*'s rotor state in hover: the lagged collective thrust [N] in every entry."""
    return jnp.broadcast_to(_fitted_hover_thrust(params), params.mass.shape[:-1] + (4,))


def _no_rotor_state(params: SimParams) -> jax.Array:
    """so_rpy keeps no rotor state (its derivative is zero)."""
    return jnp.zeros(params.mass.shape[:-1] + (4,), params.mass.dtype)


@dataclasses.dataclass(frozen=True)
class DynamicsModel:
    """A dynamics model as the simulator sees it.

    Attributes:
        name: the name `Sim(dynamics=...)` takes.
        deriv: `(state, command, params) -> SimStateDeriv` on arrays with the components last,
            broadcasting over leading batch axes (as the models of `sim.dynamics`).
        command: the committed command it consumes: `Control.rotor_vel`, four rotor speeds [RPM]
            (the whole Mellinger chain can drive it), or `Control.attitude`, [roll, pitch, yaw rad,
            collective thrust N] (state and attitude control).
        params: the model table of `drones.toml` its parameters come from (a built-in model's name).
        hover_thrust: `params -> (..., 1)` collective thrust command that balances gravity [N].
        hover_rotor_state: `params -> (..., 4)` the `rotor_vel` state of a drone in hover (rotor
            speeds, or a lagged thrust): what a start in the air begins with.
    """

    name: str
    deriv: Callable
    command: Control
    params: str
    hover_thrust: Callable[[SimParams], jax.Array] = weight
    hover_rotor_state: Callable[[SimParams], jax.Array] = _hover_rpm

    def __post_init__(self) -> None:
        if not callable(self.deriv):
            raise ConfigError(f"dynamics model {self.name!r}: deriv must be a function, got {self.deriv!r}")
        if self.command not in (Control.rotor_vel, Control.attitude):
            raise ConfigError(f"dynamics model {self.name!r}: command must be Control.rotor_vel or Control.attitude")
        Dynamics(self.params)  # a built-in parameter table

    @property
    def rotor_level(self) -> bool:
        """Whether it takes rotor speeds, so that every control mode can drive it."""
        return self.command == Control.rotor_vel

    def controls(self) -> tuple[Control, ...]:
        """The control modes that can drive it."""
        return tuple(c for c in Control if self.rotor_level or c not in ROTOR_LEVEL_CONTROLS)


_MODELS: dict[str, DynamicsModel] = {}


def register_dynamics(model: DynamicsModel) -> DynamicsModel:
    """Add `model` to the registry under `model.name`; refuses to replace a built-in model."""
    if model.name in Dynamics.__members__:
        raise ConfigError(f"dynamics={model.name!r} is a built-in model and cannot be replaced")
    _MODELS[model.name] = model
    return model


def dynamics_model(name: object) -> DynamicsModel:
    """The registered model called `name` (a `Dynamics` member or a string), or a ConfigError."""
    key = name.value if isinstance(name, Dynamics) else name
    if not isinstance(key, str) or key not in _MODELS:
        raise ConfigError(f"dynamics={name!r} is not valid; expected one of: {', '.join(_MODELS)}")
    return _MODELS[key]


def check_dynamics(name: object) -> Dynamics | str:
    """`name` as `Sim.dynamics` keeps it: a `Dynamics` member for a built-in model, else its name."""
    model = dynamics_model(name)
    return Dynamics(model.name) if model.name in Dynamics.__members__ else model.name


def in_hover(data: SimData, dynamics: Dynamics | str) -> SimData:
    """`data` with every drone's rotor state at hover, for starts in the air instead of from rest."""
    rotor = dynamics_model(dynamics).hover_rotor_state(data.params).astype(data.states.rotor_vel.dtype)
    return data.replace(states=data.states.replace(rotor_vel=rotor))


def used_stages(control: Control, dynamics: Dynamics | str) -> tuple[Control, ...]:
    """Controller stages a configuration runs, from the user's command down to the dynamics input."""
    if not dynamics_model(dynamics).rotor_level:
        return (Control.state, Control.attitude) if control == Control.state else (Control.attitude,)
    if control == Control.body_rate:
        return (Control.body_rate, Control.attitude, Control.force_torque, Control.rotor_vel)
    chain = (Control.state, Control.attitude, Control.force_torque, Control.rotor_vel)
    return chain[chain.index(control) :]


for _model in (
    DynamicsModel("first_principles", dyn.first_principles, Control.rotor_vel, "first_principles"),
    DynamicsModel("so_rpy", dyn.so_rpy, Control.attitude, "so_rpy", _fitted_hover_thrust, _no_rotor_state),
    DynamicsModel(
        "so_rpy_rotor", dyn.so_rpy_rotor, Control.attitude, "so_rpy_rotor", _fitted_hover_thrust, _hover_thrust_state
    ),
    DynamicsModel(
        "so_rpy_rotor_drag",
        dyn.so_rpy_rotor_drag,
        Control.attitude,
        "so_rpy_rotor_drag",
        _fitted_hover_thrust,
        _hover_thrust_state,
    ),  # fmt: skip
):
    _MODELS[_model.name] = _model
