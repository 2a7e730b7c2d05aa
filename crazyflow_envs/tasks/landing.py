"""DroneLanding: touch down gently on a pad."""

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
from crazyflow_envs.visuals import Disk, Points, Visual
from sim.state import SimData


@dataclasses.dataclass(frozen=True)
class LandingTask(Task):
    """Landing on a pad; see `LandingEnv` for the env card.

    Attributes:
        pad_radius: horizontal distance to the pad centre that counts as on the pad [m].
        max_touchdown_speed: downward speed at touchdown that counts as gentle [m/s].

    """

    crash_on_floor: bool = False
    floor_crash_speed: float = 1.0
    pad_radius: float = 0.1
    max_touchdown_speed: float = 0.5
    weights: tuple[tuple[str, float], ...] = (
        ("distance", 1.0),
        ("speed", -0.1),
        ("landed", 1.5),
        ("spin", -0.02),
        ("action_rate", -0.05),
        ("crash", -10.0),
    )

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Start ranges plus the pad's horizontal box (the pad lies on the floor, z = 0)."""
        return super().default_ranges() | {
            "pad_min": np.array([-0.5, -0.5]),
            "pad_max": np.array([0.5, 0.5]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """`difference_to_goal` = pad centre - pos [m]."""
        return {"difference_to_goal": box(2 * POS_LIMIT, 3)}

    def init_state(self, n_worlds: int) -> TaskState:
        """Pad centre (W, 3) [m], touchdown flags (W,), vertical speed at the last step (W,) [m/s]."""
        flag = jnp.zeros(n_worlds, bool)
        return {"pad": jnp.zeros((n_worlds, 3)), "touchdown": flag, "landed": flag, "remaining": jnp.zeros(n_worlds),
                "last_vz": jnp.zeros(n_worlds)}  # fmt: skip

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Random start state and pad position."""
        k_start, k_pad = jax.random.split(key)
        pad = task_state["pad"]
        xy = draws.uniform(k_pad, (pad.shape[0], 2), pad.dtype, ranges["pad_min"], ranges["pad_max"])
        sim = sample_start_state(k_start, sim, ranges)
        new = self.init_state(pad.shape[0]) | {"pad": pad.at[:, :2].set(xy).at[:, 2].set(0.0)}
        return sim, new | {"last_vz": sim.states.vel[:, 0, 2]}

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Offset to the pad."""
        return {"difference_to_goal": task_state["pad"] - sim.states.pos[:, 0]}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Flag the touchdown (the floor clamp stops the drone at z <= 0) and whether it was a landing.

        The clamp also zeroes the velocity, so the touchdown speed is the one of the last step before.
        """
        touchdown = sim.states.pos[:, 0, 2] <= 0.0
        on_pad = jnp.linalg.norm(sim.states.pos[:, 0, :2] - task_state["pad"][:, :2], axis=-1) < self.pad_radius
        landed = touchdown & on_pad & (task_state["last_vz"] > -self.max_touchdown_speed)
        remaining = jnp.maximum(self.max_episode_steps - steps + 1, 1).astype(task_state["remaining"].dtype)
        return task_state | {"touchdown": touchdown, "landed": landed, "remaining": remaining,
                             "last_vz": sim.states.vel[:, 0, 2]}  # fmt: skip

    def finished(self, sim: SimData, task_state: TaskState) -> jax.Array:
        """The episode ends at touchdown."""
        return task_state["touchdown"]

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Distance exp(-2 d), speed |v|, landed, plus common terms.

        `landed` is the number of steps left in the episode when the drone lands on the pad: the
        landed state is absorbing, so it is worth the per-step reward it would keep earning.
        """
        dist = jnp.linalg.norm(sim.states.pos[:, 0] - task_state["pad"], axis=-1)
        return {
            "distance": jnp.exp(-2.0 * dist),
            "speed": jnp.linalg.norm(sim.states.vel[:, 0], axis=-1),
            "landed": task_state["landed"] * task_state["remaining"],
        } | common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """Touched down within `pad_radius` of the pad below `max_touchdown_speed`."""
        return task_state["landed"]

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """The pad centre as the goal point, and the pad as a disk of `pad_radius`."""
        pad = task_state["pad"]
        return {"goal": Points(pad[:, None]), "pad": Disk(pad, radius=self.pad_radius)}


class LandingEnv(DroneVecEnv):
    """Touch down gently on a pad.

    Description:
        One Crazyflie per env starts in the air and must land on a pad on the floor, drawn
        uniformly per episode. The episode ends at touchdown.

    Action space:
        Box(-1, 1, (4,)), as `ReachPosEnv`.

    Observation space:
        Dict: `pos`, `quat`, `vel`, `ang_vel`, and `difference_to_goal` (3, pad - pos, m).
        With `obs_mode="box"`: Box (16,) float32, slices (also in `env.obs_slices`): ang_vel 0:3
        [rad/s], difference_to_goal 3:6 [m], pos 6:9 [m], quat 9:13, vel 13:16 [m/s].

    Reward terms:
        Weights in parentheses; override them with `reward_weights`.

        distance exp(-2 d) (1.0), speed |v| (-0.1), landed (1.5 per remaining step, paid once at a
        successful touchdown), spin (-0.02), action_rate (-0.05), crash (-10).

    Termination and truncation:
        Terminated at touchdown (z reaches the floor) and on a crash: touchdown faster than 1 m/s,
        out of bounds, tilt > 100 deg, non-finite state. Truncated after `max_episode_time`.

    Success:
        Touchdown within 0.1 m (horizontal) of the pad with a downward speed under 0.5 m/s at the
        last env step before contact; reported in `info["is_success"]`.

    Env arguments:
        Ranges: `pos_min`, `pos_max`, `vel_min`, `vel_max`, `max_start_angle` (as `ReachPosEnv`),
        `pad_min`, `pad_max` (horizontal pad box, default [-0.5,-0.5]..[0.5,0.5] m).

    """

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(LandingTask(), num_envs, **kwargs)
