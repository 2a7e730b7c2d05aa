"""Record rollouts to rerun: `RolloutRecorder`, the `RecordRollout` vector wrapper, and a CLI.

    python -m crazyflow_envs.record DroneReachPos-v0 --out reach.rrd --policy hover
    rerun reach.rrd

rerun is imported lazily (the `rerun` extra) and never runs inside jitted code: each logged step
gathers the recorded worlds in one jitted call, converts them to NumPy once, and buffers rows that
are sent to rerun column-wise (`send_columns`) every `flush_every` logged steps and on `close()`.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from crazyflow_envs.policies import POLICIES, Policy, load_policy_file, make_policy
from crazyflow_envs.tasks.figure_eight import FigureEightTask, figure_eight
from sim.params import drone_geometry

if TYPE_CHECKING:
    from crazyflow_envs.base import DroneVecEnv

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
GOAL = WORLD + "/goal"  # Points3D: the goal (ReachPos) or pad centre (Landing), one point per drone
PAD = WORLD + "/pad"  # Ellipsoids3D disk of the landing pad
TARGET_VEL = WORLD + "/target_vel/drone_{d}"  # Arrows3D from the drone along the commanded velocity
REFERENCE = WORLD + "/reference"  # static LineStrips3D: one lap of the reference trajectory
REFERENCE_NOW = WORLD + "/reference_now"  # Points3D: the reference point at the current time
ACTION = WORLD + "/action/drone_{d}"  # Scalars: the 4 action components given to step()
REWARD = WORLD + "/reward"  # Scalars: the reward step() returned
REWARD_TERM = WORLD + "/reward_terms/{term}"  # Scalars: info["reward_terms"][term]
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
        self.pad_radius = 0.1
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

    def log_scene(
        self, bounds: tuple[float, float] | None = None, reference: np.ndarray | None = None, pad_radius: float = 0.1
    ) -> None:
        """Log the static scene: the floor, the allowed box (half x/y extent, z max [m]), a reference path (k, 3).

        `pad_radius` [m] sizes the landing pad drawn for frames that have a `pad`.
        """
        rr = self._rr
        self.pad_radius = float(pad_radius)
        half = bounds[0] if bounds else 3.0
        self._static(FLOOR, rr.Boxes3D(centers=[[0, 0, -0.005]], half_sizes=[[half, half, 0.005]],
                                       colors=[[200, 200, 200]], fill_mode="solid"))  # fmt: skip
        for w in self.worlds:
            if bounds is not None:
                box = rr.Boxes3D(centers=[[0, 0, bounds[1] / 2]], half_sizes=[[half, half, bounds[1] / 2]],
                                 colors=[[150, 150, 150]])  # fmt: skip
                self._static(BOUNDS.format(w=w), box)
            if reference is not None:
                self._static(REFERENCE.format(w=w), rr.LineStrips3D([reference], colors=[[120, 120, 120]]))

    def log_frame(self, step: int, frame: dict[str, Any], new_episode: np.ndarray) -> None:
        """Buffer one logged step (sent with the next `flush()`, at the latest after `flush_every` steps).

        Args:
            step: env steps since the recording started (the `step` timeline).
            frame: arrays of the recorded worlds: `pos` (n, D, 3), `quat` (n, D, 4, xyzw) and optionally
                `action` (n, D, 4), `reward` (n[, D]), `reward_terms` {term: (n[, D])}, `is_success`,
                `episode` (n,), `goal` (n, k, 3), `pad` (n, 3), `target_vel` (n, D, 3), `reference_now` (n, 3).
            new_episode: (n,) bool, the world started an episode since the last logged step (restarts the trail).

        """
        flat = {k: v for k, v in frame.items() if k != "reward_terms"}
        flat |= {REWARD_TERM.replace("{term}", k): v for k, v in frame.get("reward_terms", {}).items()}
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
            stacked = np.stack(values)  # (T, n, ...)
            for i, w in enumerate(self.worlds):
                for entity, kind, v in self._entities(key, w, stacked[:, i], pos[:, i]):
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

    def _entities(self, key: str, w: int, v: np.ndarray, pos: np.ndarray) -> list[tuple[str, str, Any]]:
        """(entity, kind, values over time) of frame entry `key` (T, ...) for world `w` with poses `pos` (T, D, 3)."""
        drones = range(self.n_drones)
        if key == "pos":
            return []  # logged with the quaternion and as the trail
        if key == "quat":
            return [(DRONE.format(w=w, d=d), "transform", (pos[:, d], v[:, d])) for d in drones]
        if key == "action":
            return [(ACTION.format(w=w, d=d), "scalars", v[:, d]) for d in drones]
        if key == "target_vel":
            return [(TARGET_VEL.format(w=w, d=d), "arrow", (pos[:, d], v[:, d])) for d in drones]
        if key in ("goal", "reference_now"):
            return [((GOAL if key == "goal" else REFERENCE_NOW).format(w=w), "points", v.reshape(len(v), -1, 3))]
        if key == "pad":
            return [(PAD.format(w=w), "disk", v)]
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
        rr, n = self._rr, len(values)
        if kind == "transform":
            return rr.Transform3D.columns(translation=values[0], quaternion=values[1])
        if kind == "scalars":
            return rr.Scalars.columns(scalars=values)
        if kind == "points":
            return rr.Points3D.columns(positions=values.reshape(-1, 3)).partition([values.shape[1]] * n)
        if kind == "arrow":
            return rr.Arrows3D.columns(origins=values[0], vectors=values[1])
        assert kind == "disk", kind
        sizes = np.tile([[self.pad_radius, self.pad_radius, 0.002]], (n, 1))
        colors = np.tile([[40, 160, 40, 255]], (n, 1))
        return rr.Ellipsoids3D.columns(centers=values, half_sizes=sizes, colors=colors, fill_mode=["solid"] * n)

    def close(self) -> None:
        """Send everything buffered, wait until the sinks have it, and close the recording."""
        self.flush()
        self.rec.flush()
        self.rec.disconnect()


def _gather_parts(pos: jax.Array, quat: jax.Array, task: dict, steps: jax.Array, idx: jax.Array,
                  reference_period: float | None, freq: int) -> dict[str, Any]:  # fmt: skip
    """Gather the recorded worlds' poses and task state, and the current reference point if there is one."""
    out = {"pos": pos[idx], "quat": quat[idx], "task": jax.tree.map(lambda x: x[idx], task)}
    if reference_period is not None:
        out["reference_now"] = figure_eight(steps[idx] / freq, reference_period)
    return out


@functools.partial(jax.jit, static_argnames=("reference_period", "freq"))
def _gather_flat(pos: jax.Array, quat: jax.Array, task: dict, steps: jax.Array, idx: jax.Array,
                 reference_period: float | None, freq: int) -> jax.Array:  # fmt: skip
    """`_gather_parts` packed into one (n, k) array: one device-to-host copy per logged step."""
    leaves = jax.tree.leaves(_gather_parts(pos, quat, task, steps, idx, reference_period, freq))
    return jnp.concatenate([x.reshape(x.shape[0], -1).astype(pos.dtype) for x in leaves], axis=1)


def _numpy(x: Any, idx: np.ndarray) -> np.ndarray:  # noqa: ANN401
    return np.asarray(x)[idx] if isinstance(x, np.ndarray) else np.asarray(jax.device_get(x[jnp.asarray(idx)]))


class RecordRollout(VectorWrapper):
    """Record the rollout of a `DroneVecEnv` (or a wrapper of one) to a rerun .rrd file.

    Every `every`-th env step (and every reset) logs, for each world in `worlds`, the drone pose,
    its trail, the task's goal / pad / reference, the actions, the reward, each reward term and
    `is_success`; episode ends are logged at the step they happen. Call `close()` to finish the file.

    Args:
        env: the vector env.
        path: .rrd file to write (None with `spawn=True` streams to the viewer only).
        worlds: indices of the worlds to record.
        every: log every n-th env step.
        spawn: spawn a rerun viewer and stream to it as well.
        **recorder_kwargs: `trail_length`, `flush_every`, `application_id` of `RolloutRecorder`.

    """

    def __init__(self, env: gymnasium.vector.VectorEnv, path: str | os.PathLike | None, worlds: Sequence[int] = (0,),
                 every: int = 1, spawn: bool = False, **recorder_kwargs: Any) -> None:  # noqa: ANN401  # fmt: skip
        super().__init__(env)
        base: DroneVecEnv = env.unwrapped  # type: ignore[assignment]
        worlds = check_worlds(worlds, env.num_envs)
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        self.every, self._idx = int(every), np.asarray(worlds)
        self._jidx, self._layout = jnp.asarray(self._idx), None
        task = base.cfg.task
        self._period = task.trajectory_time if isinstance(task, FigureEightTask) else None
        self.recorder = RolloutRecorder(path, worlds=worlds, n_drones=base.sim.n_drones, drone=base.sim.drone,
                                        freq=base.freq, spawn=spawn, **recorder_kwargs)  # fmt: skip
        reference = None
        if self._period is not None:
            reference = np.asarray(figure_eight(np.linspace(0.0, self._period, 201), self._period))
        self.recorder.log_scene(bounds=task.bounds, reference=reference, pad_radius=getattr(task, "pad_radius", 0.1))
        self._steps = 0
        self._new = np.zeros(len(worlds), bool)
        self._length = np.zeros(len(worlds), int)
        self._episode = np.full(len(worlds), -1)
        self._pending = np.zeros(len(worlds), bool)  # ended at the last step (NextStep resets them in the next)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset the env and log the start poses; `options["reset_mask"]` restarts only those worlds."""
        obs, info = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        started = np.ones(len(self._idx), bool) if mask is None or seed is not None else np.asarray(mask)[self._idx]
        self._pending = self._pending & ~started
        self._start(started)
        self._log({})
        return obs, info

    def _start(self, started: np.ndarray) -> None:
        self._episode += started
        for i in np.flatnonzero(started):
            self.recorder.log_event(self._steps, int(self._idx[i]), f"episode {self._episode[i]} starts")
        self._new |= started
        self._length[started] = 0

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:  # noqa: ANN401
        """Step the env; log the step every `every` steps and the end of every recorded episode."""
        obs, reward, terminated, truncated, info = out = self.env.step(actions)
        self._steps += 1
        self._length += 1
        mode = self.env.metadata.get("autoreset_mode")
        if mode == AutoresetMode.NEXT_STEP:  # worlds that ended at the last step were reset in this one
            self._start(self._pending)
        term, trunc = _numpy(terminated, self._idx), _numpy(truncated, self._idx)
        success = _numpy(info["is_success"], self._idx)
        for i in np.flatnonzero(term | trunc):
            how = "terminated" if term[i] else "truncated"
            text = (
                f"episode {self._episode[i]} ends after {self._length[i]} steps: {how}, is_success={bool(success[i])}"
            )
            self.recorder.log_event(self._steps, int(self._idx[i]), text)
        if mode == AutoresetMode.SAME_STEP:  # reset at once: this step's pose is the next episode's start
            self._start(term | trunc)
        self._pending = term | trunc
        if self._steps % self.every == 0:
            frame = {"action": np.asarray(actions, np.float64)[self._idx].reshape(len(self._idx), -1, 4),
                     "reward": _numpy(reward, self._idx), "is_success": success,
                     "reward_terms": {k: _numpy(v, self._idx) for k, v in info["reward_terms"].items()}}  # fmt: skip
            self._log(frame)
        return out

    def _log(self, frame: dict[str, Any]) -> None:
        base: DroneVecEnv = self.env.unwrapped  # type: ignore[assignment]
        s, state = base.sim.data.states, base.state
        args = (s.pos, s.quat, state.task, state.steps, self._jidx, self._period, base.freq)
        if self._layout is None:
            self._layout = jax.eval_shape(_gather_parts, *args)
        flat, leaves, at = np.asarray(_gather_flat(*args)), [], 0
        for spec in jax.tree.leaves(self._layout):
            size = int(np.prod(spec.shape[1:]))
            leaves.append(flat[:, at : at + size].reshape(spec.shape).astype(spec.dtype))
            at += size
        got = jax.tree.unflatten(jax.tree.structure(self._layout), leaves)
        frame |= {"pos": got["pos"], "quat": got["quat"], "episode": self._episode.copy()}
        task = got["task"]
        if "goal" in task:
            frame["goal"] = task["goal"]
        if "pad" in task:
            frame |= {"goal": task["pad"], "pad": task["pad"]}
        if "target_vel" in task:
            frame["target_vel"] = np.reshape(task["target_vel"], (len(self._idx), -1, 3))
        if "reference_now" in got:
            frame["reference_now"] = got["reference_now"]
        self.recorder.log_frame(self._steps, frame, self._new)
        self._new = np.zeros_like(self._new)

    def close(self, **kwargs: Any) -> None:  # noqa: ANN401
        """Finish the recording, then close the env."""
        self.recorder.close()
        super().close(**kwargs)


def check_worlds(worlds: Sequence[int], num_envs: int) -> tuple[int, ...]:
    """`worlds` as a tuple after checking they are distinct indices in [0, num_envs)."""
    out = tuple(worlds)
    if not out or any(isinstance(w, bool) or not isinstance(w, (int, np.integer)) for w in out):
        raise ValueError(f"worlds must be a non-empty sequence of integers, got {worlds!r}")
    if len(set(out)) != len(out) or min(out) < 0 or max(out) >= num_envs:
        raise ValueError(f"worlds must be distinct indices in [0, {num_envs}), got {list(out)}")
    return tuple(int(w) for w in out)


def record_rollout(env: gymnasium.vector.VectorEnv, policy: Policy, path: str | os.PathLike | None, steps: int,
                   worlds: Sequence[int] = (0,), seed: int | None = None, until_all_done: bool = False,
                   **record_kwargs: Any) -> dict[str, Any]:  # noqa: ANN401  # fmt: skip
    """Run `policy` for `steps` env steps while recording `worlds`; returns a summary; closes `env`.

    `until_all_done` stops once every recorded world has finished an episode.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    rec = RecordRollout(env, path, worlds=worlds, **record_kwargs)
    done = np.zeros(len(rec._idx), bool)
    n_steps = 0
    try:
        obs, _ = rec.reset(seed=seed)
        for n_steps in range(1, steps + 1):  # noqa: B007
            obs, _, terminated, truncated, _ = rec.step(policy(obs))
            done |= np.asarray(terminated)[rec._idx] | np.asarray(truncated)[rec._idx]
            if until_all_done and done.all():
                break
    finally:
        rec.close()
    return {"path": None if path is None else str(path), "steps": n_steps, "worlds": list(rec._idx.tolist()),
            "episodes_finished": int(done.sum())}  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; see the module docstring."""
    import crazyflow_envs

    parser = argparse.ArgumentParser(prog="python -m crazyflow_envs.record", description="Record a rollout to rerun.")
    parser.add_argument("env_id", help=f"one of {list(crazyflow_envs.ENV_IDS)}")
    parser.add_argument("--out", required=True, help="the .rrd file to write")
    parser.add_argument("--num-envs", type=int, default=4, help="parallel worlds (default 4)")
    parser.add_argument("--steps", type=int, default=250, help="env steps to run (default 250)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default="hover", help="random, zero, hover (default) or a run folder / SB3 model")
    parser.add_argument("--worlds", type=int, nargs="+", help="worlds to record (default: all, at most 4)")
    parser.add_argument("--every", type=int, default=1, help="log every n-th step")
    parser.add_argument("--spawn", action="store_true", help="also stream to a spawned rerun viewer")
    args = parser.parse_args(argv)
    try:
        import_rerun()
        if args.env_id not in crazyflow_envs.ENV_IDS:
            raise ValueError(f"unknown env id {args.env_id!r}; expected one of {list(crazyflow_envs.ENV_IDS)}")
        check_output_path(args.out)
        if args.num_envs < 1 or args.steps < 1:
            raise ValueError("--num-envs and --steps must be >= 1")
        worlds = check_worlds(args.worlds if args.worlds else range(min(args.num_envs, 4)), args.num_envs)
        spec, env_kwargs = args.policy, {}
        if spec not in POLICIES:
            if not Path(spec).expanduser().exists():
                raise ValueError(
                    f"unknown policy {spec!r}; expected one of {POLICIES} or an existing run folder / SB3 model"
                )
            spec, env_kwargs = load_policy_file(spec, args.env_id)
        env = gymnasium.make_vec(args.env_id, num_envs=args.num_envs, **env_kwargs)
        policy = make_policy(spec, env.unwrapped, seed=args.seed)
        summary = record_rollout(env, policy, args.out, args.steps, worlds, seed=args.seed, every=args.every,
                                 spawn=args.spawn)  # fmt: skip
    except (ValueError, ImportError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"recorded {summary['steps']} steps of worlds {summary['worlds']} to {args.out}; view with: rerun {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
