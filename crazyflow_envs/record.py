"""Record rollouts to rerun: the `RecordRollout` and `RecordSwarmRollout` wrappers and a CLI.

    python -m crazyflow_envs.record DroneReachPos-v0 --out reach.rrd --policy hover
    rerun reach.rrd

The wrappers gather the recorded worlds of each logged step in one jitted call, convert them to
NumPy once, and hand them to `crazyflow_envs.recorder.RolloutRecorder`, the only module that
imports rerun (lazily: the `rerun` extra), outside any jitted code. Entity paths and timelines are
constants there.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from crazyflow_envs.core import reward_info, reward_terms_of
from crazyflow_envs.policies import POLICIES, Policy, load_policy_file, make_policy
from crazyflow_envs.recorder import RolloutRecorder, check_output_path, import_rerun
from crazyflow_envs.registration import resolve_id
from crazyflow_envs.visuals import Points, Visual, check_visuals

if TYPE_CHECKING:
    from crazyflow_envs.base import DroneVecEnv


VisualsFn = Callable[[Any, Any, jax.Array], dict[str, Visual]]  # (sim data, task state, env steps) -> visuals


def _gather_parts(sim: Any, task: Any, steps: jax.Array, idx: jax.Array, visuals: VisualsFn) -> dict[str, Any]:  # noqa: ANN401
    """The recorded worlds' poses and the visuals the task declares for them."""
    s = sim.states
    shown = jax.tree.map(lambda x: x[idx], visuals(sim, task, steps))
    return {"pos": s.pos[idx], "quat": s.quat[idx], "visuals": shown}


@functools.partial(jax.jit, static_argnames="visuals")
def _gather_flat(sim: Any, task: Any, steps: jax.Array, idx: jax.Array, visuals: VisualsFn) -> jax.Array:  # noqa: ANN401
    """`_gather_parts` packed into one (n, k) array: one device-to-host copy per logged step."""
    leaves = jax.tree.leaves(_gather_parts(sim, task, steps, idx, visuals))
    dtype = sim.states.pos.dtype
    return jnp.concatenate([x.reshape(x.shape[0], -1).astype(dtype) for x in leaves], axis=1)


def _numpy(x: Any, idx: np.ndarray) -> np.ndarray:  # noqa: ANN401
    return np.asarray(x)[idx] if isinstance(x, np.ndarray) else np.asarray(jax.device_get(x[jnp.asarray(idx)]))


def _check_every(every: int) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    return int(every)


class _EpisodeLog:
    """Episode bookkeeping and frame gathering shared by `RecordRollout` and `RecordSwarmRollout`."""

    recorder: RolloutRecorder

    def _init_log(self, worlds: tuple[int, ...], every: int, visuals: VisualsFn) -> None:
        self.every, self._idx, self._visuals = _check_every(every), np.asarray(worlds), visuals
        self._jidx, self._layout = jnp.asarray(self._idx), None
        self._steps = 0
        self._new = np.zeros(len(worlds), bool)  # started since the last logged frame
        self._length = np.zeros(len(worlds), int)
        self._episode = np.full(len(worlds), -1)
        self._pending = np.zeros(len(worlds), bool)  # ended at the last step (NextStep resets them in the next)

    def _start(self, started: np.ndarray) -> None:
        self._episode += started
        for i in np.flatnonzero(started):
            self.recorder.log_event(self._steps, int(self._idx[i]), f"episode {self._episode[i]} starts")
        self._new |= started
        self._length[started] = 0

    def _end(self, ended: np.ndarray, how: list[str], success: np.ndarray) -> None:
        for i in np.flatnonzero(ended):
            ok = bool(np.all(success[i]))
            text = f"episode {self._episode[i]} ends after {self._length[i]} steps: {how[i]}, is_success={ok}"
            self.recorder.log_event(self._steps, int(self._idx[i]), text)

    def _log(self, frame: dict[str, Any], sim: Any, task: Any, steps: jax.Array) -> None:  # noqa: ANN401
        """Log `frame` with the recorded worlds' poses and the task's visuals, gathered in one device-to-host copy."""
        args = (sim, task, steps, self._jidx)
        if self._layout is None:
            layout = jax.eval_shape(functools.partial(_gather_parts, visuals=self._visuals), *args)
            check_visuals(layout["visuals"], "the task's visuals()")
            self._layout = layout
        flat, leaves, at = np.asarray(_gather_flat(*args, visuals=self._visuals)), [], 0
        for spec in jax.tree.leaves(self._layout):
            size = int(np.prod(spec.shape[1:]))
            leaves.append(flat[:, at : at + size].reshape(spec.shape).astype(spec.dtype))
            at += size
        got = jax.tree.unflatten(jax.tree.structure(self._layout), leaves)
        frame |= {"pos": got["pos"], "quat": got["quat"], "episode": self._episode.copy(), "visuals": got["visuals"]}
        self.recorder.log_frame(self._steps, frame, self._new)
        self._new = np.zeros_like(self._new)


class RecordRollout(VectorWrapper, _EpisodeLog):
    """Record the rollout of a `DroneVecEnv` (or a wrapper of one) to a rerun .rrd file.

    Every `every`-th env step (and every reset) logs, for each world in `worlds`, the drone pose,
    its trail, the visuals the task declares (`Task.visuals`, `Task.static_visuals`: a goal, a
    pad, a reference path, ...), the actions, the reward, each reward term and
    `is_success`; episode starts and ends are logged at the step they happen (with NextStep
    autoreset, an episode that ended at step t restarts at t + 1). Call `close()` to finish the file.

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
        task = base.cfg.task
        static = check_visuals(task.static_visuals(), f"{type(task).__name__}.static_visuals()")
        self._init_log(worlds, every, task.visuals)
        self.recorder = RolloutRecorder(path, worlds=worlds, n_drones=base.sim.n_drones, drone=base.sim.drone,
                                        freq=base.freq, spawn=spawn, **recorder_kwargs)  # fmt: skip
        self.recorder.log_scene(bounds=task.bounds, visuals=static)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset the env and log the start poses; `options["reset_mask"]` restarts only those worlds."""
        obs, info = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        started = np.ones(len(self._idx), bool) if mask is None or seed is not None else np.asarray(mask)[self._idx]
        self._pending = self._pending & ~started
        self._start(started)
        self._log_env({})
        return obs, info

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
        self._end(term | trunc, ["terminated" if t else "truncated" for t in term], success)
        if mode == AutoresetMode.SAME_STEP:  # reset at once: this step's pose is the next episode's start
            self._start(term | trunc)
        self._pending = term | trunc
        if self._steps % self.every == 0:
            terms = reward_terms_of(info)
            frame = {"action": np.asarray(actions, np.float64)[self._idx].reshape(len(self._idx), -1, 4),
                     "reward": _numpy(reward, self._idx), "is_success": success,
                     "reward_terms": {k: _numpy(v, self._idx) for k, v in terms.items()}}  # fmt: skip
            self._log_env(frame)
        return out

    def _log_env(self, frame: dict[str, Any]) -> None:
        base: DroneVecEnv = self.env.unwrapped  # type: ignore[assignment]
        self._log(frame, base.sim.data, base.state.task, base.state.steps)

    def close(self, **kwargs: Any) -> None:  # noqa: ANN401
        """Finish the recording, then close the env."""
        self.recorder.close()
        super().close(**kwargs)


class RecordSwarmRollout(_EpisodeLog):
    """Record a swarm rollout: a `BatchedSwarmEnv` (worlds `worlds`) or the PettingZoo `SwarmEnv` (its one world).

    Logs what `RecordRollout` logs, for every drone of each recorded world: poses, trails, actions,
    and the formation slots as the world's goal points; rewards and reward terms are per drone
    (one series per drone), `is_success` per world. A world's episode ends when the env reports
    `info["world_done"]` (`BatchedSwarmEnv`) or no agent is left (`SwarmEnv`). Other attributes are
    forwarded to the env. Call `close()` to finish the file.

    Args:
        env: a `BatchedSwarmEnv` or `SwarmEnv`.
        path: .rrd file to write (None with `spawn=True` streams to the viewer only).
        worlds: indices of the worlds to record (only (0,) for a `SwarmEnv`).
        every: log every n-th env step.
        spawn: spawn a rerun viewer and stream to it as well.
        **recorder_kwargs: `trail_length`, `flush_every`, `application_id` of `RolloutRecorder`.

    """

    def __init__(self, env: Any, path: str | os.PathLike | None, worlds: Sequence[int] = (0,), every: int = 1,  # noqa: ANN401
                 spawn: bool = False, **recorder_kwargs: Any) -> None:  # noqa: ANN401  # fmt: skip
        self.env = env
        self._parallel = hasattr(env, "possible_agents")  # the PettingZoo form keeps a 1-world batch in `.batch`
        self._batch = env.batch if self._parallel else env
        worlds = check_worlds(worlds, self._batch.num_worlds)
        self._init_log(worlds, every, _swarm_visuals)
        self.recorder = RolloutRecorder(path, worlds=worlds, n_drones=self._batch.n_drones,
                                        drone=self._batch.sim.drone, freq=self._batch.freq, spawn=spawn,
                                        **recorder_kwargs)  # fmt: skip
        self.recorder.log_scene()

    def __getattr__(self, name: str) -> Any:  # noqa: ANN401
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, Any]:  # noqa: ANN401
        """Reset the env (every world) and log the start poses."""
        out = self.env.reset(seed=seed, options=options)
        self._pending[:] = False
        self._start(np.ones(len(self._idx), bool))
        self._log_env({})
        return out

    def step(self, actions: Any) -> Any:  # noqa: ANN401
        """Step the env; log the step every `every` steps and the end of every recorded episode."""
        out = self.env.step(actions)
        self._steps += 1
        self._length += 1
        action, reward, terminated, info = self._arrays(actions, out)
        ended = np.asarray(info["world_done"])[self._idx]
        success = np.asarray(info["is_success"])[self._idx]
        crashed = [np.flatnonzero(t).tolist() for t in terminated[self._idx]]
        self._end(ended, [f"terminated drones {c}" for c in crashed], success)
        if self._batch.cfg.autoreset:
            self._start(ended)
        if self._steps % self.every == 0:
            frame = {"action": action[self._idx].astype(np.float64), "reward": reward[self._idx],
                     "is_success": success, "reward_terms": {k: np.asarray(v)[self._idx]
                                                             for k, v in reward_terms_of(info).items()}}  # fmt: skip
            self._log_env(frame)
        return out

    def _arrays(self, actions: Any, out: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:  # noqa: ANN401
        """(actions (W, D, 4), rewards (W, D), terminated (W, D), info of arrays) of either env form."""
        if not self._parallel:
            return np.asarray(actions), np.asarray(out[1]), np.asarray(out[2]), out[4]
        agents = self.env.possible_agents
        d = len(agents)

        def per_agent(values: dict, default: float = 0.0) -> np.ndarray:
            return np.array([[values.get(a, default) for a in agents]], np.float64)

        action = np.array([[np.asarray(actions.get(a, np.zeros(4)), np.float64) for a in agents]])
        infos = out[4]
        terms = {a: reward_terms_of(i) for a, i in infos.items()}
        names = sorted({k for t in terms.values() for k in t})
        info = {
            "world_done": np.array([not self.env.agents]),
            "is_success": np.array([any(i["is_success"] for i in infos.values())]),
        } | reward_info({k: per_agent({a: t[k] for a, t in terms.items()}) for k in names})
        return action.reshape(1, d, 4), per_agent(out[1]), per_agent(out[2]).astype(bool), info

    def _log_env(self, frame: dict[str, Any]) -> None:
        state = self._batch.state
        self._log(frame, state.sim, state.slots, state.steps)

    def close(self) -> None:
        """Finish the recording, then close the env."""
        self.recorder.close()
        self.env.close()


def _swarm_visuals(sim: Any, slots: jax.Array, steps: jax.Array) -> dict[str, Visual]:  # noqa: ANN401
    """The swarm's formation slots (W, D, 3), drawn as the world's goal points."""
    return {"goal": Points(slots)}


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
    parser.add_argument("env_id", help=f"one of {list(crazyflow_envs.ENV_IDS)}, or 'module:EnvId'")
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
        resolve_id(args.env_id)  # a "module:EnvId" id imports its module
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
