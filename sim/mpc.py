"""Sampling-based model-predictive control (MPPI) with the batched simulator as its model.

Each control step draws `n_samples` attitude-command sequences around the current plan, rolls
all of them out from the drone's current state in one jitted call (one world per sample, the
sim's own step function under `lax.scan`), scores them, and averages them with weights
`exp(-cost / temperature)` (Williams et al., "Information-theoretic MPC", 2017). The plan is
shifted by one step for the next call (warm start).

Obstacles are vertical capsules (poles from the floor up); `Obstacles.attach` places the same
geometry in the sim's MuJoCo scene, for rendering and `Sim.contacts`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import Control, Dynamics
from sim.sim import Sim
from sim.state import SimData, SimState, stage_command

#: Body of the obstacles in the MuJoCo scene (`Sim.contacts("obstacles")`).
OBSTACLE_BODY = "obstacles"


@dataclasses.dataclass(frozen=True)
class Obstacles:
    """Vertical capsules: axis from (x, y, 0) to (x, y, height), radius r."""

    centers: np.ndarray  # (K, 2) x, y of each axis [m]
    radii: np.ndarray  # (K,) [m]
    height: float = 2.0  # top of each axis [m]

    def distance(self, pos: jax.Array) -> jax.Array:
        """Distance (..., K) from points (..., 3) to each capsule's surface [m] (negative inside)."""
        dxy = pos[..., None, :2] - jnp.asarray(self.centers, pos.dtype)  # (..., K, 2)
        dz = pos[..., 2] - jnp.clip(pos[..., 2], 0.0, self.height)  # (...,) above the top or below 0
        dist = jnp.sqrt(jnp.sum(dxy * dxy, -1) + dz[..., None] ** 2)
        return dist - jnp.asarray(self.radii, pos.dtype)

    def attach(self, sim: Sim) -> None:
        """Add the capsules to `sim`'s MuJoCo scene as one static body and recompile it."""
        import mujoco

        body = sim.spec.worldbody.add_body(name=OBSTACLE_BODY)
        for i, ((x, y), r) in enumerate(zip(self.centers, self.radii, strict=True)):
            body.add_geom(
                name=f"obstacle:{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[float(r), 0.0, 0.0],
                fromto=[float(x), float(y), 0.0, float(x), float(y), self.height], rgba=[0.8, 0.4, 0.1, 1.0],
            )  # fmt: skip
        sim.build_mjx()


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings; commands are so_rpy attitude commands [roll, pitch, yaw rad, thrust N]."""

    n_samples: int = 256  # command sequences per control step
    horizon: int = 25  # control steps per sequence
    ctrl_freq: int = 50  # control rate [Hz]
    temperature: float = 0.01  # of the weights exp(-cost / temperature), cost averaged over the horizon
    noise_std: tuple[float, float, float, float] = (0.15, 0.15, 0.0, 0.05)  # per command entry, thrust [N]
    max_tilt: float = 0.5  # |roll|, |pitch| bound [rad]
    pos_weight: float = 1.0  # per m^2 of position error
    vel_weight: float = 0.05  # per (m/s)^2 of velocity error
    obstacle_weight: float = 200.0  # per m^2 inside the safety margin
    margin: float = 0.2  # clearance from obstacle surfaces below which cost accrues [m]
    collision_cost: float = 1e3  # per step with the drone sphere touching an obstacle
    drone_radius: float = 0.07  # collision sphere radius [m]


class MPPI:
    """MPPI controller for one drone; the model is a `Sim` of `n_samples` worlds.

    Args:
        config: settings.
        obstacles: the scene's obstacles (None: none).
        drone: parameter set of the model.
        dynamics: model dynamics (so_rpy models take the attitude command directly; fastest).
        device: "cpu" or "gpu".
        model: a prepared model `Sim` (e.g. `sim.drone_file.make_sim(fitted.toml, ...)`) with
            `n_samples` worlds and attitude control at `ctrl_freq`; overrides drone and dynamics.
    """

    def __init__(
        self, config: MPPIConfig | None = None, obstacles: Obstacles | None = None, drone: str = "cf2x_L250",
        dynamics: Dynamics | str = Dynamics.so_rpy, device: str = "cpu", model: Sim | None = None,
    ) -> None:  # fmt: skip
        self.config = cfg = config or MPPIConfig()
        self.model = model or Sim(
            n_worlds=cfg.n_samples, drone=drone, dynamics=dynamics, control=Control.attitude,
            attitude_freq=cfg.ctrl_freq, device=device, devices=1,
        )  # fmt: skip
        if self.model.n_worlds != cfg.n_samples or self.model.control != Control.attitude:
            raise ValueError(f"model must be an attitude-control Sim of n_samples={cfg.n_samples} worlds")
        if self.model.freq % cfg.ctrl_freq:
            raise ValueError(f"ctrl_freq={cfg.ctrl_freq} Hz must divide the model's freq={self.model.freq} Hz")
        self.obstacles = obstacles
        p = self.model.data.params
        self.hover_thrust = float((p.mass * -p.gravity[..., 2:3] - p.thrust_offset)[0, 0, 0] / p.thrust_gain[0, 0, 0])
        self.thrust_range = (4 * float(p.thrust_min[0, 0, 0]), 4 * float(p.thrust_max[0, 0, 0]))
        self._plan = jax.jit(
            functools.partial(
                plan, self.model.build_step_fn(), cfg, obstacles, self.model.freq // cfg.ctrl_freq, self.thrust_range
            )
        )
        self.reset()

    def reset(self) -> None:
        """Forget the warm start: the plan becomes hover."""
        cmd = np.zeros((self.config.horizon, 4), np.float32)
        cmd[:, 3] = self.hover_thrust
        self.nominal = jnp.asarray(cmd)

    def __call__(self, state: SimState, reference: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The command (4,) to apply now and the plan's predicted positions (horizon, 3).

        Args:
            state: the drone's state, shaped (1, 1, ...) (e.g. `plant.data.states`).
            reference: (horizon, 6) reference position [m] and velocity [m/s] at each future step.
            key: PRNG key of this step's samples.
        """
        cmd, self.nominal, predicted = self._plan(self.model.data, state, self.nominal, reference, key)
        return cmd, predicted


def rollout(step, data: SimData, state: SimState, cmds: jax.Array, n_sub: int) -> tuple[jax.Array, jax.Array]:  # noqa: ANN001
    """Positions and velocities (N, H, 3) of N command sequences (N, H, 4) from one drone's `state`."""
    states = jax.tree.map(lambda a, like: jnp.broadcast_to(a, like.shape).astype(like.dtype), state, data.states)
    data = data.replace(states=states)

    def body(d: SimData, cmd: jax.Array) -> tuple[SimData, tuple[jax.Array, jax.Array]]:
        d = step(stage_command(d, cmd[:, None], Control.attitude), n_sub)
        return d, (d.states.pos[:, 0], d.states.vel[:, 0])

    _, (pos, vel) = jax.lax.scan(body, data, jnp.swapaxes(cmds, 0, 1))
    return jnp.swapaxes(pos, 0, 1), jnp.swapaxes(vel, 0, 1)


def costs(
    cfg: MPPIConfig, obstacles: Obstacles | None, pos: jax.Array, vel: jax.Array, reference: jax.Array
) -> jax.Array:
    """Cost (N,) of rolled-out positions and velocities (N, H, 3) against the reference (H, 6)."""
    c = cfg.pos_weight * jnp.sum((pos - reference[:, :3]) ** 2, -1) + cfg.vel_weight * jnp.sum(
        (vel - reference[:, 3:]) ** 2, -1
    )
    if obstacles is not None:
        clearance = obstacles.distance(pos) - cfg.drone_radius  # (N, H, K)
        c = c + cfg.obstacle_weight * jnp.sum(jnp.maximum(cfg.margin - clearance, 0.0) ** 2, -1)
        c = c + cfg.collision_cost * jnp.any(clearance < 0, -1)
    c = c + cfg.collision_cost * (pos[..., 2] < cfg.drone_radius)  # the floor
    return jnp.mean(c, axis=-1)


def plan(
    step, cfg: MPPIConfig, obstacles: Obstacles | None, n_sub: int, thrust_range: tuple[float, float],  # noqa: ANN001
    data: SimData, state: SimState, nominal: jax.Array, reference: jax.Array, key: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """One MPPI step: (command now (4,), next warm-start plan (H, 4), predicted positions (H, 3))."""
    noise = jax.random.normal(key, (cfg.n_samples, *nominal.shape), nominal.dtype) * jnp.asarray(cfg.noise_std)
    noise = noise.at[0].set(0.0)  # sample 0 is the current plan itself
    lo = jnp.array([-cfg.max_tilt, -cfg.max_tilt, 0.0, thrust_range[0]], nominal.dtype)
    hi = jnp.array([cfg.max_tilt, cfg.max_tilt, 0.0, thrust_range[1]], nominal.dtype)
    samples = jnp.clip(nominal[None] + noise, lo, hi)
    pos, vel = rollout(step, data, state, samples, n_sub)
    cost = costs(cfg, obstacles, pos, vel, reference)
    weights = jax.nn.softmax(-(cost - jnp.min(cost)) / cfg.temperature)
    new = jnp.einsum("n,nhc->hc", weights, samples)
    predicted = jnp.einsum("n,nhc->hc", weights, pos)
    shifted = jnp.concatenate([new[1:], new[-1:]], axis=0)
    return new[0], shifted, predicted
