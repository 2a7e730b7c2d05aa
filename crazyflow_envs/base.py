"""`DroneVecEnv`: one batched Gymnasium `VectorEnv` over the simulator, shared by every task."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from crazyflow_envs import core, seeding, vector_info
from crazyflow_envs.actions import ACTION_SIZE, ActionScale
from crazyflow_envs.driver import Driver, check_actions, env_sim, override_weights
from crazyflow_envs.tasks.task import Task, base_obs_space
from sim import Control, Dynamics
from sim import randomize as sim_randomize
from sim.models import dynamics_model
from sim.state import on_device

_RANDOMIZERS = {
    "mass": sim_randomize.randomize_mass,
    "inertia": sim_randomize.randomize_inertia,
    "motor_coef": sim_randomize.randomize_motor_coef,
}
_AUTORESET = {m.value: m for m in AutoresetMode}
OBS_MODES = ("dict", "box")


class DroneVecEnv(gymnasium.vector.VectorEnv):
    """Batched single-drone env: `num_envs` worlds stepped together in one jitted call.

    Subclasses pick the task; every argument below is shared by all tasks.

    Args:
        task: the task's static settings (a `Task`).
        num_envs: number of parallel envs (sim worlds).
        freq: env step (control) rate [Hz]; must divide `sim_freq`.
        sim_freq: sim step rate [Hz].
        drone: drone parameter set, e.g. "cf2x_L250".
        dynamics: dynamics model of the sim.
        control: what the action commands: "attitude" (default), "state", "body_rate", "force_torque"
            or "rotor_vel".
        controller: None (the Mellinger cascade) or the name of a control law registered with
            `sim.controllers.register_controller` for the `control` level (see `sim.Sim`).
        integrator: sim integrator.
        max_episode_time: episode length before truncation [s].
        autoreset_mode: "NextStep" (default), "SameStep" or "Disabled" (or `AutoresetMode`).
        action_scale: `ActionScale` mapping actions in [-1, 1] to commands.
        reward_weights: overrides of the task's reward-term weights {term: weight}.
        randomize_params: per-episode physical-parameter randomisation, e.g. {"mass": (0.9, 1.1)}
            (keys: mass, inertia, motor_coef; values: scale ranges).
        jax_outputs: return JAX arrays instead of NumPy (for JAX-native training).
        device: "cpu" or "gpu".
        devices: None (one device) or the number / list of devices to shard the envs over.
        step_kernel: the sim's step: "auto" (the fused GPU kernel on one NVIDIA GPU, else XLA),
            "xla" or "pallas" (see `sim.Sim`).
        render_mode: None, "rgb_array" or "human" (a viewer window of world 0, drawn at every
            step and reset).
        obs_mode: "dict" (default: a Dict of named entries) or "box": the same entries
            concatenated into one float32 Box in the Dict's (sorted) key order, for Box-only code;
            `obs_slices` maps each name to its slice (layout in the task's env card).
        **ranges: overrides of the task's reset ranges (see the task's env card); any other
            keyword is a TypeError, as Python raises for an unexpected keyword argument.

    Info:
        Each unweighted reward term is the flat key `reward_<term>`, as in Gymnasium's MuJoCo
        envs. Gymnasium's vector convention: every key `k` at every level (`final_info` and its
        entries too) has a bool mask `_k` (num_envs,) of the envs that report it; its values
        elsewhere are meaningless. NEXT_STEP envs reset instead of stepped report nothing;
        SAME_STEP envs that ended report under `final_info`, their last observation is
        `final_obs[i]` (an object array, None elsewhere), as `SyncVectorEnv` does.

    Pickling:
        A pickled env (pickle, cloudpickle) is rebuilt from its constructor arguments in the new
        process and carries its state and random streams, so the copy steps as the original would.

    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array", "human"], "render_fps": 50}

    def __init__(
        self,
        task: Task,
        num_envs: int = 1,
        *,
        freq: int = 50,
        sim_freq: int = 500,
        drone: str = "cf2x_L250",
        dynamics: Dynamics | str = Dynamics.so_rpy,
        control: Control | str = Control.attitude,
        controller: str | None = None,
        integrator: str = "euler",
        max_episode_time: float = 5.0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        action_scale: ActionScale | None = None,
        reward_weights: dict[str, float] | None = None,
        randomize_params: dict[str, tuple[float, float]] | None = None,
        jax_outputs: bool = False,
        device: str = "cpu",
        devices: int | list | None = None,
        step_kernel: str = "auto",
        render_mode: str | None = None,
        obs_mode: str = "dict",
        **ranges: Any,
    ) -> None:
        self._init_args = {k: v for k, v in locals().items() if k not in ("self", "ranges", "__class__")} | ranges
        unexpected = sorted(set(ranges) - set(task.default_ranges()))
        if unexpected:
            raise TypeError(f"{type(self).__name__}.__init__() got an unexpected keyword argument {unexpected[0]!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if isinstance(freq, bool) or not isinstance(freq, (int, np.integer)) or freq <= 0 or sim_freq % freq:
            raise ValueError(f"freq must be a positive integer dividing sim_freq={sim_freq}, got {freq!r}")
        if not (isinstance(max_episode_time, (int, float)) and np.isfinite(max_episode_time) and max_episode_time > 0):
            raise ValueError(f"max_episode_time must be a positive number of seconds, got {max_episode_time!r}")
        mode = autoreset_mode.value if isinstance(autoreset_mode, AutoresetMode) else autoreset_mode
        if mode not in _AUTORESET:
            raise ValueError(f"autoreset_mode must be one of {list(_AUTORESET)}, got {autoreset_mode!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {list(OBS_MODES)}, got {obs_mode!r}")
        self.num_envs = int(num_envs)
        self.freq = int(freq)
        self.n_substeps = int(sim_freq) // self.freq
        self.render_mode = render_mode
        self.jax_outputs = bool(jax_outputs)
        self.autoreset_mode = _AUTORESET[mode]
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode, "render_fps": self.freq}

        max_steps = int(round(max_episode_time * self.freq))
        task = dataclasses.replace(task, env_freq=self.freq, max_episode_steps=max_steps)
        self.sim = env_sim(
            self.num_envs, 1, freq=self.freq, sim_freq=sim_freq, drone=drone, dynamics=dynamics, control=control,
            integrator=integrator, device=device, devices=devices, step_kernel=step_kernel, controller=controller,
        )  # fmt: skip
        self._add_randomizers(randomize_params or {})
        self.cfg = core.EnvConfig(
            task=task,
            control=self.sim.control,
            dynamics=self.sim.dynamics,
            n_substeps=self.n_substeps,
            max_episode_steps=max_steps,
            autoreset_mode=mode,
            action_scale=action_scale or ActionScale(),
            weights=tuple(override_weights(task.weights, reward_weights).items()),
            sim_step=self.sim.build_step_fn(),
            sim_reset=self.sim.build_reset_fn(),
            compact_reset=len(self.sim.devices) == 1,
            obs_mode=obs_mode,
        )
        self._ranges = self._validated_ranges(task.default_ranges(), ranges, "constructor argument")
        dict_space = spaces.Dict(base_obs_space() | task.extra_obs_space())
        #: name -> slice of each entry in the flat (obs_mode="box") observation, in the Dict's key order.
        self.obs_slices = core.obs_slices(dict_space)
        self.single_observation_space = dict_space if obs_mode == "dict" else spaces.flatten_space(dict_space)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._driver = Driver(self.sim, self.cfg, core.masked_step, core.reset_worlds, core.observe)

    # Configuration helpers -------------------------------------------------------------------

    def _add_randomizers(self, randomize_params: dict[str, tuple[float, float]]) -> None:
        for name, bounds in randomize_params.items():
            if name not in _RANDOMIZERS:
                raise ValueError(f"randomize_params: unknown key {name!r}; expected one of {sorted(_RANDOMIZERS)}")
            if name == "motor_coef" and dynamics_model(self.sim.dynamics).params != Dynamics.first_principles:
                raise ValueError("randomize_params['motor_coef'] needs dynamics='first_principles'")
            low, high = bounds
            self.sim.reset_pipeline[f"randomize_{name}"] = _RANDOMIZERS[name](low, high)

    def _validated_ranges(self, current: dict, overrides: dict, what: str) -> dict[str, jax.Array]:
        out = {k: np.asarray(v, np.float64) for k, v in current.items()}
        for k, v in overrides.items():
            if k not in out:
                raise ValueError(f"unknown {what} {k!r}; expected one of {sorted(out)}")
            arr = np.asarray(v, np.float64)
            try:
                arr = np.broadcast_to(arr, out[k].shape).copy()
            except ValueError:
                raise ValueError(f"{what} {k!r} must have shape {out[k].shape}, got {arr.shape}") from None
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{what} {k!r} must be finite, got {arr}")
            out[k] = arr
        for k in out:
            if k.endswith("_min") and k[:-4] + "_max" in out and np.any(out[k] > out[k[:-4] + "_max"]):
                raise ValueError(f"{what}: {k}={out[k]} exceeds {k[:-4]}_max={out[k[:-4] + '_max']}")
        dtype = self.sim.data.states.pos.dtype
        return {k: on_device(np.asarray(v, dtype)) for k, v in out.items()}

    # Gymnasium API ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset all envs (or those in `options["reset_mask"]`); other option keys set reset ranges."""
        self._driver.check_open()
        # Everything is checked before anything changes: a refused reset leaves the env as it was.
        seed = seeding.check_seed(seed)
        options = dict(options or {})
        mask = self._reset_mask(options.pop("reset_mask", None))
        if options:
            current = {k: np.asarray(v) for k, v in self._ranges.items()}
            self._ranges = self._validated_ranges(current, options, "reset option")
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        if not self._driver.started or seed is not None:
            self.sim.seed(seed if seed is not None else int(self.np_random.integers(2**31)))
            self._driver.state = core.init_state(self.cfg, self.sim.data, self._ranges)
            mask = None
        obs = self._driver.reset(self.state.replace(ranges=self._ranges), mask)
        self._render_human()
        return self._out(obs), {}

    def _reset_mask(self, mask: Any) -> jax.Array | None:  # noqa: ANN401
        """The checked `reset_mask` option; None (no option) resets every env (`core.reset_worlds`)."""
        if mask is None:
            return None
        arr = np.asarray(mask)
        if arr.shape != (self.num_envs,) or arr.dtype != bool:
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {arr.dtype} {arr.shape}"
            )
        return jnp.asarray(arr)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:  # noqa: ANN401
        """Step every env with `actions` (num_envs, 4) in [-1, 1].

        Out-of-range values are clipped; an action with a non-finite entry becomes 0 (hover), flagged in
        `info["action_nonfinite"]`; it never reaches another env.
        """
        self._driver.check_open()
        if not self._driver.started:
            raise RuntimeError("call reset() before step()")
        actions = check_actions(actions, (self.num_envs, ACTION_SIZE), self.sim)
        out = self._driver.step_jax(actions) if self.jax_outputs else self._driver.step_numpy(actions)
        *out, info, present = out
        self._render_human()
        return (*out, vector_info.gym_info(info, present))

    def _out(self, tree: Any) -> Any:  # noqa: ANN401
        return tree if self.jax_outputs else jax.device_get(tree)

    def render(self) -> np.ndarray | None:
        """RGB image of world 0 (render_mode="rgb_array"); draws the viewer window in "human" mode."""
        self._driver.check_open()
        if self.render_mode is None:
            return None
        return self.sim.render(mode=self.render_mode, world=0)

    def _render_human(self) -> None:
        # Gymnasium's convention: a "human" env draws itself at every step and reset.
        if self.render_mode == "human":
            self.render()

    def close(self, **kwargs: Any) -> None:
        """Release the sim; the env cannot be used afterwards."""
        self._driver.close()

    # Sub-env access (Gymnasium's `SyncVectorEnv` semantics over one batched env) ---------------

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:  # noqa: ANN401
        """Call method `name` (or read attribute `name`); one result per env, as `SyncVectorEnv.call`.

        The envs are worlds of one batched env, so a method runs once and its result is repeated.
        """
        value = getattr(self, name)
        result = value(*args, **kwargs) if callable(value) else value
        return (result,) * self.num_envs

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute `name`, one entry per env."""
        return self.call(name)

    def set_attr(self, name: str, values: Any) -> None:  # noqa: ANN401
        """Set attribute `name`: one value for every env, or a list / tuple of one value per env.

        The worlds share one batched env, so per-env values must all be equal (ValueError otherwise).
        """
        if isinstance(values, (list, tuple)):
            if len(values) != self.num_envs:
                raise ValueError(
                    f"values must be a list or tuple with one entry per env ({self.num_envs}), got {len(values)}"
                )
            if any(v is not values[0] and v != values[0] for v in values[1:]):
                raise ValueError(f"set_attr({name!r}): the envs are worlds of one batched env and share one value")
            values = values[0]
        setattr(self, name, values)

    # Pickling ------------------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """Constructor arguments, env state and random streams (jitted code and devices are rebuilt)."""
        return {
            "init": self._init_args,
            "ranges": jax.device_get(self._ranges),
            "np_random": (self._np_random, self._np_random_seed),
            **self._driver.to_host(),
        }

    def __setstate__(self, saved: dict[str, Any]) -> None:
        """Rebuild the env in this process and put the saved state on its device(s)."""
        DroneVecEnv.__init__(self, **saved["init"])
        self._ranges = {k: jnp.asarray(v) for k, v in saved["ranges"].items()}
        self._np_random, self._np_random_seed = saved["np_random"]
        self._driver.from_host(saved)

    # Functional access -------------------------------------------------------------------------

    @property
    def state(self) -> core.EnvState:
        """The current env state pytree (for functional use); assign one of this env's to continue from it."""
        return self._driver.state

    @state.setter
    def state(self, value: core.EnvState) -> None:
        self._driver.assign(value)

    @property
    def state_shape(self) -> core.EnvState:
        """`state`'s shapes and dtypes (`jax.ShapeDtypeStruct`s), known before the first reset (for compiling ahead)."""
        return jax.eval_shape(lambda data, ranges: core.init_state(self.cfg, data, ranges), self.sim.data, self._ranges)
