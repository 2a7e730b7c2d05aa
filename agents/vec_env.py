"""The boundary to Stable-Baselines3: an SB3 `VecEnv` over one batched `DroneVecEnv`.

SB3 2.x does not accept Gymnasium vector envs: it expects a 4-tuple step with same-step reset,
the last observation of a finished episode under `infos[i]["terminal_observation"]` and
`infos[i]["TimeLimit.truncated"]` for time-limit ends. This adapter provides exactly that, with
observations flattened to one float32 vector per env (keys in the Dict space's sorted order).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

import crazyflow_envs  # noqa: F401  (registers the env ids)
from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.policies import flatten_obs
from crazyflow_envs.registration import resolve_id

__all__ = ["BatchedVecEnv", "SB3VecEnv", "flatten_obs", "make_sb3_vec_env"]


class BatchedVecEnv(VecEnv):
    """SB3 plumbing shared by the adapters over one batched env (`self.env`).

    Attributes, method calls and images come from that one env and repeat for each entry.
    """

    env: Any

    def close(self) -> None:
        """Close the underlying env."""
        self.env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:  # noqa: ANN401
        """The batched env's attribute, repeated for each index."""
        return [getattr(self.env, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:  # noqa: ANN401
        """Setting attributes per entry is not possible on one batched env."""
        raise NotImplementedError(
            f"{type(self).__name__} wraps one batched env; its attributes cannot differ per entry"
        )

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:  # noqa: ANN401
        """Call a method of the batched env once and repeat the result for each index."""
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:  # noqa: ANN401
        """No Gymnasium wrappers sit between this adapter and the env."""
        return [False] * len(self._get_indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One RGB image of world 0 (the batch renders one world)."""
        return [self.env.render()]


class SB3VecEnv(BatchedVecEnv):
    """SB3 view of a `DroneVecEnv` (created in SAME_STEP autoreset mode).

    Args:
        env: the batched env; must use autoreset_mode "SameStep".

    """

    def __init__(self, env: DroneVecEnv) -> None:
        if env.metadata["autoreset_mode"] != gymnasium.vector.AutoresetMode.SAME_STEP:
            raise ValueError("SB3VecEnv needs a DroneVecEnv with autoreset_mode='SameStep'")
        self.env = env
        self._keys = list(env.single_observation_space.spaces)  # Dict keeps its keys sorted
        observation_space = spaces.flatten_space(env.single_observation_space)
        super().__init__(env.num_envs, observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seeds: list[int | None] = [None] * env.num_envs
        self._needs_reset = True

    def reset(self) -> np.ndarray:
        """Reset every env; uses the seed given to `seed()` (the first env's) if any."""
        seed = self._seeds[0]
        obs, _ = self.env.reset(seed=seed)
        self._seeds = [None] * self.num_envs
        self._needs_reset = False
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return flatten_obs(obs, self._keys)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (num_envs, 4) for `step_wait`."""
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step all envs; finished envs are reset in the same step."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos = self._infos(info, dones, truncated & ~terminated)
        return flatten_obs(obs, self._keys), reward.astype(np.float32), dones, infos

    def _infos(self, info: dict[str, Any], dones: np.ndarray, time_limit: np.ndarray) -> list[dict[str, Any]]:
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_idx = np.flatnonzero(dones)
        for i in done_idx:  # the per-env dict list is SB3's interface; only finished envs fill it
            final = info["final_obs"][i]  # env i's own observation dict (Gymnasium's SAME_STEP form)
            infos[i] = {
                "terminal_observation": np.concatenate([np.ravel(final[k]) for k in self._keys]).astype(np.float32),
                "TimeLimit.truncated": bool(time_limit[i]),
                "is_success": bool(info["final_info"]["is_success"][i]),
            }
        return infos

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        """Seed the next `reset()` (one seed for the whole batch, as the batch shares one key)."""
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **env_kwargs: Any) -> SB3VecEnv:
    """An SB3 `VecEnv` of `num_envs` envs of `env_id`, batched in one sim; `seed` seeds the first reset."""
    resolve_id(env_id)  # ValueError for an unknown id; a "module:EnvId" id imports its module
    if "autoreset_mode" in env_kwargs:
        raise ValueError("autoreset_mode is fixed to 'SameStep' for SB3")
    env = gymnasium.make_vec(env_id, num_envs=num_envs, autoreset_mode="SameStep", **env_kwargs)
    vec = SB3VecEnv(env)
    if seed is not None:
        vec.seed(seed)
    return vec
