"""Flight logs for system identification: the schema, NPZ and CSV reading and writing, checks.

A log holds T samples at a constant rate (100 to 500 Hz on a Crazyflie):

| NPZ key | CSV columns | shape | meaning |
| --- | --- | --- | --- |
| `time` | `time` | (T,) | sample time [s], strictly increasing, constant step |
| `pos` | `pos_x, pos_y, pos_z` | (T, 3) | position, world frame, z up [m] |
| `quat` | `quat_x, quat_y, quat_z, quat_w` | (T, 4) | attitude body-to-world, scalar-last |
| `vel` | `vel_x, vel_y, vel_z` | (T, 3) | velocity, world frame [m/s] |
| `cmd` | `cmd_0, cmd_1, cmd_2, cmd_3` | (T, 4) | command held from `time[k]` to `time[k+1]` |
| `ang_vel` (optional) | `ang_vel_x, ang_vel_y, ang_vel_z` | (T, 3) | gyro, body frame [rad/s] |

The command is the input of the model being fitted: for the so_rpy models the attitude command
`[roll, pitch, yaw rad, collective thrust N]`, for first_principles the four rotor-speed commands
[RPM] (motor order of MODELS.md section 1). Without `ang_vel` the body rates are estimated from
the quaternions by central differences. The CSV has one header line with the column names above
(any order; the `ang_vel_*` columns may be left out).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

#: NPZ keys with the CSV column suffixes of each; `ang_vel` is optional.
FIELDS = {
    "time": ("",),
    "pos": ("x", "y", "z"),
    "quat": ("x", "y", "z", "w"),
    "vel": ("x", "y", "z"),
    "cmd": ("0", "1", "2", "3"),
    "ang_vel": ("x", "y", "z"),
}
OPTIONAL = ("ang_vel",)
#: Largest deviation of one time step from the median step, relative, that a log may have.
MAX_DT_JITTER = 0.05


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """A checked flight log (see the module docstring for the schema); arrays are float64."""

    time: np.ndarray  # (T,) [s]
    pos: np.ndarray  # (T, 3) world [m]
    quat: np.ndarray  # (T, 4) body-to-world, scalar-last, unit
    vel: np.ndarray  # (T, 3) world [m/s]
    cmd: np.ndarray  # (T, 4) model input held over [time[k], time[k+1])
    ang_vel: np.ndarray  # (T, 3) body [rad/s], logged or estimated from `quat`

    @property
    def rate(self) -> float:
        """Sample rate [Hz]."""
        return 1.0 / float(np.median(np.diff(self.time)))

    def __len__(self) -> int:
        return len(self.time)


def make_log(
    time: np.ndarray, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
    ang_vel: np.ndarray | None = None,
) -> FlightLog:  # fmt: skip
    """Check arrays against the schema and return a `FlightLog`; ValueError names the bad field."""
    arrays = {"time": time, "pos": pos, "quat": quat, "vel": vel, "cmd": cmd, "ang_vel": ang_vel}
    n = None
    out = {}
    for key, value in arrays.items():
        if value is None:
            continue
        arr = np.asarray(value, dtype=np.float64)
        width = len(FIELDS[key])
        expected = "(T,)" if key == "time" else f"(T, {width})"
        if (key == "time" and arr.ndim != 1) or (key != "time" and (arr.ndim != 2 or arr.shape[1] != width)):
            raise ValueError(f"log field {key!r} must have shape {expected}, got {arr.shape}")
        if n is not None and len(arr) != n:
            raise ValueError(f"log field {key!r} has {len(arr)} samples, 'time' has {n}")
        n = len(arr) if n is None else n
        if not np.all(np.isfinite(arr)):
            raise ValueError(
                f"log field {key!r} holds NaN or inf (first at sample {np.argwhere(~np.isfinite(arr))[0, 0]})"
            )
        out[key] = arr
    if n < 3:
        raise ValueError(f"a log needs at least 3 samples, got {n}")
    dt = np.diff(out["time"])
    if np.any(dt <= 0) or np.max(np.abs(dt / np.median(dt) - 1.0)) > MAX_DT_JITTER:
        raise ValueError(
            f"log field 'time' must increase by a constant step (within {MAX_DT_JITTER:.0%}); "
            "resample the log to a fixed rate first"
        )
    norms = np.linalg.norm(out["quat"], axis=-1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        raise ValueError(
            f"log field 'quat' must hold unit quaternions, norms range {norms.min():.4f}..{norms.max():.4f}"
        )
    out["quat"] = out["quat"] / norms[:, None]
    if "ang_vel" not in out:
        out["ang_vel"] = body_rates_from_quat(out["quat"], out["time"])
    return FlightLog(**out)


def body_rates_from_quat(quat: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Body rates (T, 3) [rad/s] of a scalar-last quaternion sequence, central differences."""
    x, y, z, w = (quat[:-1, i] for i in range(4))
    x2, y2, z2, w2 = (quat[1:, i] for i in range(4))
    # vector and scalar part of conj(q_k) (x) q_{k+1}: the body-frame rotation over one step
    vec = np.stack(
        [w * x2 - x * w2 - y * z2 + z * y2, w * y2 + x * z2 - y * w2 - z * x2, w * z2 - x * y2 + y * x2 - z * w2], -1
    )
    scalar = w * w2 + x * x2 + y * y2 + z * z2
    angle = 2.0 * np.arctan2(np.linalg.norm(vec, axis=-1), np.abs(scalar))
    axis = vec * np.sign(scalar)[:, None] / np.maximum(np.linalg.norm(vec, axis=-1), 1e-12)[:, None]
    step_rates = axis * (angle / np.diff(time))[:, None]  # (T-1, 3), between samples
    rates = np.empty((len(time), 3))
    rates[0], rates[-1] = step_rates[0], step_rates[-1]
    rates[1:-1] = 0.5 * (step_rates[:-1] + step_rates[1:])
    return rates


def load_log(path: str | os.PathLike) -> FlightLog:
    """Read a log from `.npz` (keys) or `.csv` (columns) following the schema above."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"log file {str(path)!r} does not exist")
    if path.suffix == ".npz":
        with np.load(path) as f:
            arrays = {key: f[key] for key in f.files}
    elif path.suffix == ".csv":
        arrays = _read_csv(path)
    else:
        raise ValueError(f"log file {str(path)!r} must end in .npz or .csv")
    missing = [key for key in FIELDS if key not in arrays and key not in OPTIONAL]
    if missing:
        raise ValueError(f"log file {str(path)!r} lacks the field(s) {missing}; see sim.sysid.log for the schema")
    return make_log(**{key: arrays[key] for key in FIELDS if key in arrays})


def save_log(path: str | os.PathLike, log: FlightLog) -> Path:
    """Write `log` as `.npz` or `.csv` (by the suffix of `path`)."""
    path = Path(path)
    arrays = {key: getattr(log, key) for key in FIELDS}
    if path.suffix == ".npz":
        np.savez(path, **arrays)
    elif path.suffix == ".csv":
        names = [_column(key, s) for key, suffixes in FIELDS.items() for s in suffixes]
        table = np.concatenate([arrays[k].reshape(len(log), -1) for k in FIELDS], axis=1)
        np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    else:
        raise ValueError(f"log file {str(path)!r} must end in .npz or .csv")
    return path


def _column(key: str, suffix: str) -> str:
    return f"{key}_{suffix}" if suffix else key


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        header = [name.strip() for name in f.readline().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != len(header):
        raise ValueError(f"log file {str(path)!r}: {len(header)} header columns but {data.shape[1]} data columns")
    index = {name: i for i, name in enumerate(header)}
    arrays = {}
    for key, suffixes in FIELDS.items():
        names = [_column(key, s) for s in suffixes]
        present = [n in index for n in names]
        if all(present):
            cols = data[:, [index[n] for n in names]]
            arrays[key] = cols[:, 0] if key == "time" else cols
        elif any(present):
            raise ValueError(f"log file {str(path)!r} has only some of the columns {names}")
    return arrays
