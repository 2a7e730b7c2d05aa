"""DroneReachPos: fly to a random goal and hold it."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs import draws
from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.tasks.task import POS_LIMIT, Ranges, Task, TaskState, box, common_terms, sample_start_state
from crazyflow_envs.visuals import Points, Visual
from sim.state import SimData


@dataclasses.dataclass(frozen=True)
class ReachPosTask(Task):
    """Goal reaching; see `ReachPosEnv` for the env card.

    Attributes:
        success_radius: distance to the goal that counts as reached [m].
        success_speed: speed below which the drone counts as holding [m/s].
        hold_time: how long the drone must hold the goal for success [s].

    """

    success_radius: float = 0.1
    success_speed: float = 0.2
    hold_time: float = 0.5
    weights: tuple[tuple[str, float], ...] = (
        ("distance", 1.0),
        ("precision", 1.0),
        ("speed", -0.05),
        ("spin", -0.02),
        ("action_rate", -0.05),
        ("crash", -10.0),
    )

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Start ranges plus the goal box."""
        return super().default_ranges() | {
            "goal_min": np.array([-1.0, -1.0, 0.5]),
            "goal_max": np.array([1.0, 1.0, 1.5]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """`difference_to_goal` = goal - pos [m]."""
        return {"difference_to_goal": box(2 * POS_LIMIT, 3)}

    def init_state(self, n_worlds: int) -> TaskState:
        """Goal (W, 3) [m] and the number of env steps the goal has been held (W,)."""
        return {"goal": jnp.zeros((n_worlds, 3)), "hold": jnp.zeros(n_worlds, jnp.int32)}

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Random start state and goal."""
        k_start, k_goal = jax.random.split(key)
        goal = draws.uniform(
            k_goal, task_state["goal"].shape, task_state["goal"].dtype, ranges["goal_min"], ranges["goal_max"]
        )
        return sample_start_state(k_start, sim, ranges), {"goal": goal, "hold": jnp.zeros_like(task_state["hold"])}

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Goal offset."""
        return {"difference_to_goal": task_state["goal"] - sim.states.pos[:, 0]}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Count consecutive steps inside the success radius at low speed."""
        dist = jnp.linalg.norm(sim.states.pos[:, 0] - task_state["goal"], axis=-1)
        speed = jnp.linalg.norm(sim.states.vel[:, 0], axis=-1)
        inside = (dist < self.success_radius) & (speed < self.success_speed)
        return task_state | {"hold": jnp.where(inside, task_state["hold"] + 1, 0)}

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Distance exp(-2 d), precision exp(-(d / success_radius)^2), speed |v|, plus common terms."""
        dist = jnp.linalg.norm(sim.states.pos[:, 0] - task_state["goal"], axis=-1)
        return {
            "distance": jnp.exp(-2.0 * dist),
            "precision": jnp.exp(-((dist / self.success_radius) ** 2)),
            "speed": jnp.linalg.norm(sim.states.vel[:, 0], axis=-1),
        } | common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """Held within `success_radius` below `success_speed` for `hold_time` seconds."""
        return task_state["hold"] >= int(round(self.hold_time * self.env_freq))

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """The goal point."""
        return {"goal": Points(task_state["goal"][:, None])}


class ReachPosEnv(DroneVecEnv):
    """Fly to a random goal and hold it.

    Description:
        One Crazyflie per env starts at a random position, velocity and small tilt, and must fly
        to a goal drawn uniformly from a box and stay there.

    Action space:
        Box(-1, 1, (4,)). With the default attitude control: roll and pitch (x `max_tilt`,
        default 30 deg), yaw (x pi) and collective thrust around hover (+-1 reaches the nearer
        motor limit). Zero holds a level hover.

    Observation space:
        Dict: `pos` (3, world, m), `quat` (4, xyzw), `vel` (3, world, m/s), `ang_vel` (3, body,
        rad/s), `difference_to_goal` (3, goal - pos, m).
        With `obs_mode="box"`: Box (16,) float32, slices (also in `env.obs_slices`): ang_vel 0:3
        [rad/s], difference_to_goal 3:6 [m], pos 6:9 [m], quat 9:13, vel 13:16 [m/s].

    Reward terms:
        Weights in parentheses; override them with `reward_weights`.

        distance exp(-2 d) (1.0), precision exp(-(d/0.1)^2) (1.0), speed |v| (-0.05),
        spin |w| (-0.02), action_rate |a - a_prev|^2 (-0.05), crash (-10).

    Termination and truncation:
        Terminated on a crash: floor contact, |x| or |y| > 3 m, z > 4 m, tilt > 100 deg, or a
        non-finite state. Truncated after `max_episode_time` (default 5 s, 250 steps at 50 Hz).

    Success:
        Within 0.1 m of the goal at under 0.2 m/s for 0.5 s; reported in `info["is_success"]`.

    Env arguments:
        Ranges (constructor keywords or `reset(options=...)`): `pos_min`, `pos_max` (start box,
        default [-1,-1,1]..[1,1,2] m), `vel_min`, `vel_max` (default +-0.5 m/s),
        `max_start_angle` (default 0.2 rad), `goal_min`, `goal_max` (default [-1,-1,0.5]..[1,1,1.5] m).
        Everything else as `DroneVecEnv`.

    """

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(ReachPosTask(), num_envs, **kwargs)
