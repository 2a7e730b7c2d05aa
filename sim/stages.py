"""Step stages: pure functions SimData -> SimData, built once per configuration.

Every built-in stage is written once, in the operations of an `ArrayKit`: `AOS` (below) runs them
on `SimData`'s own arrays, `(W, D, k)` with the component axis last (the XLA step); `sim.soa.SOA`
on tuples of per-drone lanes, one array per component (the fused GPU kernel, `sim/fused.py`).
Stage factories are cached on their (hashable) arguments, so two `Sim`s of the same configuration
get the very same stage objects and therefore share one compiled step; `twin(stage, kit)` builds
the same stage for another kit.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from sim.config import ConfigError, Control, Dynamics, Integrator
from sim.control import mellinger
from sim.controllers import LAWS, ControllerModel, controller_model
from sim.integration import INTEGRATORS
from sim.models import DynamicsModel, dynamics_model
from sim.params import floor_clip_z
from sim.state import SimData

StageFn = Callable[[SimData], SimData]


@dataclasses.dataclass(frozen=True, eq=False)
class ArrayKit:
    """The array operations the stages are written in, for one representation of `SimData`.

    A vector is a `(W, D, k)` array (`AOS`) or a tuple of k lanes (`sim.soa.SOA`); a per-drone
    scalar (a mass, a motor limit) is a `(W, D, 1)` array or one lane. `due` flags are `(W, 1)`
    arrays or one lane, or None for a controller that runs at every sim step.

    Attributes:
        take: `take(v, a, b)`, components a ... b-1 of vector v (a vector).
        component: `component(v, i)`, component i of v as a per-drone scalar.
        put: `put(v, i, x)`, v with component i replaced by the per-drone scalar x.
        scalar: a per-drone scalar parameter in the form arithmetic on components takes.
        select: `select(due, new, old)`, per world: new where due, else old (vectors or scalars).
        where: `where(cond, new, old)`, elementwise over vector `old`, cond a per-drone scalar.
        clip: `clip(v, lo, hi)` of a vector between per-drone scalars.
        any_due: whether any world of `due` is due (a traced boolean); None: controllers are not
            gated, they run at every sim step and select per world (`SHARDED`).
        dynamics: `dynamics(model)`, the derivative of a `sim.models.DynamicsModel` in this layout.
        integrate: `integrate(model, integrator, dt)`, the `(state, command, params) -> state` of
            one integrator step of a `sim.models.DynamicsModel` in this layout.
        state2attitude, body_rate2attitude, attitude2force_torque, force_torque2rotor_vel: the
            Mellinger controller's stages.
        lower: `lower(fn)`, an array function (a registered control law) in this layout.
    """

    take: Callable[[Any, int, int], Any]
    component: Callable[[Any, int], Any]
    put: Callable[[Any, int, Any], Any]
    scalar: Callable[[Any], Any]
    select: Callable[[jax.Array | None, Any, Any], Any]
    where: Callable[[jax.Array, Any, Any], Any]
    clip: Callable[[Any, Any, Any], Any]
    any_due: Callable[[jax.Array], jax.Array] | None
    dynamics: Callable[[DynamicsModel], Callable]
    integrate: Callable[[DynamicsModel, Integrator, float], Callable]
    state2attitude: Callable
    body_rate2attitude: Callable
    attitude2force_torque: Callable
    force_torque2rotor_vel: Callable
    lower: Callable[[Callable], Callable]


def _select(due: jax.Array | None, new: jax.Array, old: jax.Array) -> jax.Array:
    """Select per world with a (W, 1) flag, broadcasting over the drone and component axes."""
    if due is None:
        return new
    return jnp.where(due.reshape(due.shape + (1,) * (new.ndim - due.ndim)), new, old)


def _put(v: jax.Array, i: int, x: jax.Array) -> jax.Array:
    return v.at[..., i : i + 1].set(x)


def integrate_step(model: DynamicsModel, integrator: Integrator, dt: float, loop: bool = False) -> Callable:
    """`(state, command, params) -> state`: one `integrator` step of `model` over dt [s], commands held.

    `loop`: an RK4 step runs its stages as a loop (`sim.integration.integrate_rk4`).
    """
    integrate = INTEGRATORS[integrator]
    if integrator == Integrator.rk4:
        integrate = functools.partial(integrate, loop=loop)

    def step(state: Any, command: Any, params: Any) -> Any:  # noqa: ANN401
        return integrate(state, lambda s: model.deriv(s, command, params), dt)

    return step


AOS = ArrayKit(
    take=lambda v, a, b: v[..., a:b],
    component=lambda v, i: v[..., i : i + 1],
    put=_put,
    scalar=lambda x: x,
    select=_select,
    where=jnp.where,
    clip=jnp.clip,
    any_due=jnp.any,
    dynamics=lambda model: model.deriv,
    integrate=integrate_step,
    state2attitude=mellinger.state2attitude,
    body_rate2attitude=mellinger.body_rate2attitude,
    attitude2force_torque=mellinger.attitude2force_torque,
    force_torque2rotor_vel=mellinger.force_torque2rotor_vel,
    lower=lambda fn: fn,
)

#: `AOS` for a sim split over several devices. Its controllers are not gated: the gate's "is any
#: world due" is an all-reduce between the devices inside the step's loop, and on XLA's CPU
#: runtime (jax 0.10) consecutive steps of such a program deadlocked in that all-reduce after a
#: few hundred calls (2 devices, 4096 worlds, state control; reproduced at the previous commit).
SHARDED = dataclasses.replace(AOS, any_due=None)


def is_due(sim_steps: jax.Array, last_tick: jax.Array, period: int) -> jax.Array:
    """(W, 1) bool: worlds whose controller ticks at this step (period in sim steps)."""
    return (sim_steps - last_tick >= period) | (last_tick < 0)


def _due(sim_steps: jax.Array, last_tick: jax.Array, period: int) -> jax.Array | None:
    """`is_due` inside a stage; None when the controller runs at the sim rate (always due)."""
    return None if period == 1 else is_due(sim_steps, last_tick, period)


def _gated(kit: ArrayKit, due: jax.Array | None, tick: StageFn, data: SimData) -> SimData:
    """Run `tick` only when some world is due; a controller that does not fire costs a compare.

    Only the controller memories `tick` writes pass through the cond: everything else keeps its
    identity, so the step can tell loop invariants (parameters, untouched commands) from what
    changes. `tick` selects per world with `due` itself, so skipping it changes no result.
    """
    if due is None or kit.any_due is None:
        return tick(data)
    leaves, treedef = jax.tree.flatten(data.controls)
    written = [a is not b for a, b in zip(jax.tree.leaves(tick(data).controls), leaves, strict=True)]

    def merge(sub: list[jax.Array]) -> Any:  # noqa: ANN401
        it = iter(sub)
        return jax.tree.unflatten(treedef, [next(it) if w else leaf for leaf, w in zip(leaves, written, strict=True)])

    def run(sub: list[jax.Array]) -> list[jax.Array]:
        out = jax.tree.leaves(tick(data.replace(controls=merge(sub))).controls)
        return [leaf for leaf, w in zip(out, written, strict=True) if w]

    sub = [leaf for leaf, w in zip(leaves, written, strict=True) if w]
    sub = jax.lax.cond(kit.any_due(due), run, lambda s: s, sub)
    return data.replace(controls=merge(sub))


# How each built-in stage was made: stage -> (factory, arguments), for `twin`.
_RECIPES: dict[StageFn, tuple[Callable[..., StageFn], tuple]] = {}


def stage_factory(factory: Callable[..., StageFn]) -> Callable[..., StageFn]:
    """Cache `factory(*args, kit)` on its arguments and record how each stage it builds was made."""
    cached = functools.cache(factory)

    @functools.wraps(factory)
    def build(*args: Any, kit: ArrayKit = AOS) -> StageFn:  # noqa: ANN401
        stage = cached(*args, kit)
        _RECIPES.setdefault(stage, (build, args))
        return stage

    return build


def twin(stage: StageFn, kit: ArrayKit) -> StageFn | None:
    """`stage` built for `kit`, or None when `stage` is not a built-in one (a user stage)."""
    recipe = _RECIPES.get(stage)
    return None if recipe is None else recipe[0](*recipe[1], kit=kit)


@stage_factory
def make_state_stage(drone: str, freq: int, state_freq: int, kit: ArrayKit) -> StageFn:
    """Mellinger position stage at `state_freq` Hz, writing the attitude stage's staged command."""
    period = freq // state_freq

    def state_stage(data: SimData) -> SimData:
        gains = mellinger.load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, att = data.controls.state, data.controls.attitude
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            s = data.states
            cmd = kit.select(due, ctrl.staged_cmd, ctrl.cmd)
            rpyt, pos_err_i = kit.state2attitude(
                s.pos, s.quat, s.vel, cmd, ctrl.pos_err_i, params=gains, ctrl_freq=state_freq
            )
            new_ctrl = ctrl.replace(
                cmd=cmd,
                steps=kit.select(due, data.core.steps, ctrl.steps),
                pos_err_i=kit.select(due, pos_err_i, ctrl.pos_err_i),
            )
            new_att = att.replace(
                staged_cmd=kit.select(due, rpyt, att.staged_cmd),
                ang_vel_des=kit.select(due, kit.take(cmd, 10, 13), att.ang_vel_des),
            )
            return data.replace(controls=data.controls.replace(state=new_ctrl, attitude=new_att))

        return _gated(kit, due, tick, data)

    return state_stage


@stage_factory
def make_body_rate_stage(freq: int, body_rate_freq: int, kit: ArrayKit) -> StageFn:
    """Body-rate stage at `body_rate_freq` Hz: the attitude stage's setpoint and rate feed-forward."""
    period = freq // body_rate_freq

    def body_rate_stage(data: SimData) -> SimData:
        ctrl, att = data.controls.body_rate, data.controls.attitude
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            cmd = kit.select(due, ctrl.staged_cmd, ctrl.cmd)
            rpyt, rate = kit.body_rate2attitude(data.states.quat, cmd)
            new_ctrl = ctrl.replace(cmd=cmd, steps=kit.select(due, data.core.steps, ctrl.steps))
            new_att = att.replace(
                staged_cmd=kit.select(due, rpyt, att.staged_cmd), ang_vel_des=kit.select(due, rate, att.ang_vel_des)
            )
            return data.replace(controls=data.controls.replace(body_rate=new_ctrl, attitude=new_att))

        return _gated(kit, due, tick, data)

    return body_rate_stage


@stage_factory
def make_attitude_stage(drone: str, freq: int, attitude_freq: int, kit: ArrayKit) -> StageFn:
    """Mellinger attitude stage at `attitude_freq` Hz, writing the mixer's staged command."""
    period = freq // attitude_freq

    def attitude_stage(data: SimData) -> SimData:
        gains = mellinger.load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, ft = data.controls.attitude, data.controls.force_torque
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            s = data.states
            cmd = kit.select(due, ctrl.staged_cmd, ctrl.cmd)
            force_torque, r_int = kit.attitude2force_torque(
                s.quat, s.ang_vel, cmd, ctrl.r_int_error, ctrl.prev_ang_vel, ctrl.prev_ang_vel_des, ctrl.ang_vel_des,
                params=gains, ctrl_freq=attitude_freq,
            )  # fmt: skip
            new_ctrl = ctrl.replace(
                cmd=cmd,
                steps=kit.select(due, data.core.steps, ctrl.steps),
                r_int_error=kit.select(due, r_int, ctrl.r_int_error),
                prev_ang_vel=kit.select(due, s.ang_vel, ctrl.prev_ang_vel),
                prev_ang_vel_des=kit.select(due, ctrl.ang_vel_des, ctrl.prev_ang_vel_des),
            )
            new_ft = ft.replace(staged_cmd=kit.select(due, force_torque, ft.staged_cmd))
            return data.replace(controls=data.controls.replace(attitude=new_ctrl, force_torque=new_ft))

        return _gated(kit, due, tick, data)

    return attitude_stage


@stage_factory
def make_attitude_commit_stage(freq: int, attitude_freq: int, kit: ArrayKit) -> StageFn:
    """so_rpy* attitude stage: commit the staged command, thrust clipped to the motor range [N]."""
    period = freq // attitude_freq

    def attitude_commit_stage(data: SimData) -> SimData:
        ctrl, p = data.controls.attitude, data.params
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            lo, hi = 4 * kit.scalar(p.thrust_min), 4 * kit.scalar(p.thrust_max)
            staged = kit.put(ctrl.staged_cmd, 3, jnp.clip(kit.component(ctrl.staged_cmd, 3), lo, hi))
            new_ctrl = ctrl.replace(
                cmd=kit.select(due, staged, ctrl.cmd), steps=kit.select(due, data.core.steps, ctrl.steps)
            )
            return data.replace(controls=data.controls.replace(attitude=new_ctrl))

        return _gated(kit, due, tick, data)

    return attitude_commit_stage


@stage_factory
def make_force_torque_stage(drone: str, freq: int, force_torque_freq: int, kit: ArrayKit) -> StageFn:
    """Mixer stage at `force_torque_freq` Hz: thrust and torques -> staged rotor speeds [RPM]."""
    period = freq // force_torque_freq

    def force_torque_stage(data: SimData) -> SimData:
        gains = mellinger.load_mellinger_params(drone)  # looked up at trace time: float32 or float64 gains
        ctrl, rotor = data.controls.force_torque, data.controls.rotor_vel
        due = _due(data.core.steps, ctrl.steps, period)

        def tick(data: SimData) -> SimData:
            cmd = kit.select(due, ctrl.staged_cmd, ctrl.cmd)
            rpm = kit.force_torque2rotor_vel(cmd, params=gains)
            new_ctrl = ctrl.replace(cmd=cmd, steps=kit.select(due, data.core.steps, ctrl.steps))
            new_rotor = rotor.replace(staged_cmd=kit.select(due, rpm, rotor.staged_cmd))
            return data.replace(controls=data.controls.replace(force_torque=new_ctrl, rotor_vel=new_rotor))

        return _gated(kit, due, tick, data)

    return force_torque_stage


@stage_factory
def make_rotor_vel_stage(kit: ArrayKit) -> StageFn:
    """Commit the staged rotor speeds, clipped to the motor range [RPM], at every step."""

    def rotor_vel_stage(data: SimData) -> SimData:
        rotor, p = data.controls.rotor_vel, data.params
        cmd = kit.clip(rotor.staged_cmd, kit.scalar(p.rpm_min), kit.scalar(p.rpm_max))
        return data.replace(controls=data.controls.replace(rotor_vel=rotor.replace(cmd=cmd)))

    return rotor_vel_stage


def dynamics_input(data: SimData, dynamics: Dynamics | str) -> Any:  # noqa: ANN401
    """The committed command the dynamics model consumes: rotor speeds or [roll, pitch, yaw, thrust]."""
    return getattr(data.controls, dynamics_model(dynamics).command.value).cmd


@stage_factory
def make_integrate_stage(dynamics: Dynamics | str, integrator: Integrator, freq: int, kit: ArrayKit) -> StageFn:
    """Advance the state by 1/freq s with `integrator`, commands held constant."""
    step = kit.integrate(dynamics_model(dynamics), integrator, 1.0 / freq)

    def integrate_stage(data: SimData) -> SimData:
        return data.replace(states=step(data.states, dynamics_input(data, dynamics), data.params))

    return integrate_stage


@stage_factory
def make_refresh_deriv(dynamics: Dynamics | str, kit: ArrayKit) -> StageFn:
    """Stage run once after the step's loop: the state derivative at the new state and held commands."""
    dyn = kit.dynamics(dynamics_model(dynamics))

    def refresh_deriv(data: SimData) -> SimData:
        return data.replace(states_deriv=dyn(data.states, dynamics_input(data, dynamics), data.params))

    return refresh_deriv


@stage_factory
def make_clip_floor_stage(kit: ArrayKit) -> StageFn:
    """Keep drones above the floor: below z = -1 mm, clamp z there and stop the drone."""

    def clip_floor(data: SimData) -> SimData:
        s, z_min = data.states, floor_clip_z()
        z = kit.component(s.pos, 2)
        below = z < z_min
        pos = kit.put(s.pos, 2, jnp.where(below, z_min, z))
        return data.replace(states=s.replace(pos=pos, vel=kit.where(below, 0.0, s.vel)))

    return clip_floor


@stage_factory
def make_increment_steps_stage(kit: ArrayKit) -> StageFn:
    """Advance every world's step counter (the same arithmetic for every kit)."""

    def increment_steps(data: SimData) -> SimData:
        return data.replace(core=data.core.replace(steps=data.core.steps + 1))

    return increment_steps


rotor_vel_stage = make_rotor_vel_stage()
clip_floor = make_clip_floor_stage()
increment_steps = make_increment_steps_stage()


@stage_factory
def make_controller_stage(model: ControllerModel, drone: str, freq: int, rate: int, kit: ArrayKit) -> StageFn:
    """The built-in stage of `model.command`'s level, running `model.law` in place of the built-in law.

    A stage of its own, named after the law, whose twin for another kit (the fused kernel's) runs
    the law in that kit's layout (`ArrayKit.lower`).
    """
    with_law = dataclasses.replace(kit, **{LAWS[model.command]: kit.lower(model.law)})
    inner = {
        Control.state: lambda: make_state_stage(drone, freq, rate, kit=with_law),
        Control.body_rate: lambda: make_body_rate_stage(freq, rate, kit=with_law),
        Control.attitude: lambda: make_attitude_stage(drone, freq, rate, kit=with_law),
        Control.force_torque: lambda: make_force_torque_stage(drone, freq, rate, kit=with_law),
    }[model.command]()

    def controller_stage(data: SimData) -> SimData:
        return inner(data)

    controller_stage.__name__ = controller_stage.__qualname__ = f"{model.name}_{model.stage}"
    return controller_stage


def make_control_stages(
    control: Control,
    dynamics: Dynamics | str,
    drone: str,
    freq: int,
    state_freq: int,
    attitude_freq: int,
    force_torque_freq: int,
    body_rate_freq: int = 500,
    controller: str | None = None,
) -> dict[str, StageFn]:
    """Controller stages of a configuration, in execution order; `controller` (registered) replaces one law."""
    stages: dict[str, StageFn] = {}
    if control == Control.state:
        stages["state_control"] = make_state_stage(drone, freq, state_freq)
    if control == Control.body_rate:
        stages["body_rate_control"] = make_body_rate_stage(freq, body_rate_freq)
    if not dynamics_model(dynamics).rotor_level:
        stages["attitude_control"] = make_attitude_commit_stage(freq, attitude_freq)
    else:
        if control in (Control.state, Control.body_rate, Control.attitude):
            stages["attitude_control"] = make_attitude_stage(drone, freq, attitude_freq)
        if control != Control.rotor_vel:
            stages["force_torque_control"] = make_force_torque_stage(drone, freq, force_torque_freq)
        stages["rotor_vel_control"] = rotor_vel_stage
    if controller is None:
        return stages
    model = controller_model(controller)
    runs = model.stage in stages and (model.command != Control.attitude or dynamics_model(dynamics).rotor_level)
    if not runs:
        raise ConfigError(
            f"controller={controller!r} replaces the {model.command.value} law ({LAWS[model.command]}), which "
            f"control={control.value!r} with dynamics={getattr(dynamics, 'value', dynamics)!r} does not run"
        )
    rate = {Control.state: state_freq, Control.body_rate: body_rate_freq, Control.attitude: attitude_freq,
            Control.force_torque: force_torque_freq}[model.command]  # fmt: skip
    stages[model.stage] = make_controller_stage(model, drone, freq, rate)
    return stages
