"""Add a task: fly through a gate, in one file, registered in one line.

A task is a frozen dataclass of settings with a handful of pure functions over the sim data and
its own state pytree (`crazyflow_envs.tasks.task.Task`); `DroneVecEnv` does the rest (batching,
autoreset, action mapping, reward weighting, the info convention). This one draws a square gate
per episode in front of the drone; the episode succeeds when the drone crosses the gate's plane
inside the opening, and fails when it crosses outside it. `visuals` tells the recorder to draw
the gate's frame, so recordings show it with no edit to the recorder.

    python examples/tasks/gate.py                                       # check_env and a hover rollout
    python train.py env=gate                                            # train (configs/env/gate.yaml)
    python -m crazyflow_envs.record examples.tasks.gate:DroneGate-v0 --out gate.rrd
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.registration import register
from crazyflow_envs.tasks.task import POS_LIMIT, Ranges, Task, TaskState, box, common_terms, crashed, sample_start_state
from crazyflow_envs.visuals import Points, Polyline, Visual
from sim.state import SimData


@dataclasses.dataclass(frozen=True)
class GateTask(Task):
    """Fly through a square gate whose opening faces +x; see `GateEnv` for the env card.

    Attributes:
        gate_half_size: half the side of the square opening [m].

    """

    gate_half_size: float = 0.25
    weights: tuple[tuple[str, float], ...] = (
        ("distance", 1.0),
        ("passed", 10.0),
        ("spin", -0.02),
        ("action_rate", -0.05),
        ("crash", -10.0),
    )

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Start 1-1.5 m behind the gate line; the gate centre's box."""
        return super().default_ranges() | {
            "pos_min": np.array([-1.5, -0.3, 0.8]),
            "pos_max": np.array([-1.0, 0.3, 1.2]),
            "gate_min": np.array([0.0, -0.3, 0.8]),
            "gate_max": np.array([0.5, 0.3, 1.2]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """`difference_to_gate` = gate centre - pos [m]."""
        return {"difference_to_gate": box(2 * POS_LIMIT, 3)}

    def init_state(self, n_worlds: int) -> TaskState:
        """Gate centre (W, 3) [m], x at the last step (W,) [m], and this step's passed / missed flags (W,)."""
        flag = jnp.zeros(n_worlds, bool)
        return {"gate": jnp.zeros((n_worlds, 3)), "prev_x": jnp.zeros(n_worlds), "passed": flag, "missed": flag}

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Random start state and gate."""
        k_start, k_gate = jax.random.split(key)
        gate = task_state["gate"]
        gate = jax.random.uniform(k_gate, gate.shape, gate.dtype, ranges["gate_min"], ranges["gate_max"])
        sim = sample_start_state(k_start, sim, ranges)
        return sim, self.init_state(gate.shape[0]) | {"gate": gate, "prev_x": sim.states.pos[:, 0, 0]}

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Offset to the gate centre."""
        return {"difference_to_gate": task_state["gate"] - sim.states.pos[:, 0]}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Flag a crossing of the gate's plane (x = gate x, forwards) inside or outside the opening."""
        pos, gate = sim.states.pos[:, 0], task_state["gate"]
        crossed = (task_state["prev_x"] < gate[:, 0]) & (pos[:, 0] >= gate[:, 0])
        inside = jnp.all(jnp.abs(pos[:, 1:] - gate[:, 1:]) < self.gate_half_size, axis=-1)
        return task_state | {"prev_x": pos[:, 0], "passed": crossed & inside, "missed": crossed & ~inside}

    def crashed(self, prev: SimData, sim: SimData, task_state: TaskState) -> jax.Array:
        """The common crash conditions, or flying into the gate's frame (crossing outside the opening)."""
        return crashed(self, prev, sim) | task_state["missed"]

    def finished(self, sim: SimData, task_state: TaskState) -> jax.Array:
        """The episode ends once the drone is through."""
        return task_state["passed"]

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Distance exp(-2 d) to the gate centre, passed (1 at the step through), plus common terms."""
        dist = jnp.linalg.norm(sim.states.pos[:, 0] - task_state["gate"], axis=-1)
        return {
            "distance": jnp.exp(-2.0 * dist),
            "passed": task_state["passed"].astype(dist.dtype),
        } | common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """Through the opening."""
        return task_state["passed"]

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """The gate's frame (a closed square in the y-z plane) and its centre."""
        h = self.gate_half_size
        corners = jnp.array([[0.0, -h, -h], [0.0, h, -h], [0.0, h, h], [0.0, -h, h], [0.0, -h, -h]])
        gate = task_state["gate"]
        return {"gate": Polyline(gate[:, None] + corners, color=(230, 120, 20)), "goal": Points(gate[:, None])}


class GateEnv(DroneVecEnv):
    """Fly through a gate.

    Description:
        One Crazyflie per env starts 1-1.5 m behind a square gate (opening 0.5 m, facing +x) drawn
        per episode and must fly through it.

    Action space:
        Box(-1, 1, (4,)), as `ReachPosEnv` (attitude control around hover by default).

    Observation space:
        Dict: `pos`, `quat`, `vel`, `ang_vel` as `ReachPosEnv`, and `difference_to_gate` (3, gate
        centre - pos, m).

    Reward terms:
        Weights in parentheses; override them with `reward_weights`.

        distance exp(-2 d) to the gate centre (1.0), passed (10, once, at the step through),
        spin (-0.02), action_rate (-0.05), crash (-10).

    Termination and truncation:
        Terminated when through the gate, on crossing the gate's plane outside the opening, and on
        the common crashes (floor, |x| or |y| > 3 m, z > 4 m, tilt > 100 deg, non-finite).
        Truncated after `max_episode_time` (default 5 s).

    Success:
        Crossed the gate's plane inside the opening; reported in `info["is_success"]`.

    Env arguments:
        `gate_half_size` [m]; ranges `pos_min`, `pos_max`, `vel_min`, `vel_max`,
        `max_start_angle`, `gate_min`, `gate_max` (the gate centre's box [m]).

    """

    def __init__(self, num_envs: int = 1, gate_half_size: float = 0.25, **kwargs: Any) -> None:
        if not (isinstance(gate_half_size, (int, float)) and 0 < gate_half_size < 1):
            raise ValueError(f"gate_half_size must be a number of metres in (0, 1), got {gate_half_size!r}")
        super().__init__(GateTask(gate_half_size=float(gate_half_size)), num_envs, **kwargs)


register("DroneGate-v0", GateEnv)


def main(steps: int = 100, num_envs: int = 4) -> dict[str, Any]:
    """Check the single env with Gymnasium's checker, then roll out the batched env on zero actions."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports defects as warnings
        check_env(gymnasium.make("DroneGate-v0").unwrapped, skip_render_check=True)
    env = gymnasium.make_vec("DroneGate-v0", num_envs=num_envs)
    obs, _ = env.reset(seed=0)
    ended = np.zeros(num_envs, int)
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(np.zeros((num_envs, 4), np.float32))
        ended += terminated | truncated
    env.close()
    print(f"check_env passed; {ended.sum()} episodes ended in {steps} steps of {num_envs} hovering drones")
    return {"obs_keys": sorted(obs), "episodes_ended": int(ended.sum())}


if __name__ == "__main__":
    main()
