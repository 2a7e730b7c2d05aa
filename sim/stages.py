"""Step stages: pure functions SimData -> SimData, built once per configuration.

Stage factories are cached on their (hashable) arguments, so two `Sim`s of the same configuration
get the very same stage objects and therefore share one compiled step.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim.config import Control, Dynamics, Integrator
from sim.control.mellinger import attitude2force_torque, force_torque2rotor_vel, load_mellinger_params, state2attitude
from sim.dynamics import DYNAMICS
from sim.integration import INTEGRATORS
from sim.params import floor_clip_z
from sim.state import SimData

StageFn = Callable[[SimData], SimData]

#: Built-in stage object -> (factory name, *arguments) of its struct-of-arrays twin in `sim.soa`.
#: `compile_step` takes the fast path only when every stage of the pipeline is listed here.
SOA_KEYS: dict[StageFn, tuple] = {}


def is_due(sim_steps: jax.Array, last_tick: jax.Array, period: int) -> jax.Array:
    """(W, 1) bool: worlds whose controller ticks at this step (period in sim steps)."""
    return (sim_steps - last_tick >= period) | (last_tick < 0)


def _gated(due: jax.Array | None, period: int, tick: StageFn, data: SimData) -> SimData:
    """Run `tick` only when some world is due; a controller that does not fire costs a compare."""
    if due is None:
        return tick(data)
    # Only the controller memories pass through the cond: everything else keeps its identity, so
    # the step can tell loop invariants (parameters) from what changes.
    controls = jax.lax.cond(jnp.any(due), lambda c: tick(data.replace(controls=c)).controls, lambda c: c, data.controls)
    return data.replace(controls=controls)


def _where(due: jax.Array | None, new: jax.Array, old: jax.Array) -> jax.Array:
    """Select per world with a (W, 1) flag, broadcasting over the drone and component axes.

    `due` is None for a controller that ticks at every sim step: then there is nothing to select.
    """
    if due is None:
        return new
    return jnp.where(due.reshape(due.shape + (1,) * (new.ndim - due.ndim)), new, old)


def _due(sim_steps: jax.Array, last_tick: jax.Array, period: int) -> jax.Array | None:
    """`is_due` inside a stage; None when the controller runs at the sim rate (always due)."""
    return None if period == 1 else is_due(sim_steps, last_tick, period)


@functools.cache
def make_state_stage(drone: str, freq: int, state_freq: int) -> StageFn:
    """Mellinger position stage at `state_freq` Hz, writing the attitude stage's staged command."""
    period = freq // state_freq

    def state_stage(data: SimData) -> SimData:
        gains = load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, att = data.controls.state, data.controls.attitude
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            s = data.states
            cmd = _where(due, ctrl.staged_cmd, ctrl.cmd)
            rpyt, pos_err_i = state2attitude(
                s.pos, s.quat, s.vel, cmd, ctrl.pos_err_i, params=gains, ctrl_freq=state_freq
            )
            new_ctrl = ctrl.replace(
                cmd=cmd,
                steps=_where(due, data.core.steps, ctrl.steps),
                pos_err_i=_where(due, pos_err_i, ctrl.pos_err_i),
            )
            new_att = att.replace(
                staged_cmd=_where(due, rpyt, att.staged_cmd), ang_vel_des=_where(due, cmd[..., 10:13], att.ang_vel_des)
            )
            return data.replace(controls=data.controls.replace(state=new_ctrl, attitude=new_att))

        return _gated(due, period, tick, data)

    SOA_KEYS[state_stage] = ("state", drone, freq, state_freq)
    return state_stage


@functools.cache
def make_attitude_stage(drone: str, freq: int, attitude_freq: int) -> StageFn:
    """Mellinger attitude stage at `attitude_freq` Hz, writing the mixer's staged command."""
    period = freq // attitude_freq

    def attitude_stage(data: SimData) -> SimData:
        gains = load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, ft = data.controls.attitude, data.controls.force_torque
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            s = data.states
            cmd = _where(due, ctrl.staged_cmd, ctrl.cmd)
            force_torque, r_int = attitude2force_torque(
                s.quat, s.ang_vel, cmd, ctrl.r_int_error, ctrl.prev_ang_vel, ctrl.prev_ang_vel_des, ctrl.ang_vel_des,
                params=gains, ctrl_freq=attitude_freq,
            )  # fmt: skip
            new_ctrl = ctrl.replace(
                cmd=cmd,
                steps=_where(due, data.core.steps, ctrl.steps),
                r_int_error=_where(due, r_int, ctrl.r_int_error),
                prev_ang_vel=_where(due, s.ang_vel, ctrl.prev_ang_vel),
                prev_ang_vel_des=_where(due, ctrl.ang_vel_des, ctrl.prev_ang_vel_des),
            )
            new_ft = ft.replace(staged_cmd=_where(due, force_torque, ft.staged_cmd))
            return data.replace(controls=data.controls.replace(attitude=new_ctrl, force_torque=new_ft))

        return _gated(due, period, tick, data)

    SOA_KEYS[attitude_stage] = ("attitude", drone, freq, attitude_freq)
    return attitude_stage


@functools.cache
def make_attitude_commit_stage(freq: int, attitude_freq: int) -> StageFn:
    """so_rpy* attitude stage: commit the staged command, thrust clipped to the motor range [N]."""
    period = freq // attitude_freq

    def attitude_commit_stage(data: SimData) -> SimData:
        ctrl, p = data.controls.attitude, data.params
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            thrust = jnp.clip(ctrl.staged_cmd[..., 3:4], 4 * p.thrust_min, 4 * p.thrust_max)
            staged = jnp.concatenate([ctrl.staged_cmd[..., :3], thrust], axis=-1)
            new_ctrl = ctrl.replace(cmd=_where(due, staged, ctrl.cmd), steps=_where(due, data.core.steps, ctrl.steps))
            return data.replace(controls=data.controls.replace(attitude=new_ctrl))

        return _gated(due, period, tick, data)

    SOA_KEYS[attitude_commit_stage] = ("attitude_commit", freq, attitude_freq)
    return attitude_commit_stage


@functools.cache
def make_force_torque_stage(drone: str, freq: int, force_torque_freq: int) -> StageFn:
    """Mixer stage at `force_torque_freq` Hz: thrust and torques -> staged rotor speeds [RPM]."""
    period = freq // force_torque_freq

    def force_torque_stage(data: SimData) -> SimData:
        gains = load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, rotor = data.controls.force_torque, data.controls.rotor_vel
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            cmd = _where(due, ctrl.staged_cmd, ctrl.cmd)
            rpm = force_torque2rotor_vel(cmd, params=gains)
            new_ctrl = ctrl.replace(cmd=cmd, steps=_where(due, data.core.steps, ctrl.steps))
            new_rotor = rotor.replace(staged_cmd=_where(due, rpm, rotor.staged_cmd))
            return data.replace(controls=data.controls.replace(force_torque=new_ctrl, rotor_vel=new_rotor))

        return _gated(due, period, tick, data)

    SOA_KEYS[force_torque_stage] = ("force_torque", drone, freq, force_torque_freq)
    return force_torque_stage


def rotor_vel_stage(data: SimData) -> SimData:
    """Commit the staged rotor speeds, clipped to the motor range [RPM], at every step."""
    rotor, p = data.controls.rotor_vel, data.params
    cmd = jnp.clip(rotor.staged_cmd, p.rpm_min, p.rpm_max)
    return data.replace(controls=data.controls.replace(rotor_vel=rotor.replace(cmd=cmd)))


def dynamics_input(data: SimData, dynamics: Dynamics) -> jax.Array:
    """The committed command the dynamics model consumes: rotor speeds or [roll, pitch, yaw, thrust]."""
    if dynamics == Dynamics.first_principles:
        return data.controls.rotor_vel.cmd
    return data.controls.attitude.cmd


@functools.cache
def make_integrate_stage(dynamics: Dynamics, integrator: Integrator, freq: int) -> StageFn:
    """Advance the state by 1/freq s with `integrator`, commands held constant."""
    dyn, integrate, dt = DYNAMICS[dynamics], INTEGRATORS[integrator], 1.0 / freq

    def integrate_stage(data: SimData) -> SimData:
        cmd, params = dynamics_input(data, dynamics), data.params
        states = integrate(data.states, lambda s: dyn(s, cmd, params), dt)
        return data.replace(states=states)

    SOA_KEYS[integrate_stage] = ("integrate", dynamics, integrator, freq)
    return integrate_stage


def clip_floor(data: SimData) -> SimData:
    """Keep drones above the floor: below z = -1 mm, clamp z there and stop the drone."""
    s, z_min = data.states, floor_clip_z()
    below = s.pos[..., 2:3] < z_min
    pos = s.pos.at[..., 2:3].set(jnp.where(below, z_min, s.pos[..., 2:3]))
    return data.replace(states=s.replace(pos=pos, vel=jnp.where(below, 0.0, s.vel)))


def increment_steps(data: SimData) -> SimData:
    """Advance every world's step counter."""
    return data.replace(core=data.core.replace(steps=data.core.steps + 1))


SOA_KEYS[rotor_vel_stage] = ("rotor_vel",)
SOA_KEYS[clip_floor] = ("clip_floor",)
SOA_KEYS[increment_steps] = ("increment_steps",)


def make_control_stages(
    control: Control,
    dynamics: Dynamics,
    drone: str,
    freq: int,
    state_freq: int,
    attitude_freq: int,
    force_torque_freq: int,
) -> dict[str, StageFn]:
    """Controller stages of a configuration, in execution order."""
    stages: dict[str, StageFn] = {}
    if control == Control.state:
        stages["state_control"] = make_state_stage(drone, freq, state_freq)
    if dynamics != Dynamics.first_principles:
        stages["attitude_control"] = make_attitude_commit_stage(freq, attitude_freq)
        return stages
    if control in (Control.state, Control.attitude):
        stages["attitude_control"] = make_attitude_stage(drone, freq, attitude_freq)
    if control != Control.rotor_vel:
        stages["force_torque_control"] = make_force_torque_stage(drone, freq, force_torque_freq)
    stages["rotor_vel_control"] = rotor_vel_stage
    return stages
