"""Thin, vector-aware wrappers for the batched envs; one hook each.

Gymnasium already ships the generic ones, use them directly on our envs:
`gymnasium.wrappers.vector.FlattenObservation` (dict -> flat Box), `FilterObservation` (drop keys,
e.g. absolute `pos` for goal-relative observations), `NormalizeObservation`, `NormalizeReward`,
`TransformReward` (reward scaling), `RescaleAction`, `ClipAction`, `RecordEpisodeStatistics`, and
`JaxToNumpy` / `JaxToTorch` for `jax_outputs=True` envs.

The wrappers here add what is specific to drones or to per-term rewards. All of them work in
every autoreset mode: in SAME_STEP mode they also transform `info["final_obs"]`, and stateful
ones restart their memory exactly where the env starts a new episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from scipy.spatial.transform import Rotation

from crazyflow_envs.core import reward_terms_of
from crazyflow_envs.vector_info import per_env, stacked_final_obs

#: Observation keys that hold world-frame vectors, and their names after BodyFrameObservation.
WORLD_FRAME_KEYS = ("vel", "difference_to_goal", "difference_to_target_vel")


def _episode_starts(mode: AutoresetMode, prev_done: np.ndarray, done: np.ndarray) -> np.ndarray:  # noqa: D103
    """(N,) bool: envs whose returned observation is the first of a new episode."""
    if mode == AutoresetMode.NEXT_STEP:
        return prev_done
    if mode == AutoresetMode.SAME_STEP:
        return done
    return np.zeros_like(done)


class _ObsTransform(VectorWrapper):
    """Base for observation transforms that also apply to SAME_STEP's `final_obs`."""

    def observations(self, obs: Any) -> Any:  # noqa: ANN401
        """Transform a batch of observations."""
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset and transform the observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        return self.observations(obs), info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:  # noqa: ANN401
        """Step and transform the observation (and the final one)."""
        obs, reward, term, trunc, info = self.env.step(actions)
        if "final_obs" in info:  # one env's observation per entry (SyncVectorEnv's form): transformed as a batch
            final = self.observations(stacked_final_obs(info, self.env.single_observation_space))
            info = info | {"final_obs": per_env(final, info["_final_obs"])}
        return self.observations(obs), reward, term, trunc, info


class FlattenDictObservation(_ObsTransform):
    """Flatten dict observations to one float32 vector in every autoreset mode.

    Same layout as Gymnasium's FlattenObservation, which refuses SAME_STEP (it would leave
    `final_obs` unflattened).
    """

    def __init__(self, env: VectorEnv) -> None:
        super().__init__(env)
        self._dict_space = env.single_observation_space
        self.single_observation_space = spaces.flatten_space(self._dict_space)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def observations(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Concatenate the entries in the Dict space's (sorted) key order."""
        n = self.num_envs
        return np.concatenate([np.asarray(obs[k]).reshape(n, -1) for k in self._dict_space.spaces], -1).astype(
            np.float32
        )


class ObservationNoise(_ObsTransform):
    """Add zero-mean Gaussian noise to observation entries.

    Args:
        env: a batched env with dict observations.
        std: standard deviation per key {key: std} in the key's units, or one float for every key.
        seed: seed of the noise stream (independent of the env's).

    """

    def __init__(self, env: VectorEnv, std: float | dict[str, float], seed: int | None = None) -> None:
        super().__init__(env)
        keys = list(env.single_observation_space.spaces)
        self.std = {k: float(std) for k in keys} if isinstance(std, (int, float)) else dict(std)
        unknown = sorted(set(self.std) - set(keys))
        if unknown:
            raise ValueError(f"std: unknown observation keys {unknown}; expected some of {keys}")
        if any(not np.isfinite(s) or s < 0 for s in self.std.values()):
            raise ValueError(f"std must be finite and >= 0, got {self.std}")
        self._rng = np.random.default_rng(seed)

    def observations(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Noisy copy, clipped back into the observation space."""
        out = dict(obs)
        for k, s in self.std.items():
            box = self.single_observation_space[k]
            noisy = obs[k] + self._rng.normal(0.0, s, obs[k].shape).astype(obs[k].dtype)
            out[k] = np.clip(noisy, box.low, box.high)
        return out


class BodyFrameObservation(_ObsTransform):
    """Express world-frame vectors (velocity, goal offsets) in the drone's body frame.

    The body frame turns with the drone's yaw, so a policy sees the same picture whichever way it
    faces. Keys `vel`, `difference_to_goal`, `difference_to_target_vel` present in the observation
    are replaced by their body-frame versions with the suffix `_body`.
    """

    def __init__(self, env: VectorEnv) -> None:
        super().__init__(env)
        old = env.single_observation_space.spaces
        self.keys = [k for k in WORLD_FRAME_KEYS if k in old]
        if not self.keys:
            raise ValueError(f"no world-frame vector among {list(old)} to rotate")
        new = {(f"{k}_body" if k in self.keys else k): v for k, v in old.items()}
        self.single_observation_space = spaces.Dict(new)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def observations(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Rotate by R^T, R the body-to-world rotation of `quat` (scalar-last, as scipy)."""
        quat = obs["quat"].astype(np.float64)
        norm = np.linalg.norm(quat, axis=-1, keepdims=True)
        rot = Rotation.from_quat(np.where(norm > 0, quat, [0.0, 0.0, 0.0, 1.0]))
        out = {k: v for k, v in obs.items() if k not in self.keys}
        for k in self.keys:
            box = self.single_observation_space[f"{k}_body"]
            out[f"{k}_body"] = np.clip(rot.inv().apply(obs[k].astype(np.float64)), box.low, box.high).astype(np.float32)
        return out


class ObsActionHistory(VectorWrapper):
    """Stack the last `length` flat observations and actions into one vector.

    Needs a flat Box observation (apply `gymnasium.wrappers.vector.FlattenObservation` first). At
    the start of an episode the history is filled with the first observation and zero actions.
    """

    def __init__(self, env: VectorEnv, length: int = 3) -> None:
        super().__init__(env)
        if isinstance(length, bool) or not isinstance(length, int) or length < 1:
            raise ValueError(f"length must be an integer >= 1, got {length!r}")
        obs_space = env.single_observation_space
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError("ObsActionHistory needs a flat Box observation; apply FlattenDictObservation first")
        act = env.single_action_space
        self.length, self.obs_dim, self.act_dim = length, obs_space.shape[0], act.shape[0]
        low = np.concatenate([np.tile(obs_space.low, length), np.tile(act.low, length)]).astype(np.float32)
        high = np.concatenate([np.tile(obs_space.high, length), np.tile(act.high, length)]).astype(np.float32)
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)
        self._obs = np.zeros((env.num_envs, length, self.obs_dim), np.float32)
        self._act = np.zeros((env.num_envs, length, self.act_dim), np.float32)
        self._done = np.zeros(env.num_envs, bool)

    def _restart(self, mask: np.ndarray, obs: np.ndarray) -> None:
        self._obs[mask] = obs[mask, None, :]
        self._act[mask] = 0.0

    def _stacked(self) -> np.ndarray:
        n = self.num_envs
        return np.concatenate([self._obs.reshape(n, -1), self._act.reshape(n, -1)], axis=-1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Reset; the history of the reset envs restarts."""
        obs, info = self.env.reset(seed=seed, options=options)
        mask = np.ones(self.num_envs, bool) if not options or "reset_mask" not in options else options["reset_mask"]
        self._restart(np.asarray(mask), np.asarray(obs))
        self._done[np.asarray(mask)] = False
        return self._stacked(), info

    def step(self, actions: Any) -> tuple[np.ndarray, Any, Any, Any, dict]:  # noqa: ANN401
        """Step and push the observation and the (clipped) action."""
        act = np.clip(np.asarray(actions, np.float32), self.single_action_space.low, self.single_action_space.high)
        obs, reward, term, trunc, info = self.env.step(actions)
        obs = np.asarray(obs)
        done = np.asarray(term | trunc)
        if "final_obs" in info:
            final = self._obs.copy(), self._act.copy()
        self._obs = np.roll(self._obs, -1, axis=1)
        self._act = np.roll(self._act, -1, axis=1)
        self._obs[:, -1], self._act[:, -1] = obs, act
        if "final_obs" in info:
            f_obs, f_act = np.roll(final[0], -1, axis=1), np.roll(final[1], -1, axis=1)
            f_obs[:, -1], f_act[:, -1] = stacked_final_obs(info, self.env.single_observation_space), act
            stacked = np.concatenate([f_obs.reshape(self.num_envs, -1), f_act.reshape(self.num_envs, -1)], -1)
            info = info | {"final_obs": per_env(stacked, info["_final_obs"])}
        self._restart(_episode_starts(self.env.metadata["autoreset_mode"], self._done, done), obs)
        self._done = done
        return self._stacked(), reward, term, trunc, info


class RewardTermWeights(VectorWrapper):
    """Recompute the reward from the unweighted terms `info["reward_<term>"]` with new weights for some terms.

    Args:
        env: a batched task env (its info carries the unweighted terms).
        weights: {term: weight}; terms not named keep the env's weight.

    """

    def __init__(self, env: VectorEnv, weights: dict[str, float]) -> None:
        super().__init__(env)
        base = dict(env.unwrapped.cfg.weights)
        unknown = sorted(set(weights) - set(base))
        if unknown:
            raise ValueError(f"weights: unknown reward terms {unknown}; expected some of {sorted(base)}")
        self.weights = base | {k: float(v) for k, v in weights.items()}

    def step(self, actions: Any) -> tuple[Any, np.ndarray, Any, Any, dict]:  # noqa: ANN401
        """Step and re-weight; terms of reset envs are zero, as their reward is."""
        obs, reward, term, trunc, info = self.env.step(actions)
        terms = reward_terms_of(info)
        reward = sum(self.weights[k] * np.asarray(v) for k, v in terms.items()).astype(np.float32)
        return obs, reward, term, trunc, info


class ActionRatePenalty(VectorWrapper):
    """Subtract `weight * |a_t - a_{t-1}|^2` from the reward; the previous action is zero at episode start."""

    def __init__(self, env: VectorEnv, weight: float) -> None:
        super().__init__(env)
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"weight must be finite and >= 0, got {weight!r}")
        self.weight = float(weight)
        self._prev = np.zeros((env.num_envs, env.single_action_space.shape[0]), np.float32)
        self._done = np.zeros(env.num_envs, bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset; the previous action restarts at zero."""
        out = self.env.reset(seed=seed, options=options)
        self._prev[:] = 0.0
        self._done[:] = False
        return out

    def step(self, actions: Any) -> tuple[Any, np.ndarray, Any, Any, dict]:  # noqa: ANN401
        """Step and penalise the change of action."""
        act = np.clip(np.asarray(actions, np.float32), -1.0, 1.0)
        obs, reward, term, trunc, info = self.env.step(actions)
        mode = self.env.metadata["autoreset_mode"]
        done = np.asarray(term | trunc)
        # NEXT_STEP: a step after an episode end resets instead of stepping; its action is discarded.
        reset_step = self._done if mode == AutoresetMode.NEXT_STEP else np.zeros_like(done)
        penalty = np.where(reset_step, 0.0, self.weight * np.sum((act - self._prev) ** 2, axis=-1))
        new_episode = reset_step | (done if mode == AutoresetMode.SAME_STEP else np.zeros_like(done))
        self._prev = np.where(new_episode[:, None], 0.0, act)
        self._done = done
        return obs, (np.asarray(reward) - penalty).astype(np.float32), term, trunc, info


__all__ = [
    "ActionRatePenalty",
    "BodyFrameObservation",
    "FlattenDictObservation",
    "ObsActionHistory",
    "ObservationNoise",
    "RewardTermWeights",
]
