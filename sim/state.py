"""The simulator's data: one frozen pytree `SimData` whose arrays are shaped (n_worlds, n_drones, ...)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import Control
from sim.params import SimParams
from sim.structs import pytree_dataclass, static_field

#: Length of each control mode's command vector.
CMD_SIZE = {Control.state: 13, Control.body_rate: 4, Control.attitude: 4, Control.force_torque: 4, Control.rotor_vel: 4}


@pytree_dataclass
class SimState:
    """Kinematic state of every drone."""

    pos: jax.Array  # (W, D, 3) world frame [m]
    quat: jax.Array  # (W, D, 4) body-to-world, scalar-last [qx, qy, qz, qw]
    vel: jax.Array  # (W, D, 3) world frame [m/s]
    ang_vel: jax.Array  # (W, D, 3) body frame [rad/s]
    rotor_vel: jax.Array  # (W, D, 4) rotor speeds [RPM]; so_rpy_rotor*: collective thrust [N]
    force: jax.Array  # (W, D, 3) external disturbance force, world frame [N]
    torque: jax.Array  # (W, D, 3) external disturbance torque, world frame [N m]
    crashed: jax.Array | None = None  # (W, D) bool, sticky contact flag; only with sim.mjx_scene.enable_crash_detection


@pytree_dataclass
class SimStateDeriv:
    """Time derivative of the state at the current state and committed commands."""

    vel: jax.Array  # (W, D, 3) dpos/dt, world frame [m/s]
    ang_vel: jax.Array  # (W, D, 3) body rate that rotates the quaternion [rad/s]
    acc: jax.Array  # (W, D, 3) dvel/dt, world frame [m/s^2]
    ang_acc: jax.Array  # (W, D, 3) dang_vel/dt, body frame [rad/s^2]
    rotor_acc: jax.Array  # (W, D, 4) drotor_vel/dt [RPM/s] (so_rpy_rotor*: [N/s])


@pytree_dataclass
class StateControl:
    """Mellinger position stage: full-state setpoint -> attitude setpoint."""

    staged_cmd: jax.Array  # (W, D, 13) [x,y,z, vx,vy,vz, ax,ay,az, yaw, wx,wy,wz] in m, m/s, m/s^2, rad, rad/s
    cmd: jax.Array  # (W, D, 13) committed at the last tick
    steps: jax.Array  # (W, 1) int32 sim step of the last tick, -1 after reset
    pos_err_i: jax.Array  # (W, D, 3) integral of the position error [m s]


@pytree_dataclass
class AttitudeControl:
    """Mellinger attitude stage: [roll, pitch, yaw rad, collective thrust N] -> thrust and torques."""

    staged_cmd: jax.Array  # (W, D, 4)
    cmd: jax.Array  # (W, D, 4) committed at the last tick
    steps: jax.Array  # (W, 1) int32 sim step of the last tick, -1 after reset
    ang_vel_des: jax.Array  # (W, D, 3) body-rate feed-forward from the state stage [rad/s]
    r_int_error: jax.Array  # (W, D, 3) integral of the rotation error [s]
    prev_ang_vel: jax.Array  # (W, D, 3) body rate at the last tick [rad/s]
    prev_ang_vel_des: jax.Array  # (W, D, 3) rate setpoint at the last tick [rad/s]


@pytree_dataclass
class BodyRateControl:
    """Memory of the body-rate stage (Mellinger attitude loop driven by a rate setpoint)."""

    staged_cmd: jax.Array  # (W, D, 4) [wx, wy, wz rad/s body, collective thrust N]
    cmd: jax.Array  # (W, D, 4) committed at the last tick
    steps: jax.Array  # (W, 1) int32 sim step of the last tick, -1 after reset


@pytree_dataclass
class ForceTorqueControl:
    """Mixer stage: [collective thrust N, body torques N m] -> rotor speeds."""

    staged_cmd: jax.Array  # (W, D, 4)
    cmd: jax.Array  # (W, D, 4) committed at the last tick
    steps: jax.Array  # (W, 1) int32 sim step of the last tick, -1 after reset


@pytree_dataclass
class RotorVelControl:
    """Rotor-speed command [RPM], applied at every step without staging delay."""

    staged_cmd: jax.Array  # (W, D, 4) [RPM]
    cmd: jax.Array  # (W, D, 4) [RPM] after clipping to the motor range


@pytree_dataclass
class SimControls:
    """Controller memories of the stages the configuration uses; unused stages are None."""

    state: StateControl | None = None
    body_rate: BodyRateControl | None = None
    attitude: AttitudeControl | None = None
    force_torque: ForceTorqueControl | None = None
    rotor_vel: RotorVelControl | None = None


@pytree_dataclass
class SimCore:
    """Bookkeeping shared by all stages."""

    steps: jax.Array  # (W, 1) int32 sim steps since the last reset of each world
    rng_key: jax.Array  # () the one PRNG key of the sim, split where randomness is drawn
    mjx_synced: jax.Array  # () bool, False once the drones moved since poses were copied to MJX
    freq: int = static_field()  # sim step rate [Hz]
    n_worlds: int = static_field()
    n_drones: int = static_field()


@pytree_dataclass
class SimData:
    """Everything the step reads and writes; batch axes are (n_worlds, n_drones) throughout."""

    states: SimState
    states_deriv: SimStateDeriv
    controls: SimControls
    params: SimParams
    core: SimCore


def stage_command(data: SimData, cmd: jax.Array, control: Control) -> SimData:
    """Write `cmd` into the staged command of the `control` mode (pure counterpart of Sim.*_control)."""
    ctrl = getattr(data.controls, control.value)
    return data.replace(controls=data.controls.replace(**{control.value: ctrl.replace(staged_cmd=cmd)}))


def grid_positions(n_drones: int, spacing: float = 1.0) -> np.ndarray:
    """Start positions (n_drones, 3) on a 2-D grid in the z = 0 plane, nearest to the origin first."""
    side = int(np.ceil(np.sqrt(n_drones))) + 1
    ij = np.stack(np.meshgrid(np.arange(-side, side + 1), np.arange(-side, side + 1)), -1).reshape(-1, 2)
    order = np.lexsort((ij[:, 1], ij[:, 0], np.hypot(ij[:, 0], ij[:, 1])))  # stable tie-break: x, y
    xy = ij[order[:n_drones]] * spacing
    return np.concatenate([xy, np.zeros((n_drones, 1))], axis=-1)


def on_device(x: np.ndarray) -> jax.Array:
    """A host array on the default device, compiling nothing.

    Outside `jit`, `jnp.asarray`, `jnp.zeros` and `.at[].set` compile a small program per shape
    (tens of ms each on a GPU); `jax.device_put` compiles none.
    """
    return jax.device_put(np.asarray(x))


def _zeros(shape: tuple[int, ...], dtype: jnp.dtype) -> jax.Array:
    return on_device(np.zeros(shape, dtype))


def make_state(n_worlds: int, n_drones: int, dtype: jnp.dtype) -> SimState:
    """Default state: drones on the start grid, level, at rest, rotors stopped."""
    zeros3 = _zeros((n_worlds, n_drones, 3), dtype)
    pos = np.broadcast_to(grid_positions(n_drones).astype(dtype), (n_worlds, n_drones, 3))
    quat = np.zeros((n_worlds, n_drones, 4), dtype)
    quat[..., 3] = 1.0
    return SimState(
        pos=on_device(pos),
        quat=on_device(quat),
        vel=zeros3,
        ang_vel=zeros3,
        rotor_vel=_zeros((n_worlds, n_drones, 4), dtype),
        force=zeros3,
        torque=zeros3,
    )


def make_state_deriv(n_worlds: int, n_drones: int, dtype: jnp.dtype) -> SimStateDeriv:
    """All-zero state derivative."""
    zeros3 = _zeros((n_worlds, n_drones, 3), dtype)
    return SimStateDeriv(zeros3, zeros3, zeros3, zeros3, _zeros((n_worlds, n_drones, 4), dtype))


def make_controls(stages: tuple[Control, ...], n_worlds: int, n_drones: int, dtype: jnp.dtype) -> SimControls:
    """Controller memories for the controller `stages` (`sim.models.used_stages`), all cleared."""

    def z(k: int) -> jax.Array:
        return _zeros((n_worlds, n_drones, k), dtype)

    never = on_device(np.full((n_worlds, 1), -1, np.int32))
    out = {}
    if Control.state in stages:
        out["state"] = StateControl(staged_cmd=z(13), cmd=z(13), steps=never, pos_err_i=z(3))
    if Control.body_rate in stages:
        out["body_rate"] = BodyRateControl(staged_cmd=z(4), cmd=z(4), steps=never)
    if Control.attitude in stages:
        out["attitude"] = AttitudeControl(
            staged_cmd=z(4), cmd=z(4), steps=never, ang_vel_des=z(3), r_int_error=z(3),
            prev_ang_vel=z(3), prev_ang_vel_des=z(3),
        )  # fmt: skip
    if Control.force_torque in stages:
        out["force_torque"] = ForceTorqueControl(staged_cmd=z(4), cmd=z(4), steps=never)
    if Control.rotor_vel in stages:
        out["rotor_vel"] = RotorVelControl(staged_cmd=z(4), cmd=z(4))
    return SimControls(**out)


def seed_key(seed: int) -> jax.Array:
    """The JAX key of a non-negative int seed of any size; seeds below 2**32 give `jax.random.key(seed)`.

    `jax.random.key` takes only what fits a C long (and, without x64, 32 bits), while Gymnasium
    documents any non-negative int as a seed: the low 32 bits make the key and every further
    32-bit word is folded in, so different seeds give different keys.
    """
    key = jax.random.key(seed & 0xFFFFFFFF)
    seed >>= 32
    while seed:
        key = jax.random.fold_in(key, seed & 0xFFFFFFFF)
        seed >>= 32
    return key


def check_data(value: object, like: SimData, argument: str = "sim.data") -> None:
    """Raise ValueError unless `value` has the tree structure, leaf shapes and dtypes of `like`."""
    leaves, treedef = jax.tree.flatten(value)
    like_leaves, like_treedef = jax.tree.flatten(like)
    if treedef != like_treedef:
        got = {jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(value)[0]}
        want = {jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]}
        diff = [f"{p} missing" for p in sorted(want - got)] + [f"{p} unexpected" for p in sorted(got - want)]
        detail = ", ".join(diff[:4]) or ", ".join(_static_diff(value, like, argument)[:4])
        detail = f": {detail}" if detail else ""
        raise ValueError(f"{argument} must have the structure of the sim's data ({type(like).__name__}){detail}")
    for i, (a, b) in enumerate(zip(leaves, like_leaves, strict=True)):
        if np.shape(a) != b.shape or getattr(a, "dtype", None) != b.dtype:
            path = jax.tree_util.keystr(jax.tree_util.tree_flatten_with_path(like)[0][i][0])
            raise ValueError(
                f"{argument}{path} must have shape {b.shape} and dtype {b.dtype}, "
                f"got shape {np.shape(a)} and dtype {getattr(a, 'dtype', type(a).__name__)}"
            )


def _static_diff(value: object, like: object, path: str) -> list[str]:
    """The static (non-pytree) fields that differ between two trees of dataclasses, as 'path=a, expected b'."""
    if type(value) is not type(like) or not dataclasses.is_dataclass(like):
        return []
    out = []
    for f in dataclasses.fields(like):
        a, b = getattr(value, f.name), getattr(like, f.name)
        if f.metadata.get("static"):
            if a != b:
                out.append(f"{path}.{f.name}={a!r}, expected {b!r}")
        else:
            out.extend(_static_diff(a, b, f"{path}.{f.name}"))
    return out


def make_core(freq: int, n_worlds: int, n_drones: int, rng_key: int | jax.Array) -> SimCore:
    """Step counters at zero, the PRNG key, and a stale MJX flag."""
    key = seed_key(rng_key) if isinstance(rng_key, int) else rng_key
    return SimCore(
        steps=_zeros((n_worlds, 1), np.int32),
        rng_key=key,
        mjx_synced=on_device(np.False_),
        freq=freq,
        n_worlds=n_worlds,
        n_drones=n_drones,
    )
