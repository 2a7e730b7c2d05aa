"""Drone models kept in a parameter file of their own, e.g. one fitted by `sim.sysid`.

A drone file is a TOML file with the layout of `sim/assets/drones.toml`, holding one drone:

```toml
[drone.cf2x_L250_fit]
base = "cf2x_L250"        # shipped drone whose geometry and controller gains the file reuses
models = ["so_rpy"]
mass = 0.0328             # every key of [drone.<name>] in drones.toml, same units
inertia = [[1.68e-05, 0.0, 0.0], [0.0, 1.68e-05, 0.0], [0.0, 0.0, 2.98e-05]]
thrust_min = 0.0128
thrust_max = 0.12
arm_length = 0.03253

[drone.cf2x_L250_fit.so_rpy]
thrust_offset = 0.0       # the keys of [drone.<base>.<model>] in drones.toml
thrust_gain = 1.02
rpy_coef = [-485.9, -485.9, -333.2]
...
```

A `Sim` flies it through `make_sim(path, **sim_kwargs)`, or `apply_drone_file(sim, load_drone_file(path))`
for a `Sim(drone=<base>, dynamics=<model>)` built beforehand: both replace the parameters of the
sim's data and of its reset defaults, so `Sim.reset` keeps them.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from pathlib import Path
from typing import Any

import jax
import numpy as np

from sim.config import ConfigError, Dynamics, parse_enum
from sim.params import check_drone, drone_model_params, drone_table, params_from_table
from sim.sim import Sim


@dataclasses.dataclass(frozen=True)
class DroneFile:
    """One drone model read from a drone file."""

    name: str  # the drone's name in the file ([drone.<name>])
    base: str  # shipped drone whose geometry and controller gains are used
    dynamics: Dynamics  # the model the file has parameters for
    table: dict[str, Any]  # merged [drone.<name>] and [drone.<name>.<model>] keys, as in drones.toml


def load_drone_file(path: str | os.PathLike) -> DroneFile:
    """Read a drone file (layout above); raise ValueError naming what is missing or wrong."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"drone file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"drone file {str(path)!r} is not valid TOML: {e}") from None
    drones = doc.get("drone")
    if not isinstance(drones, dict) or len(drones) != 1:
        raise ValueError(f"drone file {str(path)!r} must hold exactly one [drone.<name>] table")
    ((name, entry),) = drones.items()
    base = entry.get("base")
    try:
        check_drone(base)
    except ConfigError as e:
        raise ValueError(f"drone file {str(path)!r}: base: {e}") from None
    models = [k for k, v in entry.items() if isinstance(v, dict)]
    if len(models) != 1:
        raise ValueError(f"drone file {str(path)!r} must hold one model table [drone.{name}.<model>], got {models}")
    dynamics = parse_enum(Dynamics, models[0], f"model table of {str(path)!r}")
    table = {k: v for k, v in entry.items() if not isinstance(v, dict)} | entry[models[0]]
    return DroneFile(name=name, base=base, dynamics=dynamics, table=table)


def shipped_drone(drone: str, dynamics: Dynamics | str, name: str | None = None) -> DroneFile:
    """A shipped drone's model as a `DroneFile` (named `name`, by default `drone`), e.g. a fit's start."""
    dynamics = parse_enum(Dynamics, dynamics, "dynamics")
    return DroneFile(name=name or drone, base=drone, dynamics=dynamics, table=drone_model_params(drone, dynamics))


def write_drone_file(path: str | os.PathLike, drone: DroneFile, comment: str = "") -> Path:
    """Write `drone` as a drone file that `load_drone_file` reads back; `comment` heads the file."""
    path = Path(path)
    model_keys = _model_keys(drone.base, drone.dynamics)
    lines = [f"# {line}" if line else "#" for line in comment.splitlines()]
    lines += ["", f"[drone.{drone.name}]", f'base = "{drone.base}"', f'models = ["{drone.dynamics.value}"]']
    lines += [f"{k} = {_toml_value(v)}" for k, v in drone.table.items() if k not in model_keys | {"base", "models"}]
    lines += ["", f"[drone.{drone.name}.{drone.dynamics.value}]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in drone.table.items() if k in model_keys]
    path.write_text("\n".join(lines) + "\n")
    return path


def apply_drone_file(sim: Sim, drone: DroneFile) -> None:
    """Give every world and drone of `sim` the parameters of `drone`, in its data and reset defaults."""
    if sim.drone != drone.base or sim.dynamics != drone.dynamics:
        raise ValueError(
            f"drone file {drone.name!r} is for drone={drone.base!r}, dynamics={drone.dynamics.value!r}; "
            f"the sim has drone={sim.drone!r}, dynamics={sim.dynamics.value!r}"
        )
    params = params_from_table(drone.table, sim.n_worlds, sim.n_drones)

    def placed(data: Any) -> Any:  # noqa: ANN401
        new = jax.tree.map(lambda a, old: jax.device_put(a, old.sharding), params, data.params)
        return data.replace(params=new)

    sim.default_data = placed(sim.default_data)
    sim.data = placed(sim.data)


def make_sim(drone: str | os.PathLike | DroneFile, **sim_kwargs: Any) -> Sim:  # noqa: ANN401
    """A `Sim` flying the drone of a drone file; `sim_kwargs` are `Sim`'s other arguments."""
    for key in ("drone", "dynamics"):
        if key in sim_kwargs:
            raise TypeError(f"make_sim() takes {key!r} from the drone file, not as a keyword")
    drone = drone if isinstance(drone, DroneFile) else load_drone_file(drone)
    sim = Sim(drone=drone.base, dynamics=drone.dynamics, **sim_kwargs)
    apply_drone_file(sim, drone)
    return sim


def _model_keys(base: str, dynamics: Dynamics) -> set[str]:
    """Keys of the [drone.<base>.<model>] table in drones.toml (the model's own parameters)."""
    return set(drone_table()["drone"][base][dynamics.value])


def _toml_value(value: Any) -> str:  # noqa: ANN401
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value))
