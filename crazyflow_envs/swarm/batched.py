"""`BatchedSwarmEnv`: many swarm worlds stepped in one jitted call, NumPy in and out, for training."""

from __future__ import annotations

import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs import seeding
from crazyflow_envs.actions import ACTION_SIZE, ActionScale
from crazyflow_envs.driver import Driver, check_actions, env_sim, override_weights
from crazyflow_envs.swarm import core
from crazyflow_envs.swarm.formation import shape_id
from crazyflow_envs.swarm.observe import obs_space
from sim import Control, Dynamics
from sim.params import drone_geometry, drone_table

#: Keys `reset(options=...)` understands.
RESET_OPTIONS = ("formation", "spacing")


def _positive_int(value: Any, name: str) -> int:  # noqa: ANN401
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _positive(value: Any, name: str) -> float:  # noqa: ANN401
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.number))
        or not np.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


def spacing_range(spacing: Any) -> tuple[float, float]:  # noqa: ANN401
    """Validate a spacing [m] or (min, max) range [m] into a validated (min, max) pair."""
    lo, hi = (spacing, spacing) if np.ndim(spacing) == 0 else tuple(spacing) if len(spacing) == 2 else (None, None)
    if lo is None:
        raise ValueError(f"spacing must be a number or a (min, max) pair [m], got {spacing!r}")
    lo, hi = _positive(lo, "spacing"), _positive(hi, "spacing")
    if lo > hi:
        raise ValueError(f"spacing range must have min <= max, got {spacing!r}")
    return lo, hi


class BatchedSwarmEnv:
    """`num_worlds` swarm worlds of `n_drones` drones, with arrays shaped (num_worlds, n_drones, ...).

    The task, observations and rewards are those of `SwarmEnv` (see its env card). Worlds whose
    episode ended (time limit, or every drone dead) are reset within the same `step` when
    `autoreset` is on; their last observations are in `info["final_obs"]`.

    Args:
        num_worlds: parallel swarm worlds.
        n_drones: drones per world.
        n_neighbors: K nearest neighbours per observation.
        freq: env step rate [Hz]; must divide `sim_freq`.
        sim_freq: sim step rate [Hz].
        drone: drone parameter set.
        dynamics: sim dynamics model.
        control: what the action commands (default attitude; see `crazyflow_envs.actions`).
        integrator: sim integrator.
        max_episode_time: time limit [s].
        formation: "grid", "circle", "line" or "random" (one of the three per episode and world).
        spacing: slot spacing [m], or a (min, max) range drawn per episode.
        reward_weights: overrides of `core.DEFAULT_WEIGHTS`.
        global_obs: append the global features (time fraction, shape one-hot, spacing).
        near_miss_dist: centre distance below which the near-miss penalty grows [m].
        neighbor_range: neighbours beyond it are masked out [m].
        success_radius: slot distance counted as in the slot [m].
        success_speed: speed below which a drone holds its slot [m/s].
        hold_time: time the whole formation must be held for success [s].
        max_slot_error: a drone this much farther from its slot than it started is lost and terminated [m].
        start_speed: start velocities are uniform within +- (horizontal, vertical) per axis [m/s];
            without control the drones drift, so doing nothing collides.
        action_scale: mapping of actions in [-1, 1] to commands.
        autoreset: reset finished worlds in the same step.
        device: "cpu" or "gpu".
        devices: None (one device) or the number / list of devices to shard the worlds over.
        step_kernel: the sim's step: "auto" (the fused GPU kernel on one NVIDIA GPU, else XLA),
            "xla" or "pallas" (see `sim.Sim`).
        seed: seed of the first reset when `reset` gets none.

    """

    def __init__(
        self, num_worlds: int = 1, n_drones: int = 8, *, n_neighbors: int = 4, freq: int = 50, sim_freq: int = 500,
        drone: str = "cf2x_L250", dynamics: Dynamics | str = Dynamics.so_rpy, control: Control | str = Control.attitude,
        integrator: str = "euler", max_episode_time: float = 8.0, formation: str = "random",
        spacing: float | tuple[float, float] = (0.4, 0.6), reward_weights: dict[str, float] | None = None,
        global_obs: bool = False, near_miss_dist: float = 0.3, neighbor_range: float = 2.0,
        success_radius: float = 0.1, success_speed: float = 0.25, hold_time: float = 0.5,
        max_slot_error: float = 3.0, start_speed: tuple[float, float] = (0.4, 0.2),
        action_scale: ActionScale | None = None, autoreset: bool = True,
        device: str = "cpu", devices: int | list | None = None, step_kernel: str = "auto",
        seed: int | None = None,
    ) -> None:  # fmt: skip
        self._init_args = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        self.num_worlds = _positive_int(num_worlds, "num_worlds")
        self.n_drones = _positive_int(n_drones, "n_drones")
        n_neighbors = _positive_int(n_neighbors, "n_neighbors")
        self.freq = _positive_int(freq, "freq")
        if _positive_int(sim_freq, "sim_freq") % self.freq:
            raise ValueError(f"freq={freq} must divide sim_freq={sim_freq}")
        max_steps = int(round(_positive(max_episode_time, "max_episode_time") * self.freq))
        geom = drone_geometry(drone)
        radius = float(geom["collision_sphere_radius"])
        if _positive(near_miss_dist, "near_miss_dist") <= 2 * radius:
            raise ValueError(f"near_miss_dist must exceed the contact distance {2 * radius} m, got {near_miss_dist}")
        self.sim = env_sim(
            self.num_worlds, self.n_drones, freq=self.freq, sim_freq=sim_freq, drone=drone, dynamics=dynamics,
            control=control, integrator=integrator, device=device, devices=devices, step_kernel=step_kernel,
        )  # fmt: skip
        weights = override_weights(core.DEFAULT_WEIGHTS, reward_weights)
        self.cfg = core.SwarmConfig(
            n_drones=self.n_drones, n_neighbors=n_neighbors, control=self.sim.control, dynamics=self.sim.dynamics,
            n_substeps=sim_freq // self.freq, max_episode_steps=max_steps, action_scale=action_scale or ActionScale(),
            weights=tuple(weights.items()), sim_step=self.sim.build_step_fn(), sim_reset=self.sim.build_reset_fn(),
            collision_radius=radius, sphere_center=tuple(float(x) for x in geom["collision_sphere_center"]),
            floor_z=float(drone_table()["world"]["floor_height"]), near_miss_dist=float(near_miss_dist),
            neighbor_range=_positive(neighbor_range, "neighbor_range"),
            success_radius=_positive(success_radius, "success_radius"),
            success_speed=_positive(success_speed, "success_speed"),
            hold_steps=max(1, int(round(_positive(hold_time, "hold_time") * self.freq))),
            max_slot_error=_positive(max_slot_error, "max_slot_error"), max_tilt=float(np.deg2rad(100.0)),
            start_height=(0.8, 1.2), start_jitter=0.15, start_speed=(float(start_speed[0]), float(start_speed[1])),
            formation_height=(1.0, 1.5), formation_center=1.0,
            global_obs=bool(global_obs), autoreset=bool(autoreset),
        )  # fmt: skip
        self._shape_option, self._spacing = shape_id(formation), spacing_range(spacing)
        self.single_observation_space = obs_space(self.cfg)
        self.single_action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self._driver = Driver(self.sim, self.cfg, core.step, core.reset_worlds, core.observe_state)
        self._seed = seeding.check_seed(seed)
        self.render_mode = "rgb_array"  # render() always returns an image

    @property
    def max_episode_steps(self) -> int:
        """Episode length in env steps."""
        return self.cfg.max_episode_steps

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Reset every world; `options` may set "formation" and "spacing" for this and later episodes.

        Unknown option keys are ignored with a warning (PettingZoo's API test passes a dummy key).
        """
        self._driver.check_open()
        # Everything is checked before anything changes: a refused reset leaves the env as it was.
        seed = seeding.check_seed(seed)
        options = dict(options or {})
        shape = shape_id(options["formation"]) if "formation" in options else self._shape_option
        spacing = spacing_range(options["spacing"]) if "spacing" in options else self._spacing
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            warnings.warn(f"reset options {unknown} are ignored; known options: {list(RESET_OPTIONS)}", stacklevel=2)
        self._shape_option, self._spacing = shape, spacing
        if seed is None and not self._driver.started:
            seed = self._seed if self._seed is not None else int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        if seed is not None:
            self.sim.seed(seed)
            self._driver.state = core.init_state(self.cfg, self.sim.data, self._shape_option, self._spacing)
        state = self.state
        state = state.replace(
            shape_option=jnp.asarray(self._shape_option, jnp.int32),
            spacing_range=jnp.asarray(self._spacing, state.spacing_range.dtype),
        )
        obs = self._driver.reset(state, jnp.ones(self.num_worlds, bool))
        return np.asarray(obs), {"alive": np.asarray(self.state.alive)}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:  # noqa: ANN401
        """Step with `actions` (num_worlds, n_drones, 4) in [-1, 1].

        Out-of-range values are clipped; non-finite entries make that drone's action 0 (hover) and
        are flagged in `info["action_nonfinite"]`; actions of dead drones are ignored.
        """
        self._driver.check_open()
        if not self._driver.started:
            raise RuntimeError("call reset() before step()")
        return self._driver.step_numpy(self.check_actions(actions))  # one host copy per dtype

    def check_actions(self, actions: Any) -> jax.Array:  # noqa: ANN401
        """`actions` as a (num_worlds, n_drones, 4) JAX array; ValueError on a wrong shape or dtype."""
        return check_actions(actions, (self.num_worlds, self.n_drones, ACTION_SIZE), self.sim)

    @property
    def state(self) -> core.SwarmState:
        """The current state pytree (for functional use); assign one of this env's to continue from it."""
        return self._driver.state

    @state.setter
    def state(self, value: core.SwarmState) -> None:
        self._driver.assign(value)

    def render(self, world: int = 0, width: int = 640, height: int = 480, mode: str = "rgb_array") -> np.ndarray | None:
        """(height, width, 3) uint8 RGB image of world `world` through the sim's MuJoCo renderer.

        `mode="human"` draws it in the sim's viewer window instead and returns None.
        """
        self._driver.check_open()
        return self.sim.render(mode=mode, width=width, height=height, world=world)

    def close(self) -> None:
        """Release the sim; the env cannot be used afterwards."""
        self._driver.close()

    def __getstate__(self) -> dict[str, Any]:
        """Constructor arguments, state and options (jitted code and devices are rebuilt on unpickling)."""
        return {"init": self._init_args, "options": (self._shape_option, self._spacing), **self._driver.to_host()}

    def __setstate__(self, saved: dict[str, Any]) -> None:
        """Rebuild the env in this process and put the saved state on its device(s)."""
        BatchedSwarmEnv.__init__(self, **saved["init"])
        self._shape_option, self._spacing = saved["options"]
        self._driver.from_host(saved)
