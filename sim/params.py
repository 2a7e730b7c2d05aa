"""Physical parameters of the drones, loaded by name from the data files shipped with `sim`.

The numbers in `sim/assets/drones.toml` and `controllers.toml` are those of crazyflow 0.4.0
(learnsyslab), with their sources noted in the files; MODELS.md in the shared parameter folder
documents the equations they belong to.
"""

from __future__ import annotations

import functools
import tomllib
from importlib import resources
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import ConfigError, Dynamics
from sim.structs import pytree_dataclass


@functools.cache
def _load_toml(name: str) -> dict[str, Any]:
    with resources.files("sim.assets").joinpath(name).open("rb") as f:
        return tomllib.load(f)


def drone_table() -> dict[str, Any]:
    """The parsed `drones.toml` (cached; treat as read-only)."""
    return _load_toml("drones.toml")


def controller_table() -> dict[str, Any]:
    """The parsed `controllers.toml` (cached; treat as read-only)."""
    return _load_toml("controllers.toml")


def available_drones() -> tuple[str, ...]:
    """Names of the drones that have parameter sets."""
    return tuple(drone_table()["drone"])


def check_drone(drone: object) -> str:
    """Return `drone` if it names a known drone, else raise ConfigError listing the known ones."""
    if not isinstance(drone, str) or drone not in drone_table()["drone"]:
        raise ConfigError(f"drone={drone!r} is unknown; expected one of: {', '.join(available_drones())}")
    return drone


def drone_model_params(drone: str, dynamics: Dynamics | str) -> dict[str, Any]:
    """Merged `[drone.D]` and `[drone.D.M]` tables: the parameter set of model M for drone D."""
    entry = drone_table()["drone"][check_drone(drone)]
    dynamics = Dynamics(dynamics)
    if dynamics.value not in entry["models"]:
        raise ConfigError(
            f"dynamics={dynamics.value!r} has no parameters for drone={drone!r}; "
            f"expected one of: {', '.join(entry['models'])}"
        )
    base = {k: v for k, v in entry.items() if not isinstance(v, dict)}
    return base | entry[dynamics.value]


def drone_geometry(drone: str) -> dict[str, Any]:
    """Collision and visual geometry of a drone (`[drone.D.geometry]`)."""
    check_drone(drone)
    return drone_table()["drone"][drone]["geometry"]


def mixing_matrix() -> np.ndarray:
    """Mixing matrix (3, 4), rows roll/pitch/yaw, columns motor0..motor3; shared by all drones."""
    return np.asarray(drone_table()["drone"]["cf2x_L250"]["mixing_matrix"], dtype=np.float64)


def gravity() -> np.ndarray:
    """Gravity vector (3,) in the world frame [m/s^2]."""
    return np.asarray(drone_table()["world"]["gravity"], dtype=np.float64)


def floor_clip_z() -> float:
    """Lowest z a drone may reach [m]; below it the sim clamps z and zeroes the velocity."""
    return float(drone_table()["world"]["floor_clip_z"])


@pytree_dataclass
class SimParams:
    """Physical parameters per world and drone; fields a dynamics model does not use are None."""

    mass: jax.Array  # (W, D, 1) [kg]
    J: jax.Array  # (W, D, 3, 3) inertia, body frame [kg m^2]
    J_inv: jax.Array  # (W, D, 3, 3) inverse inertia [1/(kg m^2)]
    gravity: jax.Array  # (W, D, 3) world frame [m/s^2]
    thrust_min: jax.Array  # (W, D, 1) per motor [N]
    thrust_max: jax.Array  # (W, D, 1) per motor [N]
    arm_length: jax.Array  # (W, D, 1) [m]
    thrust_coef: jax.Array | None = None  # (W, D, 3) [N, N/RPM, N/RPM^2]
    torque_coef: jax.Array | None = None  # (W, D, 3) [N m, N m/RPM, N m/RPM^2]
    rpm_min: jax.Array | None = None  # (W, D, 1) rotor command at thrust_min [RPM]
    rpm_max: jax.Array | None = None  # (W, D, 1) rotor command at thrust_max [RPM]
    prop_inertia: jax.Array | None = None  # (W, D, 1) [kg m^2]
    rotor_dyn_rise: jax.Array | None = None  # (W, D, 2) [1/s, 1/(s RPM)]
    rotor_dyn_fall: jax.Array | None = None  # (W, D, 2) [1/s, 1/(s RPM)]
    drag_matrix: jax.Array | None = None  # (W, D, 3, 3) body frame [N/(m/s)]
    thrust_offset: jax.Array | None = None  # (W, D, 1) so_rpy* [N]
    thrust_gain: jax.Array | None = None  # (W, D, 1) so_rpy* [-]
    thrust_lag_coef: jax.Array | None = None  # (W, D, 1) so_rpy_rotor* [1/s]
    rpy_coef: jax.Array | None = None  # (W, D, 3) so_rpy* [1/s^2]
    rpy_rate_coef: jax.Array | None = None  # (W, D, 3) so_rpy* [1/s]
    rpy_cmd_coef: jax.Array | None = None  # (W, D, 3) so_rpy* [1/s^2]


def rpm_for_thrust(thrust_coef: jax.Array, thrust: jax.Array) -> jax.Array:
    """Rotor speed [RPM] giving `thrust` [N] per motor: positive root of k0 + k1 W + k2 W^2 = f.

    NumPy arrays in, NumPy out (a sim's construction); JAX arrays, traced ones too, in, JAX out.
    """
    xp = np if isinstance(thrust_coef, np.ndarray) else jnp
    k0, k1, k2 = thrust_coef[..., 0:1], thrust_coef[..., 1:2], thrust_coef[..., 2:3]
    disc = xp.maximum(k1 * k1 - 4.0 * k2 * (k0 - thrust), 0.0)
    return (-k1 + xp.sqrt(disc)) / (2.0 * k2)


def derive_params(params: SimParams) -> SimParams:
    """Recompute the derived fields (inverse inertia, rotor-command limits) from the base fields.

    On NumPy fields (as `params_from_table` builds them) it runs on the host: done with JAX ops
    outside `jit`, the same arithmetic cost ~1 s of compiling small programs in every process.
    """
    inv = np.linalg.inv if isinstance(params.J, np.ndarray) else jnp.linalg.inv
    params = params.replace(J_inv=inv(params.J))
    if params.thrust_coef is not None:
        params = params.replace(
            rpm_min=rpm_for_thrust(params.thrust_coef, params.thrust_min),
            rpm_max=rpm_for_thrust(params.thrust_coef, params.thrust_max),
        )
    return params


FIELD_SOURCES = {  # SimParams field -> key in drones.toml (public: sim.sysid and sim.drone_file use it)
    "mass": "mass",
    "J": "inertia",
    "thrust_min": "thrust_min",
    "thrust_max": "thrust_max",
    "arm_length": "arm_length",
    "thrust_coef": "thrust_coef",
    "torque_coef": "torque_coef",
    "prop_inertia": "prop_inertia",
    "rotor_dyn_rise": "rotor_dyn_rise",
    "rotor_dyn_fall": "rotor_dyn_fall",
    "drag_matrix": "drag_matrix",
    "thrust_offset": "thrust_offset",
    "thrust_gain": "thrust_gain",
    "thrust_lag_coef": "thrust_lag_coef",
    "rpy_coef": "rpy_coef",
    "rpy_rate_coef": "rpy_rate_coef",
    "rpy_cmd_coef": "rpy_cmd_coef",
}


def float_dtype() -> np.dtype:
    """The simulator's float type: float32, or float64 when x64 is enabled (no program compiled to find out)."""
    return jax.dtypes.canonicalize_dtype(np.float64)


def make_params(
    drone: str, dynamics: Dynamics | str, n_worlds: int, n_drones: int, device: jax.Device | None = None
) -> SimParams:
    """Nominal parameters of `drone` under `dynamics`, tiled to shape (n_worlds, n_drones, ...)."""
    return params_from_table(drone_model_params(drone, dynamics), n_worlds, n_drones, device)


def params_from_table(raw: dict[str, Any], n_worlds: int, n_drones: int, device: jax.Device | None = None) -> SimParams:
    """`SimParams` from a merged parameter table (`drone_model_params`, or a drone file), tiled."""
    dtype = float_dtype()

    def tile(value: Any) -> np.ndarray:  # noqa: ANN401
        arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
        return np.broadcast_to(arr, (n_worlds, n_drones, *arr.shape)).astype(dtype)

    fields = {name: tile(raw[key]) for name, key in FIELD_SOURCES.items() if key in raw}
    fields["gravity"] = tile(gravity())
    fields["J_inv"] = fields["J"]  # replaced by derive_params
    return jax.tree.map(lambda x: jax.device_put(x, device), derive_params(SimParams(**fields)))


def params_to_table(params: SimParams, world: int = 0, drone: int = 0) -> dict[str, Any]:
    """The parameter table (drones.toml keys, plain floats and lists) of one drone of `params`.

    The inverse of `params_from_table` for the base fields; derived fields (J_inv, rpm limits,
    gravity) are left out, as in drones.toml.
    """
    table = {}
    for name, key in FIELD_SOURCES.items():
        value = getattr(params, name)
        if value is not None:
            arr = np.asarray(value[world, drone], dtype=np.float64)
            table[key] = float(arr[0]) if arr.shape == (1,) else arr.tolist()
    return table
