"""DroneReachVel: track a commanded velocity."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs import draws
from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.tasks.task import VEL_LIMIT, Ranges, Task, TaskState, box, common_terms, sample_start_state
from crazyflow_envs.visuals import Arrows, Visual
from sim.state import SimData


@dataclasses.dataclass(frozen=True)
class ReachVelTask(Task):
    """Velocity tracking; see `ReachVelEnv` for the env card.

    Attributes:
        success_error: velocity error that counts as tracking [m/s].
        hold_time: how long the error must stay below `success_error` for success [s].

    """

    bounds: tuple[float, float] = (8.0, 6.0)
    success_error: float = 0.2
    hold_time: float = 0.5
    weights: tuple[tuple[str, float], ...] = (
        ("velocity", 1.0),
        ("precision", 1.0),
        ("spin", -0.02),
        ("action_rate", -0.05),
        ("crash", -10.0),
    )

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Start ranges (higher up, so descending targets stay clear of the floor) and target velocities."""
        return super().default_ranges() | {
            "pos_min": np.array([-1.0, -1.0, 1.5]),
            "pos_max": np.array([1.0, 1.0, 2.5]),
            "target_vel_min": np.array([-1.0, -1.0, -0.3]),
            "target_vel_max": np.array([1.0, 1.0, 0.3]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """`difference_to_target_vel` = target velocity - vel [m/s]."""
        return {"difference_to_target_vel": box(2 * VEL_LIMIT, 3)}

    def init_state(self, n_worlds: int) -> TaskState:
        """Target velocity (W, 3) [m/s] and consecutive tracking steps (W,)."""
        return {"target_vel": jnp.zeros((n_worlds, 3)), "hold": jnp.zeros(n_worlds, jnp.int32)}

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Random start state and target velocity."""
        k_start, k_goal = jax.random.split(key)
        tv = task_state["target_vel"]
        target = draws.uniform(k_goal, tv.shape, tv.dtype, ranges["target_vel_min"], ranges["target_vel_max"])
        return sample_start_state(k_start, sim, ranges), {
            "target_vel": target,
            "hold": jnp.zeros_like(task_state["hold"]),
        }

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Velocity error."""
        return {"difference_to_target_vel": task_state["target_vel"] - sim.states.vel[:, 0]}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Count consecutive steps with the velocity error below `success_error`."""
        err = jnp.linalg.norm(sim.states.vel[:, 0] - task_state["target_vel"], axis=-1)
        return task_state | {"hold": jnp.where(err < self.success_error, task_state["hold"] + 1, 0)}

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Velocity exp(-e), precision exp(-(e / success_error)^2), plus common terms."""
        err = jnp.linalg.norm(sim.states.vel[:, 0] - task_state["target_vel"], axis=-1)
        return {
            "velocity": jnp.exp(-err),
            "precision": jnp.exp(-((err / self.success_error) ** 2)),
        } | common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """Velocity error below `success_error` for `hold_time` seconds."""
        return task_state["hold"] >= int(round(self.hold_time * self.env_freq))

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """The target velocity as an arrow from the drone [m/s]."""
        return {"target_vel": Arrows(task_state["target_vel"][:, None])}


class ReachVelEnv(DroneVecEnv):
    """Track a commanded velocity.

    Description:
        One Crazyflie per env starts at a random position and velocity and must reach and keep a
        target velocity drawn uniformly per episode.

    Action space:
        Box(-1, 1, (4,)), as `ReachPosEnv` (attitude control around hover by default).

    Observation space:
        Dict: `pos`, `quat`, `vel`, `ang_vel` as `ReachPosEnv`, and `difference_to_target_vel`
        (3, target - vel, m/s).
        With `obs_mode="box"`: Box (16,) float32, slices (also in `env.obs_slices`): ang_vel 0:3
        [rad/s], difference_to_target_vel 3:6 [m/s], pos 6:9 [m], quat 9:13, vel 13:16 [m/s].

    Reward terms:
        Weights in parentheses; override them with `reward_weights`.

        velocity exp(-e) (1.0), precision exp(-(e/0.2)^2) (1.0), spin (-0.02),
        action_rate (-0.05), crash (-10); e is the velocity error [m/s].

    Termination and truncation:
        Terminated on a crash (floor, |x| or |y| > 8 m, z > 6 m, tilt > 100 deg, non-finite).
        Truncated after `max_episode_time` (default 5 s).

    Success:
        Velocity error under 0.2 m/s for 0.5 s; reported in `info["is_success"]`.

    Env arguments:
        Ranges: `pos_min`, `pos_max` (default [-1,-1,1.5]..[1,1,2.5] m), `vel_min`, `vel_max`,
        `max_start_angle`, `target_vel_min`, `target_vel_max` (default [-1,-1,-0.3]..[1,1,0.3] m/s).

    """

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(ReachVelTask(), num_envs, **kwargs)
