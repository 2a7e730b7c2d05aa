"""The object-oriented front end: `Sim` owns one `SimData` and the compiled step and reset."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from sim import packed_step
from sim.config import (
    MAX_FLOAT32_FREQ,
    ConfigError,
    Control,
    Dynamics,
    Integrator,
    check_count,
    check_freq,
    check_seed,
    controller_period,
    parse_enum,
)
from sim.controllers import controller_model
from sim.models import check_dynamics, dynamics_model, used_stages
from sim.params import check_drone, float_dtype, make_params
from sim.sharding import place, select_devices, shard_plan
from sim.stages import (
    StageFn,
    clip_floor,
    increment_steps,
    is_due,
    make_control_stages,
    make_integrate_stage,
    make_refresh_deriv,
)
from sim.state import (
    CMD_SIZE,
    SimData,
    check_data,
    make_controls,
    make_core,
    make_state,
    make_state_deriv,
    seed_key,
    stage_command,
)
from sim.step import ResetStageFn, StepFn, compile_reset, compile_step

#: Step counters are int32, so one `step` call advances at most this many steps.
MAX_STEPS = 2**31 - 1

if TYPE_CHECKING:
    import mujoco
    from mujoco import mjx

    from sim.mjx_scene import SceneHost


def _is_cuda(device: jax.Device) -> bool:
    """Whether `device` is an NVIDIA GPU (the fused kernel is Triton code for CUDA)."""
    try:
        return device in jax.devices("cuda")
    except RuntimeError:  # no CUDA backend in this process
        return False


class Sim:
    """Batched Crazyflie simulator: n_worlds independent worlds of n_drones drones each.

    Args:
        n_worlds: number of independent worlds (batch axis 0).
        n_drones: drones per world (batch axis 1); they start on a 2-D grid, 1 m apart.
        drone: parameter set by name, e.g. "cf2x_L250".
        dynamics: dynamics model (`Dynamics` or its string value).
        control: control mode; its command setter is the one to use.
        integrator: numerical integrator.
        freq: sim step rate [Hz].
        state_freq: rate of the position controller [Hz].
        attitude_freq: rate of the attitude controller [Hz].
        force_torque_freq: rate of the mixer [Hz].
        body_rate_freq: rate of the body-rate controller [Hz] (`Control.body_rate`).
        device: "cpu" or "gpu".
        rng_key: seed (int) or JAX key of the sim's one random stream.
        devices: an int n or a list of `jax.Device` to shard the world axis over n devices of the
            `device` platform (n_worlds must divide evenly). None: one device, except on the CPU,
            where a sim large enough for shards of `sim.sharding.AUTO_SHARD_MIN_DRONES` drones
            splits its worlds evenly over as many CPU devices (one per core, `sim/host.py`) as
            that allows.
        step_kernel: how the step runs: "xla" (XLA's kernels), "pallas" (the whole `step(n)` as
            one fused Triton kernel, `sim/fused.py`: one NVIDIA GPU, built-in stages; a pipeline
            with a user stage falls back to "xla"), or "auto": "pallas" on one NVIDIA GPU, else
            "xla". Pass "xla" on a GPU whose Triton compiler rejects the kernel.
        controller: None (the Mellinger cascade) or the name of a controller registered with
            `sim.controllers.register_controller`, whose law replaces one Mellinger law; it runs
            on the XLA step and in the fused kernel like the built-in laws.
    """

    def __init__(
        self,
        n_worlds: int = 1,
        n_drones: int = 1,
        drone: str = "cf2x_L250",
        dynamics: Dynamics | str = Dynamics.first_principles,
        control: Control | str = Control.state,
        integrator: Integrator | str = Integrator.euler,
        freq: int = 500,
        state_freq: int = 100,
        attitude_freq: int = 500,
        force_torque_freq: int = 500,
        body_rate_freq: int = 500,
        device: str = "cpu",
        rng_key: int | jax.Array = 0,
        devices: int | list[jax.Device] | None = None,
        step_kernel: str = "auto",
        controller: str | None = None,
    ) -> None:
        self._n_worlds = check_count(n_worlds, "n_worlds")
        self._n_drones = check_count(n_drones, "n_drones")
        self.drone = check_drone(drone)
        self.dynamics = check_dynamics(dynamics)
        self.control = parse_enum(Control, control, "control")
        self.integrator = parse_enum(Integrator, integrator, "integrator")
        self.controller = None if controller is None else controller_model(controller).name
        if self.control not in dynamics_model(self.dynamics).controls():
            raise ConfigError(
                f"control={self.control.value!r} needs dynamics='first_principles' or another rotor-level model, "
                f"got {getattr(self.dynamics, 'value', self.dynamics)!r}"
            )
        self._freq = check_freq(freq, "freq")
        if self._freq > MAX_FLOAT32_FREQ and float_dtype() != np.float64:
            raise ConfigError(f"freq={self._freq} Hz > {MAX_FLOAT32_FREQ} Hz needs float64 (jax_enable_x64)")
        self.state_freq = check_freq(state_freq, "state_freq")
        self.attitude_freq = check_freq(attitude_freq, "attitude_freq")
        self.force_torque_freq = check_freq(force_torque_freq, "force_torque_freq")
        self.body_rate_freq = check_freq(body_rate_freq, "body_rate_freq")
        for name in ("state_freq", "attitude_freq", "force_torque_freq", "body_rate_freq"):
            controller_period(self._freq, getattr(self, name), name)
        try:
            self.devices = select_devices(devices, device, self._n_worlds, self._n_drones)
        except RuntimeError as e:
            raise ConfigError(f"device={device!r} is not available: {e}") from None
        self.device = self.devices[0]
        self.step_kernel = self._resolve_step_kernel(step_kernel)
        if not isinstance(rng_key, jax.Array):
            rng_key = check_seed(rng_key, "rng_key")  # any non-negative int, NumPy integers included

        self.default_data = self.place(self._make_data(rng_key))
        self._set_data(self.default_data)  # also clears the packed state (see `data`)
        self.step_pipeline: dict[str, StageFn] = self._default_step_pipeline()
        self.reset_pipeline: dict[str, ResetStageFn] = {}
        self._closed = False
        self._scene: SceneHost | None = None  # MuJoCo scene, built on first use (sim/mjx_scene.py)
        self.build_step_fn()
        self.build_reset_fn()

    # Construction -------------------------------------------------------------------------------

    def _make_data(self, rng_key: int | jax.Array) -> SimData:
        w, d, dtype = self._n_worlds, self._n_drones, float_dtype()
        return SimData(
            states=make_state(w, d, dtype),
            states_deriv=make_state_deriv(w, d, dtype),
            controls=make_controls(used_stages(self.control, self.dynamics), w, d, dtype),
            params=make_params(self.drone, dynamics_model(self.dynamics).params, w, d),
            core=make_core(self._freq, w, d, rng_key),
        )

    def _resolve_step_kernel(self, step_kernel: str) -> str:
        choices = ("auto", "xla", "pallas")
        if step_kernel not in choices:
            raise ConfigError(f"step_kernel must be one of {choices}, got {step_kernel!r}")
        one_gpu = len(self.devices) == 1 and _is_cuda(self.device)
        if step_kernel == "pallas" and not one_gpu:
            got = f"{len(self.devices)} {self.device.platform} device(s)"
            raise ConfigError(f"step_kernel='pallas' needs exactly one NVIDIA GPU, got {got}")
        if step_kernel == "auto":
            return "pallas" if one_gpu else "xla"
        return step_kernel

    def _default_step_pipeline(self) -> dict[str, StageFn]:
        stages = make_control_stages(
            self.control, self.dynamics, self.drone, self._freq, self.state_freq, self.attitude_freq,
            self.force_torque_freq, self.body_rate_freq, self.controller,
        )  # fmt: skip
        stages["integrate"] = make_integrate_stage(self.dynamics, self.integrator, self._freq)
        stages["clip_floor"] = clip_floor
        stages["increment_steps"] = increment_steps
        return stages

    def build_step_fn(self) -> StepFn:
        """Compose `step_pipeline` into the pure, jitted `(data, n_steps) -> data` used by `step`."""
        stages, per_shard_devices = shard_plan(tuple(self.step_pipeline.values()), self.data, self.devices)
        data = self.data  # leave the packed form of the previous pipeline
        self._step = compile_step(stages, make_refresh_deriv(self.dynamics), self.step_kernel, per_shard_devices)
        self._packs = len(self.devices) == 1 and self._n_worlds * self._n_drones <= packed_step.MAX_PACKED_DRONES
        self._packed_step = packed_step.compile_packed_step(self._step.advance, self.control)
        self._set_data(data)  # and forget the packed specs of the old pipeline
        return self._step

    def build_reset_fn(self) -> Any:  # noqa: ANN401
        """Compose `reset_pipeline` into the pure, jitted `(data, default_data, mask) -> data`."""
        self._reset = compile_reset(tuple(self.reset_pipeline.values()))
        return self._reset

    # Properties ---------------------------------------------------------------------------------

    @property
    def n_worlds(self) -> int:
        """Number of worlds."""
        return self._n_worlds

    @property
    def n_drones(self) -> int:
        """Drones per world."""
        return self._n_drones

    @property
    def freq(self) -> int:
        """Sim step rate [Hz]."""
        return self._freq

    @property
    def control_freq(self) -> int:
        """Rate [Hz] at which the command of the active control mode is consumed."""
        return {
            Control.state: self.state_freq,
            Control.body_rate: self.body_rate_freq,
            Control.attitude: self.attitude_freq,
            Control.force_torque: self.force_torque_freq,
            Control.rotor_vel: self._freq,
        }[self.control]

    @property
    def controllable(self) -> jax.Array:
        """(n_worlds,) bool: worlds whose entry controller takes a new command at the next step."""
        if self.control == Control.rotor_vel:
            return jnp.ones(self._n_worlds, bool)
        ctrl = getattr(self.data.controls, self.control.value)
        period = self._freq // self.control_freq
        return is_due(self.data.core.steps, ctrl.steps, period)[:, 0]

    @property
    def time(self) -> jax.Array:
        """(n_worlds,) sim time since each world's last reset [s]."""
        return self.data.core.steps[:, 0] / self._freq

    # Stepping -----------------------------------------------------------------------------------

    @property
    def data(self) -> SimData:
        """The simulator's data (a pytree of `(n_worlds, n_drones, ...)` arrays); assign to replace it.

        Small sims (up to `sim.packed_step.MAX_PACKED_DRONES` drones on one device) keep what the
        step changes packed between steps and a command given as NumPy on the host until the next
        step: reading `data` unpacks both, which costs one compiled call after a step.
        """
        self._take_deferred()
        if self._pending_cmd is not None:
            cmd, self._pending_cmd = self._pending_cmd, None
            self._carry.tree = self._with_command(self._carry.tree, cmd)  # drops the packed form
        return self._carry.tree

    @data.setter
    def data(self, value: SimData) -> None:
        check_data(value, self.default_data)  # a mismatch would fail later, deep inside a compiled step
        self._set_data(value)

    def _set_data(self, value: SimData) -> None:
        """Replace the data without checking it (it comes from this sim's own compiled functions)."""
        self._carry = packed_step.PackedCarry(value)  # packed between `step`s of a small sim
        self._pending_cmd: np.ndarray | jax.Array | None = None  # a command not yet staged in the data
        self._specs: dict[int, packed_step.PackedSpec] = {}  # per n_steps, for this data's structure
        self._deferred: Callable[[], SimData] | None = None  # produces the data on the next read

    def data_from(self, source: Callable[[], SimData]) -> None:
        """Let `source()` produce `data` when it is next needed, unchecked.

        For an env that steps this sim's data inside its own compiled step and keeps it packed
        (crazyflow_envs/driver.py): the sim's view is unpacked only if someone reads it. `source`
        must return data of this sim's structure (as its own compiled functions do).
        """
        self._deferred = source

    def _take_deferred(self) -> None:
        if self._deferred is not None:
            source, self._deferred = self._deferred, None
            self._set_data(source())

    def step(self, n_steps: int = 1) -> None:
        """Advance every world by `n_steps` sim steps of 1/freq s."""
        self._check_open()
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or not 1 <= n_steps <= MAX_STEPS:
            raise ValueError(f"n_steps must be an integer in [1, {MAX_STEPS}], got {n_steps!r}")
        self._take_deferred()
        if not self._packs:
            self._set_data(self._step(self.data, n_steps=int(n_steps)))
            return
        n_steps = int(n_steps)
        spec = self._specs.get(n_steps)
        if spec is None:
            data = self._carry.tree
            spec = self._specs[n_steps] = packed_step.packed_spec(self._step.advance, self.control, data, n_steps)
        parts = self._carry.parts(spec)
        cmd, self._pending_cmd = self._pending_cmd, None
        (buffers, loose), _ = self._packed_step(parts, cmd, spec=spec, n_steps=n_steps)
        self._carry.update(spec, buffers, loose)

    def reset(self, mask: jax.Array | np.ndarray | None = None) -> None:
        """Return the worlds selected by the (n_worlds,) bool `mask` (all when None) to their defaults."""
        self._check_open()
        self._set_data(self._reset(self.data, self.default_data, self._world_mask(mask)))

    def seed(self, seed: int) -> None:
        """Restart the sim's random stream from `seed`."""
        key = self.place(seed_key(check_seed(seed, "seed")))
        self._set_data(self.data.replace(core=self.data.core.replace(rng_key=key)))
        self.default_data = self.default_data.replace(core=self.default_data.core.replace(rng_key=key))

    def place(self, tree: Any) -> Any:  # noqa: ANN401
        """Put a pytree of arrays on the sim's device(s), splitting the world axis when sharded."""
        return place(tree, self._n_worlds, self.devices)

    def _world_mask(self, mask: jax.Array | np.ndarray | None) -> jax.Array:
        if mask is None:
            return self.place(np.ones(self._n_worlds, bool))
        arr = np.asarray(mask) if not isinstance(mask, jax.Array) else mask
        if arr.shape != (self._n_worlds,) or arr.dtype != bool:
            raise ValueError(f"mask must be a bool array of shape ({self._n_worlds},), got {arr.dtype} {arr.shape}")
        return self.place(arr)

    # Commands -----------------------------------------------------------------------------------

    def state_control(self, cmd: jax.Array | np.ndarray) -> None:
        """Stage a state command (n_worlds, n_drones, 13).

        [x, y, z m, vx, vy, vz m/s, ax, ay, az m/s^2, yaw rad, roll_rate, pitch_rate, yaw_rate rad/s].
        """
        self._stage(Control.state, cmd)

    def body_rate_control(self, cmd: jax.Array | np.ndarray) -> None:
        """Stage a body-rate command (n_worlds, n_drones, 4): [wx, wy, wz rad/s body, collective thrust N].

        The Mellinger attitude loop tracks the rates, levelling the drone at its current yaw
        (`sim.control.mellinger.body_rate2attitude`); first-principles dynamics only.
        """
        self._stage(Control.body_rate, cmd)

    def attitude_control(self, cmd: jax.Array | np.ndarray) -> None:
        """Stage an attitude command (n_worlds, n_drones, 4): [roll, pitch, yaw rad, collective thrust N]."""
        self._stage(Control.attitude, cmd)

    def force_torque_control(self, cmd: jax.Array | np.ndarray) -> None:
        """Stage a force/torque command (n_worlds, n_drones, 4): [collective thrust N, tx, ty, tz N m body]."""
        self._stage(Control.force_torque, cmd)

    def rotor_vel_control(self, cmd: jax.Array | np.ndarray) -> None:
        """Set rotor speeds (n_worlds, n_drones, 4) [RPM]; clipped to the motor range at the next step."""
        self._stage(Control.rotor_vel, cmd)

    def _stage(self, mode: Control, cmd: jax.Array | np.ndarray) -> None:
        self._check_open()
        if self.control != mode:
            raise ConfigError(
                f"{mode.value}_control() needs control='{mode.value}', this sim uses control='{self.control.value}'; "
                f"use {self.control.value}_control()"
            )
        expected = (self._n_worlds, self._n_drones, CMD_SIZE[mode])
        shape = tuple(getattr(cmd, "shape", np.shape(cmd)))
        if shape != expected:
            raise ValueError(f"cmd for {mode.value}_control must have shape {expected}, got {shape}")
        self._take_deferred()
        dtype = self.default_data.states.pos.dtype
        if not isinstance(cmd, jax.Array):
            arr = np.asarray(cmd)
            if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
                raise ValueError(f"cmd for {mode.value}_control must be numeric, got dtype {arr.dtype}")
            cmd = arr.astype(dtype)  # a copy: later changes to the caller's array do not leak in
        if self._packs:  # staged by the next step, or when `data` is read
            self._pending_cmd = cmd
            return
        self._set_data(self._with_command(self.data, cmd))

    def _with_command(self, data: SimData, cmd: np.ndarray | jax.Array) -> SimData:
        """`data` with `cmd` (validated by `_stage`) as the staged command, on the sim's device(s)."""
        cmd = self.place(cmd) if isinstance(cmd, np.ndarray) else cmd
        return stage_command(data, cmd.astype(data.states.pos.dtype), self.control)

    # Scene, contacts, rendering (sim/scene.py, sim/mjx_scene.py, sim/render.py) ----------------

    def scene(self, *, build: bool = True) -> SceneHost | None:
        """The MuJoCo scene's host (spec, compiled models, cached queries), made on first use.

        With `build=False` it is None until something touched the scene (`spec`, contacts,
        rendering): a sim that never asked for one has only the floor.
        """
        if self._scene is None and build:
            from sim.mjx_scene import SceneHost

            self._scene = SceneHost(self.drone, self._n_drones, self._freq, self.device)
        return self._scene

    @property
    def spec(self) -> mujoco.MjSpec:
        """The editable MuJoCo scene; after changing it call `build_mjx()` (then `build_reset_fn()`)."""
        return self.scene().spec

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model of `spec` (compiled on first use)."""
        return self.scene().get().mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        """The MJX model of `spec` (compiled on first use)."""
        return self.scene().get().mjx_model

    @property
    def mjx_data(self) -> mjx.Data:
        """Batched MJX data (n_worlds, ...) posed like `data`; poses are copied only when stale."""
        d, data = self.scene().mjx_data(self.data)
        self._set_data(data)
        return d

    def build_mjx(self) -> None:
        """Compile `spec` again, e.g. after attaching obstacles; renderers and cached queries are rebuilt."""
        self._check_open()
        self.scene().build()

    def contacts(self, body: str | None = None) -> jax.Array:
        """Contact flags (signed distance < 0) of collision geoms: drone-floor, drone-drone, drone-obstacle.

        Args:
            body: None for one flag per world (any contact), "drones" for a (n_worlds, n_drones)
                array, or the name of a scene body for its (n_worlds,) flags: "drone:i", an
                obstacle attached through `spec`, or "world" (the floor and other static geoms).

        """
        self._check_open()
        from sim import mjx_scene

        pos, quat = self.data.states.pos, self.data.states.quat
        drone_idx = int(body[6:]) if isinstance(body, str) and body[:6] == "drone:" and body[6:].isdigit() else None
        simple = body is None or body == "drones" or (drone_idx is not None and drone_idx < self._n_drones)
        scene = self._scene.compiled if self._scene is not None else None
        if simple and (scene is None or scene.analytic):  # no obstacles: the analytic checks are exact
            flags = mjx_scene.analytic_drone_contacts_jit(self.drone, pos, quat)
            return jnp.any(flags, axis=-1) if body is None else flags if body == "drones" else flags[:, drone_idx]
        import mujoco

        scene = self.scene().get()
        touching = scene.contact_dist(self.mjx_data) < 0  # (W, C)
        if body is None:
            return jnp.any(touching, axis=-1)
        if body == "drones":
            return jnp.any(touching[:, :, None] & scene.body_contact_matrix(scene.drone_body_ids)[None], axis=1)
        body_id = mujoco.mj_name2id(scene.mj_model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(body, str) else -1
        if body_id < 0:
            names = [scene.mj_model.body(i).name for i in range(scene.mj_model.nbody)]
            raise ValueError(f"body={body!r} is unknown; expected None, 'drones' or one of {names}")
        return jnp.any(touching & scene.body_contact_matrix(np.array([body_id]))[:, 0], axis=-1)

    def render(
        self, mode: str = "human", width: int = 640, height: int = 480, camera: int | str = -1, world: int = 0
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray] | None:
        """Render world `world` through MuJoCo's renderer.

        Modes: "human" (viewer window, returns None), "rgb_array" ((height, width, 3) uint8),
        "depth_array" ((height, width) float32 depth [m]) or "rgbd_tuple" (both). `camera` is a
        camera name ("fpv_cam:i", "track_cam:i", "global_cam") or id; -1 is MuJoCo's free camera.
        """
        if self._closed:
            raise ValueError("render() was called after close(); create a new Sim to render")
        if isinstance(world, bool) or not isinstance(world, (int, np.integer)) or not 0 <= world < self._n_worlds:
            raise ValueError(f"world must be an integer in [0, {self._n_worlds}), got {world!r}")
        host = self.scene()
        if host.renderer is None:
            from sim.render import SceneRenderer

            scene = host.get()
            host.renderer = SceneRenderer(scene.mj_model, scene.drone_mocap_ids)
        host.renderer.set_poses(np.asarray(self.data.states.pos[world]), np.asarray(self.data.states.quat[world]))
        return host.renderer.render(mode, width, height, camera)

    # Lifetime -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Release resources (renderers, viewer); the sim cannot be stepped or rendered afterwards."""
        if self._scene is not None:
            self._scene.close()
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this Sim was closed; create a new one")
