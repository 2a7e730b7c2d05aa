"""`SwarmEnv`: the PettingZoo `ParallelEnv` of one swarm world; dicts per drone only at this edge."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pettingzoo
from gymnasium import spaces

from crazyflow_envs.actions import ACTION_SIZE
from crazyflow_envs.core import reward_info, reward_terms_of
from crazyflow_envs.swarm.batched import BatchedSwarmEnv
from crazyflow_envs.tasks.task import ANG_VEL_LIMIT, POS_LIMIT, VEL_LIMIT

#: Per-drone entries of `state()`, in order: (name, size, limit).
STATE_FIELDS = (("pos", 3, POS_LIMIT), ("quat", 4, 1.0), ("vel", 3, VEL_LIMIT), ("ang_vel", 3, ANG_VEL_LIMIT),
                ("slot", 3, POS_LIMIT), ("alive", 1, 1.0))  # fmt: skip


class SwarmEnv(pettingzoo.ParallelEnv):
    """Crazyflie swarm: every drone flies to its formation slot without colliding.

    Description:
        `n_drones` Crazyflies start on a 1 m grid (0.8-1.2 m high, +-0.15 m jitter), drifting
        (velocity uniform within +-`start_speed`, default 0.4 m/s horizontal, 0.2 m/s vertical). Each
        episode draws a formation (grid, circle or line; spacing from `spacing`; random yaw and
        centre in a 2 m box at 1.0-1.5 m) and gives each drone a slot (greedy nearest assignment).

    Agents:
        "drone_0" ... "drone_{n_drones-1}". A drone that crashes leaves `agents` and never returns
        within the episode; its last step still reports its observation, reward and termination.

    Action space of each agent:
        Box(-1, 1, (4,)): roll, pitch, yaw and collective thrust around hover (attitude control),
        see `crazyflow_envs.actions`. Zero hovers.

    Observation space of each agent:
        Box of `18 + 7 K` (+ 5 with `global_obs`) float32 entries, clipped to their bounds: slot
        error (slot - pos, 3, m), vel (3, m/s), quat (4, xyzw), ang_vel (3, body, rad/s), height
        (1, m), previous action (4); then the K nearest live drones within `neighbor_range`, nearest
        first, each relative position (3), relative velocity (3) and mask (1), zero when absent;
        with `global_obs` the time fraction, the shape one-hot (3) and the spacing (m).

    Reward terms:
        Weights in `crazyflow_envs.swarm.core.DEFAULT_WEIGHTS`; override them with `reward_weights`.

        progress (+5, slot distance decrease [m]), slot_error (-0.1, slot distance [m]), precision
        (+1, exp(-(d/success_radius)^2)), alive (+0.2 per step, so crashing early never pays),
        collision (-20, at the crash), near_miss (-1, summed intrusion of live drones into
        `near_miss_dist`), action_smoothness (-0.05, |a - a_prev|^2).
        Each term is in `infos[agent]["reward_<term>"]`, e.g. `infos[agent]["reward_progress"]`.

    Termination and truncation:
        A drone terminates when its collision sphere touches another live drone's or the floor
        (the test of `Sim.contacts`), when it tilts past 100 deg, ends up `max_slot_error` (3 m)
        farther from its slot than it started, or its state diverges. Live drones truncate after
        `max_episode_time` (default 8 s).

    Success:
        Every drone alive and within `success_radius` of its slot below `success_speed`, for
        `hold_time`; reported in `infos[agent]["is_success"]`, the same for every agent.

    Bad input:
        `step` raises ValueError for a non-dict, for names that are no agent, for live agents
        without an action, and for actions that are not 4 numbers. Actions for agents that already
        left are ignored. Non-finite entries make that agent hover (action 0) and set
        `infos[agent]["action_nonfinite"]`; out-of-range values are clipped. No other agent is affected.

    After the episode:
        Once every agent has left (`agents` is empty), `step` returns five empty dicts without
        advancing the sim, as PettingZoo's own converted envs do (SuperSuit's `black_death_v3`
        steps on); call `reset()` for a new episode.

    Env arguments:
        n_drones (default 8), render_mode (None, "rgb_array" or "human": a viewer window drawn at
        every step and reset), max_cycles (PettingZoo's episode length in steps; instead of
        `max_episode_time`), and every keyword of `BatchedSwarmEnv` except `num_worlds` and
        `autoreset`. `reset(options=...)` takes "formation" and "spacing"; bad values are refused
        before anything changes.

    """

    metadata = {
        "name": "drone_swarm_v0", "render_modes": ["rgb_array", "human"], "render_fps": 50, "is_parallelizable": True,
    }  # fmt: skip

    def __init__(
        self, n_drones: int = 8, render_mode: str | None = None, max_cycles: int | None = None, **kwargs: Any
    ) -> None:  # noqa: ANN401
        for key in ("num_worlds", "autoreset"):
            if key in kwargs:
                raise ValueError(f"{key} cannot be set for SwarmEnv; use BatchedSwarmEnv for batches")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if max_cycles is not None:
            if "max_episode_time" in kwargs:
                raise ValueError("give max_cycles [steps] or max_episode_time [s], not both")
            if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)) or max_cycles < 1:
                raise ValueError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
            kwargs["max_episode_time"] = int(max_cycles) / kwargs.get("freq", 50)
        self.batch = BatchedSwarmEnv(1, n_drones, autoreset=False, **kwargs)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.batch.freq}
        self.possible_agents = [f"drone_{i}" for i in range(self.batch.n_drones)]
        self.agents: list[str] = []
        self._started = False  # reset() was called
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        # One space object per agent, created once: seeding one agent's space must not touch another's.
        self.observation_spaces = {a: _copy_box(self.batch.single_observation_space) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32) for a in self.possible_agents}
        high = np.concatenate([np.full(s, lim, np.float32) for _, s, lim in STATE_FIELDS])
        low = np.concatenate([np.full(s, 0.0 if n == "alive" else -lim, np.float32) for n, s, lim in STATE_FIELDS])
        n = self.batch.n_drones
        self.state_space = spaces.Box(np.tile(low, n), np.tile(high, n), dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        """Return the observation space of `agent` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """Return the action space of `agent` (the same object on every call)."""
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode: every agent back; returns (observations, infos) of all agents."""
        obs, _ = self.batch.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._started = True
        self._render_human()
        return {a: obs[0, i] for a, i in self._index.items()}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Step every live agent; returns observations, rewards, terminations, truncations, infos."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.agents:  # PettingZoo's convention once every agent is done: nothing left to step
            self._action_array(actions)
            return {}, {}, {}, {}, {}
        obs, reward, terminated, truncated, info = self.batch.step(self._action_array(actions))
        live = self.agents
        idx = [self._index[a] for a in live]
        terms = {k: v[0, idx] for k, v in reward_terms_of(info).items()}
        success = bool(info["is_success"][0])
        infos = {
            a: {
                "is_success": success,
                "action_nonfinite": bool(info["action_nonfinite"][0, i]),
                "collision_drone": bool(info["collision_drone"][0, i]),
                "collision_floor": bool(info["collision_floor"][0, i]),
            }
            | reward_info({k: float(v[j]) for k, v in terms.items()})
            for j, (a, i) in enumerate(zip(live, idx, strict=False))
        }
        out = (
            {a: obs[0, i] for a, i in zip(live, idx, strict=False)},
            {a: float(reward[0, i]) for a, i in zip(live, idx, strict=False)},
            {a: bool(terminated[0, i]) for a, i in zip(live, idx, strict=False)},
            {a: bool(truncated[0, i]) for a, i in zip(live, idx, strict=False)},
            infos,
        )
        self.agents = [a for a in live if not (out[2][a] or out[3][a])]
        self._render_human()
        return out

    def _action_array(self, actions: Any) -> np.ndarray:  # noqa: ANN401
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; agents are {self.possible_agents[0]}..")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agents {missing}")
        arr = np.zeros((1, self.batch.n_drones, ACTION_SIZE), np.float32)
        for a in self.agents:  # actions of agents that already left are ignored
            act = np.asarray(actions[a])
            if act.dtype == object or not (
                np.issubdtype(act.dtype, np.floating) or np.issubdtype(act.dtype, np.integer)
            ):
                raise ValueError(f"action of {a} must be numeric, got dtype {act.dtype}")
            if act.shape != (ACTION_SIZE,):
                raise ValueError(f"action of {a} must have shape ({ACTION_SIZE},), got {act.shape}")
            arr[0, self._index[a]] = act
        return arr

    def state(self) -> np.ndarray:
        """Global state (n_drones * 17,) float32 for centralized critics.

        Per drone: pos, quat, vel, ang_vel, slot (world frame, m, m/s, rad/s) and alive, clipped to `state_space`.
        """
        s = self.batch.state
        st = s.sim.states
        parts = [st.pos, st.quat, st.vel, st.ang_vel, s.slots, s.alive[..., None].astype(st.pos.dtype)]
        flat = np.concatenate([np.asarray(p[0]) for p in parts], axis=-1).reshape(-1).astype(np.float32)
        return np.clip(flat, self.state_space.low, self.state_space.high)

    def render(self) -> np.ndarray | None:
        """(480, 640, 3) uint8 RGB image of the swarm (render_mode="rgb_array"); the viewer in "human" mode."""
        if self.render_mode is None:
            return None
        return self.batch.render(mode=self.render_mode)

    def _render_human(self) -> None:
        # PettingZoo's (and Gymnasium's) convention: a "human" env draws itself at every step and reset.
        if self.render_mode == "human":
            self.render()

    def close(self) -> None:
        """Release the sim."""
        self.batch.close()


def _copy_box(box: spaces.Box) -> spaces.Box:
    return spaces.Box(box.low.copy(), box.high.copy(), dtype=box.dtype)


def parallel_env(**kwargs: Any) -> SwarmEnv:  # noqa: ANN401
    """PettingZoo's factory convention: `crazyflow_envs.swarm.parallel_env(n_drones=8, ...)`."""
    return SwarmEnv(**kwargs)
