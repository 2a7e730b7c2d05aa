"""DroneFigureEightTrajectory: track a figure-eight."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.tasks.task import POS_LIMIT, Ranges, Task, TaskState, box, common_terms, sample_start_state
from crazyflow_envs.visuals import Points, Polyline, Visual
from sim.state import SimData


def figure_eight(t: jax.Array, period: float) -> jax.Array:
    """Reference position (..., 3) [m] at time `t` [s]: (sin s, 0, 0.5 sin 2s + 1), s = 2 pi t / period."""
    s = 2.0 * jnp.pi * t / period
    return jnp.stack([jnp.sin(s), jnp.zeros_like(s), 0.5 * jnp.sin(2.0 * s) + 1.0], axis=-1)


@dataclasses.dataclass(frozen=True)
class FigureEightTask(Task):
    """Trajectory tracking; see `FigureEightEnv` for the env card.

    Attributes:
        trajectory_time: duration of one lap [s].
        n_samples: number of upcoming reference points in the observation.
        samples_dt: time between those points [s].
        success_error: mean tracking error over the episode that counts as success [m].

    """

    bounds: tuple[float, float] = (2.0, 2.0)
    trajectory_time: float = 10.0
    n_samples: int = 10
    samples_dt: float = 0.1
    success_error: float = 0.15
    weights: tuple[tuple[str, float], ...] = (
        ("tracking", 1.0),
        ("precision", 1.0),
        ("spin", -0.02),
        ("action_rate", -0.05),
        ("crash", -10.0),
    )

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Start near the trajectory's first point (0, 0, 1)."""
        return super().default_ranges() | {
            "pos_min": np.array([-0.1, -0.1, 0.9]),
            "pos_max": np.array([0.1, 0.1, 1.1]),
            "vel_min": np.full(3, -0.2),
            "vel_max": np.full(3, 0.2),
            "max_start_angle": np.array([0.1]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """`local_samples`: the next `n_samples` reference points relative to pos, flattened [m]."""
        return {"local_samples": box(2 * POS_LIMIT, 3 * self.n_samples)}

    def init_state(self, n_worlds: int) -> TaskState:
        """Sum of the tracking error over the episode (W,) [m]."""
        return {"error_sum": jnp.zeros(n_worlds)}

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Random start state near the first reference point."""
        return sample_start_state(key, sim, ranges), {"error_sum": jnp.zeros_like(task_state["error_sum"])}

    def _reference(self, steps: jax.Array) -> jax.Array:
        return figure_eight(steps / self.env_freq, self.trajectory_time)

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Upcoming reference points relative to the drone."""
        t = steps[:, None] / self.env_freq + self.samples_dt * jnp.arange(self.n_samples)
        ref = figure_eight(t, self.trajectory_time)  # (W, n_samples, 3)
        return {"local_samples": (ref - sim.states.pos[:, :1]).reshape(ref.shape[0], -1)}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Accumulate the tracking error."""
        err = jnp.linalg.norm(sim.states.pos[:, 0] - self._reference(steps), axis=-1)
        return {"error_sum": task_state["error_sum"] + err}

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Tracking exp(-2 e), precision exp(-(e / success_error)^2), plus common terms."""
        steps = sim.core.steps[:, 0] * self.env_freq // sim.core.freq
        err = jnp.linalg.norm(sim.states.pos[:, 0] - self._reference(steps), axis=-1)
        return {
            "tracking": jnp.exp(-2.0 * err),
            "precision": jnp.exp(-((err / self.success_error) ** 2)),
        } | common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """At the end of a full-length episode, the mean tracking error is below `success_error`."""
        mean_err = task_state["error_sum"] / jnp.maximum(steps, 1)
        return done & (steps >= self.max_episode_steps) & (mean_err < self.success_error)

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """The reference point at the current env step."""
        return {"reference_now": Points(self._reference(steps)[:, None])}

    def static_visuals(self) -> dict[str, Visual]:
        """One lap of the reference, 201 points."""
        t = np.linspace(0.0, self.trajectory_time, 201)
        return {"reference": Polyline(np.asarray(figure_eight(t, self.trajectory_time)))}


class FigureEightEnv(DroneVecEnv):
    """Track a figure-eight.

    Description:
        One Crazyflie per env follows the reference (sin s, 0, 0.5 sin 2s + 1) m with
        s = 2 pi t / trajectory_time, one lap per episode by default.

    Action space:
        Box(-1, 1, (4,)), as `ReachPosEnv`.

    Observation space:
        Dict: `pos`, `quat`, `vel`, `ang_vel`, and `local_samples` (3 x n_samples: the reference
        at t, t + 0.1 s, ..., minus pos, m).
        With `obs_mode="box"`: Box (13 + 3 n_samples,) float32, slices (also in `env.obs_slices`;
        here for the default n_samples=10): ang_vel 0:3 [rad/s], local_samples 3:33 [m] (x, y, z
        of each sample in turn), pos 33:36 [m], quat 36:40, vel 40:43 [m/s].

    Reward terms:
        Weights in parentheses; override them with `reward_weights`.

        tracking exp(-2 e) (1.0), precision exp(-(e/0.15)^2) (1.0), spin (-0.02),
        action_rate (-0.05), crash (-10); e is the distance to the current reference point [m].

    Termination and truncation:
        Terminated on a crash (floor, |x|, |y| > 2 m, z > 2 m, tilt > 100 deg, non-finite).
        Truncated after `max_episode_time` (default 10 s = one lap).

    Success:
        At truncation of a full episode, the mean tracking error is under 0.15 m; reported in
        `info["is_success"]`.

    Env arguments:
        `trajectory_time` [s], `n_samples`, `samples_dt` [s]; ranges `pos_min`, `pos_max`,
        `vel_min`, `vel_max`, `max_start_angle`.

    """

    def __init__(
        self, num_envs: int = 1, trajectory_time: float = 10.0, n_samples: int = 10, samples_dt: float = 0.1,
        max_episode_time: float | None = None, **kwargs: Any,
    ) -> None:  # fmt: skip
        if not trajectory_time > 0:
            raise ValueError(f"trajectory_time must be > 0 s, got {trajectory_time!r}")
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
        if not samples_dt > 0:
            raise ValueError(f"samples_dt must be > 0 s, got {samples_dt!r}")
        task = FigureEightTask(
            trajectory_time=float(trajectory_time), n_samples=n_samples, samples_dt=float(samples_dt)
        )
        max_episode_time = trajectory_time if max_episode_time is None else max_episode_time
        super().__init__(task, num_envs, max_episode_time=max_episode_time, **kwargs)
