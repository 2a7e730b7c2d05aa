"""Scripted and loaded policies for rollouts on dict observations: random, zero, hover, trained.

Used by the recording CLI (`python -m crazyflow_envs.record`); a policy maps the env's batched dict
observation to actions (num_envs, 4). Trained policies come from a loader that a higher layer
registers as the `crazyflow_envs.policy_loaders` entry point (`agents.checkpoint`, declared in
pyproject.toml), so this package imports nothing from `agents`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from crazyflow_envs.base import DroneVecEnv


Policy = Callable[[dict[str, np.ndarray]], np.ndarray]
#: Entry-point group of trained-policy loaders: `name = "module:function"`, the function mapping
#: (run folder or model file, env id) to (policy on flat observations, the run's env kwargs).
POLICY_LOADERS = "crazyflow_envs.policy_loaders"


def flatten_obs(obs: dict[str, Any], keys: Sequence[str]) -> Any:  # noqa: ANN401
    """Concatenate a batched dict observation (N, ...) into (N, total) float32, in `keys` order.

    NumPy in, NumPy out; JAX arrays (traced ones too) in, a JAX array out.
    """
    xp = jnp if isinstance(obs[keys[0]], jax.Array) else np
    return xp.concatenate([obs[k].reshape(obs[k].shape[0], -1) for k in keys], axis=-1).astype(xp.float32)


@functools.partial(jax.jit, static_argnames=("control", "dynamics", "scale", "drone", "freq"))
def _hover_command(data: Any, target: jax.Array, yaw: jax.Array, integral: jax.Array, *, control: Any,  # noqa: ANN401
                   dynamics: Any, scale: Any, drone: str, freq: int) -> tuple[jax.Array, jax.Array]:  # noqa: ANN401  # fmt: skip
    """Normalised attitude actions (W, 4) of the sim's Mellinger position controller holding `target`."""
    from crazyflow_envs.actions import action_to_command
    from sim.control import parametrize, state2attitude

    s = data.states
    zeros = jnp.zeros_like(target)
    cmd = jnp.concatenate([target, zeros, zeros, yaw[:, None], zeros], axis=-1)[:, None]  # (W, 1, 13)
    rpyt, integral = parametrize(state2attitude, drone)(s.pos, s.quat, s.vel, cmd, integral, ctrl_freq=freq)
    # The env's action -> command map is affine per component: invert it from its values at 0 and 1.
    c0 = action_to_command(jnp.zeros_like(rpyt), data, control, dynamics, scale)
    c1 = action_to_command(jnp.ones_like(rpyt), data, control, dynamics, scale)
    return jnp.clip((rpyt - c0) / (c1 - c0), -1.0, 1.0)[:, 0], integral


class HoverPolicy:
    """Hold each world at the pose its episode started in, using the simulator's own Mellinger controller.

    With `control="attitude"` (the default) the Mellinger position controller (`sim.control.state2attitude`,
    the gains the sim's state-control mode uses, run at the env rate) computes roll, pitch, yaw and thrust,
    which are mapped back through the env's action scaling (clipped to [-1, 1], so tilts beyond
    `max_tilt` saturate). With `control="state"` the env's own state controller does the work and the
    action is the setpoint offset. A new episode is detected from the env's step counter (0 after a reset).
    """

    def __init__(self, env: DroneVecEnv) -> None:
        from sim import Control

        self.env = env
        if env.cfg.control not in (Control.attitude, Control.state):
            raise ValueError(f"the hover policy needs control='attitude' or 'state', got {env.cfg.control.value!r}")
        self._target = self._yaw = self._integral = None

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions (num_envs, 4)."""
        from sim import Control
        from sim.rotation import quat_to_euler

        env, s = self.env, self.env.sim.data.states
        new = np.asarray(env.state.steps) == 0
        if self._target is None:
            self._target, self._yaw, self._integral = (
                np.zeros((env.num_envs, 3)),
                np.zeros(env.num_envs),
                np.zeros((env.num_envs, 1, 3)),
            )
        pos, yaw = np.asarray(s.pos[:, 0]), np.asarray(quat_to_euler(s.quat[:, 0])[:, 2])
        self._target = np.where(new[:, None], pos, self._target)
        self._yaw = np.where(new, yaw, self._yaw)
        self._integral = np.where(new[:, None, None], 0.0, self._integral)
        scale = env.cfg.action_scale
        if env.cfg.control == Control.state:
            offset = (self._target - pos) / scale.max_offset
            return np.clip(np.concatenate([offset, self._yaw[:, None] / scale.max_yaw], axis=-1), -1, 1).astype(
                np.float32
            )
        action, integral = _hover_command(
            env.sim.data, jnp.asarray(self._target, s.pos.dtype), jnp.asarray(self._yaw, s.pos.dtype),
            jnp.asarray(self._integral, s.pos.dtype), control=env.cfg.control, dynamics=env.cfg.dynamics,
            scale=scale, drone=env.sim.drone, freq=env.freq,
        )  # fmt: skip
        self._integral = np.asarray(integral)
        return np.asarray(action, np.float32)


POLICIES = ("random", "zero", "hover")


def load_policy_file(path: str, env_id: str) -> tuple[Callable[[np.ndarray], np.ndarray], dict[str, Any]]:
    """A trained policy on flat observations and its env kwargs, from a run folder or a model file in one.

    Uses the loader registered as the `run` entry point of `POLICY_LOADERS` (the train extra's).
    """
    found = entry_points(group=POLICY_LOADERS, name="run")
    if not found:
        raise ImportError(
            f"loading a trained policy needs the train extra (pip install 'crazyflow-envs[train]'), whose "
            f"{POLICY_LOADERS} entry point 'run' was not found; in a source checkout, reinstall it (pip install -e .)"
        )
    return next(iter(found)).load()(str(Path(path).expanduser()), env_id)


def make_policy(spec: str | Callable, env: DroneVecEnv, seed: int | None = None) -> Policy:
    """Build a policy on dict observations: "random", "zero", "hover", or a callable on flat observations."""
    if callable(spec):
        keys = list(env.single_observation_space.spaces)
        return lambda obs: np.asarray(spec(flatten_obs(obs, keys)), np.float32)
    if spec == "random":
        env.action_space.seed(seed)
        return lambda obs: env.action_space.sample()
    if spec == "zero":
        return lambda obs: np.zeros(env.action_space.shape, np.float32)
    if spec == "hover":
        return HoverPolicy(env)
    raise ValueError(f"unknown policy {spec!r}; expected one of {POLICIES} or a run folder / SB3 model file")
