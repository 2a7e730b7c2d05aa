"""`RolloutRecorder`: the one module that talks to rerun; logs drones, targets and scalars given as NumPy.

rerun is imported lazily (the `rerun` extra). Rows are buffered and sent column-wise
(`send_columns`, one call per entity) every `flush_every` logged steps and on `close()`, since a
`rerun.log` call per entity and step would cost more than the env step of a large batch.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from crazyflow_envs.visuals import Arrows, Disk, Points, Polyline, Visual
from sim.params import drone_geometry

#: Timelines: env steps since the recording started, and that count in sim time [s].
STEP, SIM_TIME = "step", "sim_time"

#: Entity paths; `w` is the world index in the env, `d` the drone index in the world.
FLOOR = "floor"
WORLD = "world_{w}"
BOUNDS = WORLD + "/bounds"  # static wireframe of the task's allowed box
DRONE = WORLD + "/drone_{d}"  # Transform3D pose of the body frame; the model hangs below it
DRONE_BODY = DRONE + "/body"
DRONE_ARMS = DRONE + "/arms"
DRONE_ROTORS = DRONE + "/rotors"
TRAIL = WORLD + "/trail/drone_{d}"  # LineStrips3D of the path since the episode started
VISUAL = WORLD + "/{name}"  # a visual the task declares (crazyflow_envs.visuals), under its name
VISUAL_ARROW = VISUAL + "/drone_{d}"  # an `Arrows` visual: one entity per drone, from the drone
# Where the built-in tasks' visuals land (their names in `Task.visuals` / `Task.static_visuals`):
GOAL = WORLD + "/goal"  # Points3D: the goal (ReachPos), pad centre (Landing) or formation slots (swarm)
PAD = WORLD + "/pad"  # Ellipsoids3D disk of the landing pad
TARGET_VEL = WORLD + "/target_vel/drone_{d}"  # Arrows3D from the drone along the commanded velocity
REFERENCE = WORLD + "/reference"  # static LineStrips3D: one lap of the reference trajectory
REFERENCE_NOW = WORLD + "/reference_now"  # Points3D: the reference point at the current time
ACTION = WORLD + "/action/drone_{d}"  # Scalars: the 4 action components given to step()
REWARD = WORLD + "/reward"  # Scalars: the reward step() returned
REWARD_TERM = WORLD + "/reward_terms/{term}"  # Scalars: the term `info["reward_<term>"]`
SUCCESS = WORLD + "/is_success"  # Scalars: info["is_success"] as 0 / 1
EPISODE = WORLD + "/episode"  # Scalars: index of the episode the world is in (0 = first recorded)
EVENTS = WORLD + "/events"  # TextLog: episode starts and ends

ROTOR_RADIUS_PER_ARM = 0.5  # drawing only: the geometry table has no prop size; ~half the arm on Crazyflies
_PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]])


def import_rerun() -> Any:  # noqa: ANN401
    """Import rerun, or raise an ImportError that says how to install it."""
    try:
        import rerun as rr
    except ImportError:
        raise ImportError("recording needs rerun-sdk: pip install 'crazyflow-envs[rerun]'") from None
    if not hasattr(rr, "Scalars"):
        raise ImportError(f"recording needs rerun-sdk >= 0.23 (rr.Scalars), found {rr.__version__}")
    return rr


def check_output_path(path: str | os.PathLike) -> Path:
    """`path` as a Path after checking that a recording file can be written there (nothing is created)."""
    p = Path(path).expanduser()
    if p.is_dir():
        raise ValueError(f"recording path {str(p)!r} is a directory; give a file name like out.rrd")
    if not p.parent.is_dir():
        raise ValueError(f"cannot write recording {str(p)!r}: folder {str(p.parent)!r} does not exist")
    target = p if p.exists() else p.parent
    if not os.access(target, os.W_OK):
        raise ValueError(f"cannot write recording {str(p)!r}: {str(target)!r} is not writable")
    return p


class RolloutRecorder:
    """Logs drone poses, trails, targets and per-step scalars of some worlds to one rerun recording.

    Inputs are NumPy arrays of the recorded worlds only, in the order of `worlds`; rows are buffered
    and sent column-wise, so call `close()` (or `flush()`) to get everything into the file.

    Args:
        path: .rrd file to write, or None to only stream to a spawned viewer.
        worlds: env world indices being recorded (they name the entity paths).
        n_drones: drones per world.
        drone: drone parameter set, for the drawn geometry.
        freq: env step rate [Hz], for the `sim_time` timeline.
        spawn: also spawn a rerun viewer and stream to it.
        trail_length: most recent positions kept in a trail [env steps].
        flush_every: logged steps buffered before they are sent.
        application_id: rerun application id.

    """

    def __init__(
        self, path: str | os.PathLike | None, *, worlds: Sequence[int], n_drones: int = 1, drone: str = "cf2x_L250",
        freq: float = 50.0, spawn: bool = False, trail_length: int = 250, flush_every: int = 100,
        application_id: str = "crazyflow_envs",
    ) -> None:  # fmt: skip
        rr = self._rr = import_rerun()
        if path is None and not spawn:
            raise ValueError("give a recording path, spawn=True, or both")
        self.path = None if path is None else check_output_path(path)
        self.worlds, self.n_drones, self.freq = tuple(int(w) for w in worlds), int(n_drones), float(freq)
        self.trail_length, self.flush_every = int(trail_length), int(flush_every)
        self.rec = rr.RecordingStream(application_id, recording_id=os.urandom(16).hex())
        if not self.rec.is_enabled():
            raise RuntimeError("rerun is disabled (RERUN=off in the environment); unset it to record")
        sinks = [rr.FileSink(str(self.path))] if self.path is not None else []
        if spawn:
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks)
        self._frames: list[tuple[int, dict[str, Any], np.ndarray]] = []  # buffered (step, frame, new_episode)
        self._events: dict[int, list[tuple[int, str]]] = {}  # world -> buffered (step, text)
        self._history = [[np.zeros((0, 3)) for _ in range(self.n_drones)] for _ in self.worlds]  # trail so far
        self._log_models(drone_geometry(drone))

    def _static(self, entity: str, archetype: Any) -> None:  # noqa: ANN401
        self.rec.log(entity, archetype, static=True)

    def _log_models(self, geo: dict[str, Any]) -> None:
        rr = self._rr
        self._static("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        props = np.asarray(geo["prop_positions"])
        arm = float(np.linalg.norm(props[0, :2]))
        body = [0.4 * arm, 0.4 * arm, geo["collision_box_half_size"][2] / 2]
        rotor_colors = [[220, 40, 40], [60, 60, 60], [60, 60, 60], [220, 40, 40]]  # motors 0, 3 are at the front
        for i, w in enumerate(self.worlds):
            color = _PALETTE[i % len(_PALETTE)]
            for d in range(self.n_drones):
                self._static(
                    DRONE_BODY.format(w=w, d=d), rr.Boxes3D(half_sizes=[body], colors=[color], fill_mode="solid")
                )
                self._static(
                    DRONE_ARMS.format(w=w, d=d), rr.LineStrips3D([[[0, 0, p[2]], p] for p in props], colors=[color])
                )
                self._static(DRONE_ROTORS.format(w=w, d=d), rr.Ellipsoids3D(
                    centers=props, half_sizes=[[ROTOR_RADIUS_PER_ARM * arm] * 2 + [0.002]] * 4, colors=rotor_colors,
                    fill_mode="solid"))  # fmt: skip

    def log_scene(self, bounds: tuple[float, float] | None = None, visuals: dict[str, Visual] | None = None) -> None:
        """Log the static scene: the floor, the allowed box (half x/y extent, z max [m]) and `visuals`.

        `visuals` are a task's `static_visuals()`: {name: visual} without the world axis, drawn in
        every recorded world (a `Polyline` of (k, 3) points, `Points` (k, 3), a `Disk` centre (3,)).
        """
        rr = self._rr
        half = bounds[0] if bounds else 3.0
        self._static(FLOOR, rr.Boxes3D(centers=[[0, 0, -0.005]], half_sizes=[[half, half, 0.005]],
                                       colors=[[200, 200, 200]], fill_mode="solid"))  # fmt: skip
        for w in self.worlds:
            if bounds is not None:
                box = rr.Boxes3D(centers=[[0, 0, bounds[1] / 2]], half_sizes=[[half, half, bounds[1] / 2]],
                                 colors=[[150, 150, 150]])  # fmt: skip
                self._static(BOUNDS.format(w=w), box)
            for name, vis in (visuals or {}).items():
                if isinstance(vis, Arrows):
                    raise TypeError(f"static visual {name!r}: arrows start at the drones, which move; use a Polyline")
                self._static(VISUAL.format(w=w, name=name), self._archetype(vis))

    def log_frame(self, step: int, frame: dict[str, Any], new_episode: np.ndarray) -> None:
        """Buffer one logged step (sent with the next `flush()`, at the latest after `flush_every` steps).

        Args:
            step: env steps since the recording started (the `step` timeline).
            frame: arrays of the recorded worlds: `pos` (n, D, 3), `quat` (n, D, 4, xyzw) and optionally
                `action` (n, D, 4), `reward` (n[, D]), `reward_terms` {term: (n[, D])}, `is_success`,
                `episode` (n,), `visuals` {name: visual (`crazyflow_envs.visuals`) of the n worlds}.
            new_episode: (n,) bool, the world started an episode since the last logged step (restarts the trail).

        """
        flat = {k: v for k, v in frame.items() if k not in ("reward_terms", "visuals")}
        flat |= {REWARD_TERM.replace("{term}", k): v for k, v in frame.get("reward_terms", {}).items()}
        flat |= {("visual", name): v for name, v in frame.get("visuals", {}).items()}
        self._frames.append((int(step), flat, np.asarray(new_episode, bool)))
        if len(self._frames) >= self.flush_every:
            self.flush()

    def log_event(self, step: int, world: int, text: str) -> None:
        """Add a line to the world's event log (episode starts and ends); `world` is an env world index."""
        self._events.setdefault(world, []).append((int(step), text))

    def flush(self) -> None:
        """Hand the buffered rows to rerun (one `send_columns` call per entity); rerun writes them in the background."""
        rr = self._rr
        frames, self._frames = self._frames, []
        by_key: dict[str, tuple[list[int], list[Any]]] = {}
        for step, flat, _ in frames:
            for k, v in flat.items():
                by_key.setdefault(k, ([], []))[0].append(step)
                by_key[k][1].append(v)
        pos = np.stack(by_key["pos"][1]) if frames else None  # (T, n, D, 3); every frame has a pose
        for key, (steps, values) in by_key.items():
            index = self._index(np.asarray(steps))
            stacked = jax.tree.map(lambda *v: np.stack(v), *values)  # (T, n, ...); a visual's fields likewise
            for i, w in enumerate(self.worlds):
                row = jax.tree.map(lambda v, i=i: v[:, i], stacked)
                for entity, kind, v in self._entities(key, w, row, pos[:, i]):
                    self.rec.send_columns(entity, indexes=index, columns=self._columns(kind, v))
        if frames:
            self._send_trails(np.array([s for s, _, _ in frames]), pos, np.stack([f[2] for f in frames]))
        for w, rows in self._events.items():
            if rows:
                index = self._index(np.array([s for s, _ in rows]))
                self.rec.send_columns(
                    EVENTS.format(w=w), indexes=index, columns=rr.TextLog.columns(text=[t for _, t in rows])
                )
                rows.clear()

    def _index(self, steps: np.ndarray) -> list[Any]:
        rr = self._rr
        return [rr.TimeColumn(STEP, sequence=steps), rr.TimeColumn(SIM_TIME, duration=steps / self.freq)]

    def _entities(self, key: str | tuple, w: int, v: Any, pos: np.ndarray) -> list[tuple[str, str, Any]]:  # noqa: ANN401
        """(entity, kind, values over time) of frame entry `key` (T, ...) for world `w` with poses `pos` (T, D, 3)."""
        drones = range(self.n_drones)
        if isinstance(key, tuple):  # ("visual", name): a task's visual, its fields (T, ...)
            name = key[1]
            if isinstance(v, Arrows):
                return [(VISUAL_ARROW.format(w=w, name=name, d=d), "arrow", (pos[:, d], v.vector[:, d]))
                        for d in drones]  # fmt: skip
            return [(VISUAL.format(w=w, name=name), "visual", v)]
        if key == "pos":
            return []  # logged with the quaternion and as the trail
        if key == "quat":
            return [(DRONE.format(w=w, d=d), "transform", (pos[:, d], v[:, d])) for d in drones]
        if key == "action":
            return [(ACTION.format(w=w, d=d), "scalars", v[:, d]) for d in drones]
        entity = {"reward": REWARD, "is_success": SUCCESS, "episode": EPISODE}.get(key, key)
        return [(entity.format(w=w), "scalars", v.reshape(len(v), -1).astype(np.float64))]

    def _send_trails(self, steps: np.ndarray, pos: np.ndarray, new: np.ndarray) -> None:
        """Each row's trail: the positions (T, n, D, 3) since the episode started, at most `trail_length`."""
        import pyarrow as pa  # a dependency of rerun-sdk

        rr = self._rr
        index = self._index(steps)
        strip_type = rr.components.LineStrip3DBatch._ARROW_DATATYPE
        for i, w in enumerate(self.worlds):
            for d in range(self.n_drones):
                history = self._history[i][d]
                full = np.concatenate([history, pos[:, i, d]]).astype(np.float32)
                ends = len(history) + np.arange(1, len(steps) + 1)
                # a row's trail starts at the last episode start up to it (row 0 continues the history)
                restart = np.where(new[:, i], ends - 1, 0)
                starts = np.maximum(np.maximum.accumulate(restart), ends - self.trail_length)
                lengths = ends - starts
                points = full[np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(lengths.sum())]
                # One Arrow list array instead of a Python list of strips: rerun converts that strip by strip.
                offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
                inner = pa.FixedSizeListArray.from_arrays(pa.array(points.ravel()), type=strip_type.value_type)
                strips = pa.ListArray.from_arrays(offsets, inner, type=strip_type)
                self._history[i][d] = full[starts[-1] : ends[-1]]
                self.rec.send_columns(
                    TRAIL.format(w=w, d=d), indexes=index, columns=rr.LineStrips3D.columns(strips=strips)
                )

    def _columns(self, kind: str, values: Any) -> Any:  # noqa: ANN401
        if kind == "visual":
            return self._visual_columns(values, len(jax.tree.leaves(values)[0]))
        rr = self._rr
        if kind == "transform":
            return rr.Transform3D.columns(translation=values[0], quaternion=values[1])
        if kind == "scalars":
            return rr.Scalars.columns(scalars=values)
        assert kind == "arrow", kind
        return rr.Arrows3D.columns(origins=values[0], vectors=values[1])

    def _visual_columns(self, vis: Visual, n: int) -> Any:  # noqa: ANN401
        """Columns of a `Points`, `Disk` or `Polyline` visual whose fields are (n, ...) over time."""
        rr = self._rr
        color = {} if vis.color is None else {"colors": np.tile([[*vis.color, 255]], (n, 1))}
        if isinstance(vis, Points):
            k = vis.pos.shape[1]
            if color:
                color = {"colors": np.tile([[*vis.color, 255]], (n * k, 1))}
            return rr.Points3D.columns(positions=vis.pos.reshape(-1, 3), **color).partition([k] * n)
        if isinstance(vis, Disk):
            sizes = np.tile([[vis.radius, vis.radius, 0.002]], (n, 1))
            return rr.Ellipsoids3D.columns(centers=vis.center, half_sizes=sizes, fill_mode=["solid"] * n, **color)
        assert isinstance(vis, Polyline), type(vis)
        return rr.LineStrips3D.columns(strips=list(vis.points.astype(np.float32)), **color)

    def _archetype(self, vis: Visual) -> Any:  # noqa: ANN401
        """A rerun archetype of a `Points`, `Disk` or `Polyline` visual without the time axis, for the static scene."""
        rr = self._rr
        color = {} if vis.color is None else {"colors": [list(vis.color)]}
        if isinstance(vis, Points):
            return rr.Points3D(np.reshape(vis.pos, (-1, 3)), **color)
        if isinstance(vis, Disk):
            return rr.Ellipsoids3D(centers=[vis.center], half_sizes=[[vis.radius, vis.radius, 0.002]],
                                   fill_mode="solid", **color)  # fmt: skip
        return rr.LineStrips3D([np.asarray(vis.points)], **color)

    def close(self) -> None:
        """Send everything buffered, wait until the sinks have it, and close the recording."""
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
