"""`Driver`: the host side every batched env shares, single-drone (`DroneVecEnv`) and swarm.

It holds the env's state, runs the compiled reset and step of the env's pure functions (`core`),
and between NumPy-output steps carries the state packed (`sim.packed_step.PackedCarry`, the same
mechanism as `Sim.step`), so a step takes and returns a few buffers instead of every leaf, and its
outputs (about 18 arrays: observations, reward, flags, info) come back in one host copy per dtype
(`sim.packing`): fetching each array costs a fixed ~40 us on the CPU backend, which at 1024 envs and
one substep was more than half of the step. The sim's own view of its data is read from the
env's state lazily, only if someone asks for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from crazyflow_envs import core, seeding
from sim import Sim, packing
from sim.models import check_dynamics, dynamics_model, in_hover
from sim.packed_step import PackedCarry, PackedSpec
from sim.state import SimData


class Driver:
    """State, compiled reset and step of one batched env.

    Args:
        sim: the env's `Sim` (its default data is the reset target; its data view follows the state).
        cfg: the env's static config (a `core.DroneConfig`).
        step_fn: `(cfg, state, default_sim, action) -> (state, outputs)`, pure.
        reset_fn: `(cfg, state, default_sim, mask) -> state`, pure.
        observe_fn: `(cfg, state) -> observation`, pure.
    """

    def __init__(
        self, sim: Sim, cfg: core.DroneConfig, step_fn: Callable, reset_fn: Callable, observe_fn: Callable
    ) -> None:
        self.sim, self.cfg, self._step_fn = sim, cfg, step_fn
        self._jax_step = core.compiled_step(step_fn, cfg)
        self._packed_step = core.compiled_packed_step(step_fn, cfg)
        self._reset = core.compiled_reset(reset_fn, observe_fn, cfg)
        self._carry = PackedCarry()
        self._started = False
        self._spec: PackedSpec | None = None  # the state's packed form, traced at the first NumPy step
        self._default: tuple[Any, PackedSpec, PackedCarry] | None = None  # the default sim, packed
        self.closed = False

    @property
    def started(self) -> bool:
        """Whether the env has a state (it was reset at least once)."""
        return self._started

    @property
    def state(self) -> Any:  # noqa: ANN401
        """The env's state pytree (unpacked on demand)."""
        if not self._started:
            raise RuntimeError("call reset() first")
        return self._carry.tree

    @state.setter
    def state(self, value: Any) -> None:  # noqa: ANN401
        self._carry.tree, self._started = value, True
        self.sim.data_from(lambda: self._carry.tree.sim)  # our own compiled output: unchecked, read lazily

    def assign(self, value: Any) -> None:  # noqa: ANN401
        """Set the state from outside (a user's edit of `state`); ValueError unless it has the state's structure."""
        current = self.state
        expected = [(x.shape, x.dtype) for x in jax.tree.leaves(current)]
        got = [(getattr(x, "shape", None), getattr(x, "dtype", None)) for x in jax.tree.leaves(value)]
        if jax.tree.structure(value) != jax.tree.structure(current) or got != expected:
            raise ValueError(f"state must be a {type(current).__name__} with this env's leaf shapes and dtypes")
        self.state = self.sim.place(value)

    def reset(self, state: Any, mask: jax.Array | None) -> Any:  # noqa: ANN401
        """Reset the masked worlds of `state` (None: all), which becomes the env's state; returns the observation."""
        self.state, obs = self._reset(state, self.sim.default_data, mask)
        return obs

    def step_jax(self, actions: jax.Array) -> tuple:
        """One step with JAX outputs (the state stays unpacked)."""
        self.state, out = self._jax_step(self.state, self.sim.default_data, actions)
        return out

    def step_numpy(self, actions: Any) -> Any:  # noqa: ANN401
        """One step on the packed state; its outputs as NumPy, in one host copy per dtype."""
        if self._spec is None:
            self._spec = core.state_spec(self._step_fn, self.cfg, self.state, self.sim.default_data, actions)
        default_spec, default_parts = self._default_parts()
        (buffers, loose), out, layout = self._packed_step(
            self._carry.parts(self._spec), default_parts, actions, spec=self._spec, default_spec=default_spec
        )
        self._carry.update(self._spec, buffers, loose)
        self.sim.data_from(lambda: self._carry.tree.sim)
        return packing.unpack(layout, jax.device_get(out))

    def _default_parts(self) -> tuple[PackedSpec, tuple]:
        """The sim's default data packed (once per default: it changes only when someone assigns it)."""
        default: SimData = self.sim.default_data
        if self._default is None or self._default[0] is not default:
            spec = core.constant_spec(default, default.core.n_worlds)
            self._default = (default, spec, PackedCarry(default))
        return self._default[1], self._default[2].parts(self._default[1])

    def check_open(self) -> None:
        """RuntimeError once the env was closed."""
        if self.closed:
            raise RuntimeError("this env was closed; create a new one")

    def close(self) -> None:
        """Release the sim and drop the state; the env cannot be used afterwards."""
        if not self.closed:
            self.sim.close()
            self.closed = True
            self._carry, self._default, self._started = PackedCarry(), None, False

    def to_host(self) -> dict[str, Any]:
        """What pickling needs to continue: the state and the default sim (None before a reset), as NumPy."""
        running = not self.closed and self._started
        return {
            "state": seeding.to_host(self.state) if running else None,
            "default": seeding.to_host(self.sim.default_data) if running else None,
            "closed": self.closed,
        }

    def from_host(self, saved: dict[str, Any]) -> None:
        """Continue from `to_host`'s output: put the state and the default on the sim's device(s)."""
        if saved["state"] is not None:
            self.sim.default_data = self.sim.place(seeding.from_host(saved["default"]))
            self.state = self.sim.place(seeding.from_host(saved["state"]))
        if saved["closed"]:
            self.close()


def env_sim(
    n_worlds: int, n_drones: int, *, freq: int, sim_freq: int, dynamics: Any, control: Any,
    devices: int | list | None = None, **kwargs: Any,
) -> Sim:  # noqa: ANN401  # fmt: skip
    """The `Sim` under an env: its control loops at the env's rate, and its drones start every episode at hover.

    `devices` None means one device; `kwargs` go to `Sim` (drone, integrator, device, step_kernel, controller).
    """
    dynamics = check_dynamics(dynamics)
    attitude_freq = sim_freq if dynamics_model(dynamics).rotor_level else freq
    state_freq = min(freq, 100) if control == "state" else 100
    # One device unless asked: an env step's many small outputs cost a buffer per shard, and at 1024 envs
    # on two CPU cores the split was 18 % slower at one substep (BENCHMARKS.md, "Both cores").
    sim = Sim(
        n_worlds=n_worlds, n_drones=n_drones, dynamics=dynamics, control=control, freq=sim_freq,
        state_freq=state_freq, attitude_freq=attitude_freq, devices=1 if devices is None else devices, **kwargs,
    )  # fmt: skip
    # Episodes start in the air: the rotors already turn at hover (rotor speeds, or the lagged thrust).
    sim.default_data = in_hover(sim.default_data, sim.dynamics)
    return sim


def override_weights(defaults: dict[str, float], overrides: dict[str, float] | None) -> dict[str, float]:
    """`defaults` with the `reward_weights` overrides applied; ValueError for an unknown term or a non-finite weight."""
    weights = dict(defaults)
    for k, v in (overrides or {}).items():
        if k not in weights:
            raise ValueError(f"reward_weights: unknown term {k!r}; expected one of {sorted(weights)}")
        if not np.isfinite(v):
            raise ValueError(f"reward_weights[{k!r}] must be finite, got {v!r}")
        weights[k] = float(v)
    return weights


def check_actions(actions: Any, expected: tuple[int, ...], sim: Sim) -> jax.Array | np.ndarray:  # noqa: ANN401
    """`actions` of shape `expected` in the sim's dtype; ValueError on a wrong shape or a non-numeric dtype.

    On one device a NumPy array is returned as it is: the compiled step takes it as an argument,
    which is cheaper than a separate transfer first (BENCHMARKS.md, "Latency"); shards need placing.
    """
    arr = actions if isinstance(actions, jax.Array) else np.asarray(actions)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"actions must be a numeric array of shape {expected}, got dtype {arr.dtype}")
    if tuple(arr.shape) != expected:
        raise ValueError(f"actions must have shape {expected}, got {tuple(arr.shape)}")
    dtype = sim.default_data.states.pos.dtype
    if isinstance(arr, jax.Array):
        return sim.place(arr.astype(dtype))
    arr = np.asarray(arr, dtype)
    return arr if len(sim.devices) == 1 else sim.place(arr)
