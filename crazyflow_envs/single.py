"""`SingleDroneEnv`: a plain `gymnasium.Env` over a batched env of one world, for `gymnasium.make`."""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np

from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.seeding import check_seed
from crazyflow_envs.vector_info import strip_masks


def _first(tree: Any) -> Any:  # noqa: ANN401
    """Index 0 of the world axis of every leaf of a (nested) dict of arrays; flags as Python `bool`.

    Gymnasium's vector envs batch a Python `bool` into a bool array but a NumPy `np.bool_` (not an
    `np.number`) into an object array, which libraries such as torchrl cannot read.
    """
    return jax.tree.map(lambda x: bool(x[0]) if x.dtype == np.bool_ else x[0], tree)


class SingleDroneEnv(gymnasium.Env):
    """One drone, one episode at a time: wraps a `DroneVecEnv` with num_envs=1 and no autoreset.

    Args:
        vector_env_cls: the batched task env class.
        **kwargs: forwarded to it (everything but `num_envs` and `autoreset_mode`).

    """

    def __init__(self, vector_env_cls: type[DroneVecEnv], render_mode: str | None = None, **kwargs: Any) -> None:
        for key in ("num_envs", "autoreset_mode", "jax_outputs"):
            if key in kwargs:
                raise ValueError(f"{key} cannot be set for a single env; use gymnasium.make_vec for batches")
        self.vec = vector_env_cls(num_envs=1, autoreset_mode="Disabled", render_mode=render_mode, **kwargs)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = render_mode
        self.metadata = {"render_modes": self.vec.metadata["render_modes"], "render_fps": self.vec.freq}

    @property
    def sim(self) -> Any:  # noqa: ANN401
        """The underlying `sim.Sim`."""
        return self.vec.sim

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Start an episode; `options` may set the task's reset ranges."""
        super().reset(seed=check_seed(seed))  # ValueError before anything changes
        if seed is None and not self.vec._driver.started:
            seed = int(self.np_random.integers(2**31))
        obs, info = self.vec.reset(seed=seed, options=options)
        return _first(obs), _first(info)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:  # noqa: ANN401
        """Advance one env step with `action` of shape (4,)."""
        arr = np.asarray(action)
        if arr.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {arr.shape}")
        obs, reward, terminated, truncated, info = self.vec.step(arr[None])
        return _first(obs), float(reward[0]), bool(terminated[0]), bool(truncated[0]), _first(strip_masks(info))

    def render(self) -> np.ndarray | None:
        """RGB image (render_mode="rgb_array")."""
        return self.vec.render()

    def close(self) -> None:
        """Release the sim."""
        self.vec.close()
