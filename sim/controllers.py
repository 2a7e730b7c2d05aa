"""The registry of controllers: a user's control law in place of one stage of the Mellinger cascade.

The cascade (docs/simulator/control.md) runs one control law per level: `state2attitude` on the
state command, `body_rate2attitude`, `attitude2force_torque` and the mixer `force_torque2rotor_vel`.
A `ControllerModel` names a law that replaces one of them, with the same signature, so the stage
around it (its rate, the staging of commands, the gating and per-world selection, the controller
memories and their resets) is the built-in one. Registered in one line, it is picked by name
(`examples/control/speed_limited.py`):

    register_controller(ControllerModel("speed_limited", Control.state, speed_limited))
    sim = Sim(control="state", controller="speed_limited")

It runs on the XLA step as it is and in the fused GPU kernel (`sim/fused.py`) in the per-component
form `sim.lanes.lane_form` derives from it, like the built-in laws.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from sim.config import ConfigError, Control

#: The level a law consumes -> the built-in law it replaces (`sim.control.mellinger`), whose
#: signature and returns it must have.
LAWS = {
    Control.state: "state2attitude",  # (pos, quat, vel, cmd, pos_err_i, *, params, ctrl_freq) -> (rpyt, pos_err_i)
    Control.body_rate: "body_rate2attitude",  # (quat, cmd) -> (rpyt, ang_vel_des)
    Control.attitude: "attitude2force_torque",  # (quat, ang_vel, cmd, r_int, w_prev, w_des_prev, w_des, *, params,
    #                                               ctrl_freq) -> (force_torque, r_int)
    Control.force_torque: "force_torque2rotor_vel",  # (force_torque, *, params) -> rotor speeds [RPM]
}


@dataclasses.dataclass(frozen=True)
class ControllerModel:
    """A control law as the simulator sees it.

    Attributes:
        name: the name `Sim(controller=...)` takes.
        command: the level it consumes, `Control.state`, `body_rate`, `attitude` or `force_torque`;
            it replaces the built-in law of that level (`LAWS`) and writes what that law writes.
        law: the control law, in array form (leading `(W, D)` axes), with the signature and
            returns of the law it replaces; `params` is the drone's `MellingerParams` (its mass,
            gravity and motor limits are there; own gains can be closed over).
    """

    name: str
    command: Control
    law: Callable

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"controller name must be a non-empty string, got {self.name!r}")
        if self.command not in LAWS:
            levels = ", ".join(f"Control.{c.value}" for c in LAWS)
            raise ConfigError(f"controller {self.name!r}: command must be one of {levels}, got {self.command!r}")
        if not callable(self.law):
            raise ConfigError(f"controller {self.name!r}: law must be callable, got {self.law!r}")

    @property
    def stage(self) -> str:
        """The key of the stage it runs in, in `Sim.step_pipeline`."""
        return f"{self.command.value}_control"


_CONTROLLERS: dict[str, ControllerModel] = {}


def register_controller(model: ControllerModel) -> ControllerModel:
    """Add `model` to the registry under `model.name` (replacing an earlier entry of that name)."""
    if not isinstance(model, ControllerModel):
        raise ConfigError(f"register_controller takes a ControllerModel, got {type(model).__name__}")
    if model.name == "mellinger":
        raise ConfigError("controller='mellinger' is the built-in cascade and cannot be replaced")
    _CONTROLLERS[model.name] = model
    return model


def controller_model(name: object) -> ControllerModel:
    """The registered controller called `name`, or a ConfigError listing the registered ones."""
    if not isinstance(name, str) or name not in _CONTROLLERS:
        known = ", ".join(_CONTROLLERS) or "none registered"
        raise ConfigError(f"controller={name!r} is not registered; expected None (Mellinger) or one of: {known}")
    return _CONTROLLERS[name]
