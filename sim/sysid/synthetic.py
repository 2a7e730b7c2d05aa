"""Synthetic flight logs with known parameters: the validation of `sim.sysid.fit`.

A drone with perturbed parameters flies an identification flight (`FlightPlan`) under the sim's
own state controller (Mellinger, position loop at 100 Hz, attitude loop at 500 Hz, like the
Crazyflie firmware); the log records its state with sensor noise and the command its model took, at a Crazyflie rate.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import Control, Dynamics
from sim.drone_file import DroneFile, make_sim
from sim.params import FIELD_SOURCES, params_from_table, rpm_for_thrust
from sim.rotation import quat_from_rotvec, quat_multiply
from sim.stages import StageFn
from sim.state import SimData
from sim.sysid.fit import ADDITIVE_FIELDS, FIT_FIELDS, fit_mask
from sim.sysid.log import FlightLog, make_log


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the logged signals' white noise."""

    pos: float = 5e-4  # [m], motion capture
    vel: float = 0.01  # [m/s], state estimate
    att: float = 0.003  # [rad], rotation about a random axis (motion capture, ~0.2 deg)
    gyro: float = 0.005  # [rad/s], a BMI088-class gyro at 100 Hz bandwidth


def perturb(drone: DroneFile, rel: float = 0.2, seed: int = 0) -> DroneFile:
    """`drone` with each fitted entry scaled by a factor uniform in [1 - rel, 1 + rel].

    The additive `thrust_offset` moves by up to `rel / 10` of the hover thrust instead; entries
    `FIT_MASKS` holds fixed keep their value (the fit takes them from the starting drone).
    """
    rng = np.random.default_rng(seed)
    base = params_from_table(drone.table, 1, 1)
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    table = dict(drone.table)
    for field in FIT_FIELDS[drone.dynamics]:
        key = FIELD_SOURCES[field]
        value = np.asarray(table[key], np.float64)
        mask = fit_mask(drone.dynamics, field, value.shape)
        if field in ADDITIVE_FIELDS:
            value = value + np.where(mask, rng.uniform(-rel, rel, value.shape) * hover / 10, 0.0)
        else:
            value = value * np.where(mask, rng.uniform(1 - rel, 1 + rel, value.shape), 1.0)
        table[key] = value.tolist() if value.ndim else float(value)
    return dataclasses.replace(drone, name=f"{drone.name}_perturbed", table=table)


@dataclasses.dataclass(frozen=True)
class FlightPlan:
    """An identification flight: legs of `hold` seconds, each gliding to the next waypoint.

    The legs cycle through what each parameter needs to be seen (the same plan suits a real
    sysid flight in a motion-capture room of about 4 x 4 x 2.5 m):

    - a random waypoint in a small box around (0, 0, 1) m, with a random yaw: the attitude and
      yaw dynamics at moderate speeds;
    - fast straight passes of `pass_length` along x, then along y (peak speed
      pi / 2 * pass_length / hold, 1.6 m/s by default): the horizontal drag;
    - two climbs from `z_low` to `z_high`, each followed by a descent back: the vertical drag
      and, with the thrust steps, a wide range of rotor speeds (the W and W^2 terms of the thrust
      and torque curves separate only over a wide range). The vertical drag shows only while
      the drone moves vertically, and it has to stand out of the noise on each window's logged
      start velocity: one climb and descent per cycle (25 % of the flight) left the vertical
      drag of first_principles 2.5 % off on a 60 s log (0.6 s windows), two (41 %) 1.7 %. Faster vertical legs
      are no way out: they exceed the weak drones' thrust margin (docs/simulator/sysid.md).

    Throughout, every `kick_period` a random step is added to the attitude setpoint that the
    position loop wrote: roll and pitch up to `kick_rp` [rad], yaw up to `kick_yaw` [rad],
    collective thrust up to `kick_thrust` hover thrusts. These doublets excite the attitude,
    yaw and thrust dynamics at their own time scales, which smooth glides barely do. The thrust
    steps only go down (to low rotor speeds): at hover a weak drone (the perturbed ones reach a
    thrust-to-weight ratio of 1.2 at the firmware's PWM limit) has no margin for upward ones, and
    it lost control under 0.1 rad yaw steps or 3 m/s passes, hence the gentle defaults.
    """

    hold: float = 2.5  # time per leg [s]
    climb_hold: float = 3.0  # time of the climb [s]
    descent_hold: float = 3.0  # time of the descent [s]
    box: float = 0.6  # half width of the waypoint box in x and y [m]; its z is 0.7 to 1.3 m
    pass_length: float = 2.5  # length of the fast passes [m]
    z_low: float = 0.5  # [m]
    z_high: float = 1.8  # [m]
    kick_period: float = 0.15  # [s]
    kick_rp: float = 0.1  # [rad]
    kick_yaw: float = 0.05  # [rad]
    kick_thrust: tuple[float, float] = (-0.4, 0.0)  # range of the thrust steps [hover thrusts]
    #: The legs of one cycle, repeated (pass directions reversed every other cycle): "box" (a
    #: random waypoint in the box), "x_start"/"x_end" and "y_start"/"y_end" (the ends of a pass),
    #: "climb" (to `z_high`, taking `climb_hold`) and "descent" (to `z_low`, taking `descent_hold`).
    cycle: tuple[str, ...] = (
        "box", "x_start", "x_end", "box", "y_start", "y_end", "box", "climb", "descent", "climb", "descent",
    )  # fmt: skip

    def __post_init__(self) -> None:
        bad = [leg for leg in self.cycle if leg not in LEGS]
        if not self.cycle or bad:
            raise ValueError(f"cycle must be a non-empty tuple of legs from {LEGS}, got {self.cycle!r}")


#: The leg kinds of `FlightPlan.cycle`.
LEGS = ("box", "x_start", "x_end", "y_start", "y_end", "climb", "descent")

#: The box-only flight: waypoints every 1.5 s in the small box, roll and pitch steps only. It
#: identified the so_rpy family's attitude coefficients best (so_rpy within 1.2 % on a 30 s log,
#: 2.5 % with the full plan, 2.6 % with its passes and climbs but no yaw or thrust steps, all
#: with the old, cut-off Levenberg-Marquardt step; with today's the yaw triple is 1.7 % off
#: from smoothed window start states: docs/simulator/sysid.md, "Results").
BOX_PLAN = FlightPlan(hold=1.5, cycle=("box",), kick_yaw=0.0, kick_thrust=(0.0, 0.0))

#: The flight `fly` (and the CLI) flies for each model by default: the one that identifies it.
#: first_principles needs the full plan (a wide range of rotor speeds for its thrust and torque
#: curves, yaw steps for the torque, speed for the drag); so_rpy and so_rpy_rotor's attitude
#: coefficients come out best from the box-only flight. so_rpy_rotor_drag's drag needs the full
#: plan's passes and climbs, and a 60 s log: drag 2.2 %, attitude 1.4 % (box-only, 30 s: drag
#: 4.7 %; docs/simulator/sysid.md, "Results").
DEFAULT_PLANS: dict[Dynamics, FlightPlan] = {
    Dynamics.so_rpy: BOX_PLAN,
    Dynamics.so_rpy_rotor: BOX_PLAN,
    Dynamics.so_rpy_rotor_drag: FlightPlan(),
    Dynamics.first_principles: FlightPlan(),
}


def _kick_stage(kicks: np.ndarray, period: int, state_period: int) -> StageFn:
    """Stage adding `kicks[steps // period]` (n, 4) to the attitude setpoint the position loop wrote."""
    table = jnp.asarray(kicks, jnp.float32)

    def kick_stage(data: SimData) -> SimData:
        att = data.controls.attitude
        k = jnp.minimum(data.core.steps[0, 0] // period, len(kicks) - 1)
        due = data.core.steps[0, 0] % state_period == 0  # once per position-loop tick, right after it wrote
        staged = jnp.where(due, att.staged_cmd + table[k], att.staged_cmd)
        return data.replace(controls=data.controls.replace(attitude=att.replace(staged_cmd=staged)))

    return kick_stage


def waypoints(duration: float, plan: FlightPlan, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints of `plan`: (n, 4) [x, y, z m, yaw rad], the first at (0, 0, 1) m, and (n - 1,) leg times [s].

    The legs follow `plan.cycle` (by default eleven: box point, pass start and end along x, box
    point, pass along y, box point, then twice a climb to `z_high` in `climb_hold` and a descent
    to `z_low` in `descent_hold`), then the next cycle, with the pass directions reversed. Yaw is random in
    [-1, 1] rad.
    """
    rng = np.random.default_rng(seed)
    n = int(np.ceil(duration / min(plan.hold, plan.climb_hold, plan.descent_hold))) + 2
    half = plan.pass_length / 2
    points = rng.uniform([-plan.box, -plan.box, 0.7, -1.0], [plan.box, plan.box, 1.3, 1.0], (n, 4))
    legs = np.full(n - 1, plan.hold)
    for i in range(1, n):
        leg, sign = plan.cycle[i % len(plan.cycle)], 1.0 if (i // len(plan.cycle)) % 2 else -1.0
        if leg in ("x_start", "x_end"):
            points[i, 0] = sign * half * (1 if leg == "x_end" else -1)
        elif leg in ("y_start", "y_end"):
            points[i, 1] = sign * half * (1 if leg == "y_end" else -1)
        elif leg in ("climb", "descent"):
            points[i, 2] = plan.z_high if leg == "climb" else plan.z_low
            legs[i - 1] = plan.climb_hold if leg == "climb" else plan.descent_hold
    points[0] = [0.0, 0.0, 1.0, 0.0]
    return points, legs


def reference(t: np.ndarray, points: np.ndarray, legs: np.ndarray) -> np.ndarray:
    """(len(t), 13) state commands gliding between `points`, leg i taking `legs[i]` seconds.

    A cosine blend per leg, with its velocity and acceleration as feed-forward.
    """
    ends = np.cumsum(legs)
    if t[-1] >= ends[-1]:
        raise ValueError(f"the {len(legs)} legs last {ends[-1]:.2f} s, shorter than the {t[-1]:.2f} s asked for")
    i = np.searchsorted(ends, t, side="right")
    hold = legs[i]
    tau = (t - (ends[i] - hold)) / hold
    delta = points[i + 1] - points[i]
    blend, rate, acc = (
        (1 - np.cos(np.pi * tau)) / 2,
        np.pi / (2 * hold) * np.sin(np.pi * tau),
        (np.pi**2 / (2 * hold**2) * np.cos(np.pi * tau)),
    )
    cmd = np.zeros((len(t), 13))
    cmd[:, :3] = points[i, :3] + delta[:, :3] * blend[:, None]
    cmd[:, 3:6] = delta[:, :3] * rate[:, None]
    cmd[:, 6:9] = delta[:, :3] * acc[:, None]
    cmd[:, 9] = points[i, 3] + delta[:, 3] * blend
    cmd[:, 12] = delta[:, 3] * rate  # yaw rate feed-forward [rad/s]
    return cmd


def fly(
    drone: DroneFile, duration: float = 30.0, log_freq: int = 100, plan: FlightPlan | None = None,
    noise: SensorNoise | None = None, seed: int = 0,
) -> FlightLog:  # fmt: skip
    """Fly `drone` through the identification flight `plan` from hover at (0, 0, 1) m; return the noisy log.

    Args:
        drone: the model that flies (its parameters are the ones a fit should recover).
        duration: logged flight time [s].
        log_freq: log rate [Hz]; must divide the sim rate, 500 Hz.
        plan: the flight (default: `DEFAULT_PLANS[drone.dynamics]`, the one that identifies the model).
        noise: sensor noise (default `SensorNoise()`); `SensorNoise(0, 0, 0, 0)` for none.
        seed: seed of the waypoints, the kicks and the noise.
    """
    plan = plan or DEFAULT_PLANS[drone.dynamics]
    noise = noise or SensorNoise()
    sim = make_sim(drone, control=Control.state, freq=500, state_freq=100, attitude_freq=500, devices=1)
    if sim.freq % log_freq:
        raise ValueError(f"log_freq={log_freq} Hz must divide the sim rate {sim.freq} Hz")
    n_sub, n = sim.freq // log_freq, int(round(duration * log_freq))
    data = _hover_start(sim)
    t = np.arange(n) / log_freq
    state_cmd = reference(t, *waypoints(duration, plan, seed))
    base = params_from_table(drone.table, 1, 1)
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    high = np.array([plan.kick_rp, plan.kick_rp, plan.kick_yaw, plan.kick_thrust[1] * hover])
    low = np.array([-plan.kick_rp, -plan.kick_rp, -plan.kick_yaw, plan.kick_thrust[0] * hover])
    kicks = np.random.default_rng(seed + 2).uniform(low, high, (int(duration / plan.kick_period) + 1, 4))
    stages = dict(sim.step_pipeline)
    kick_stage = _kick_stage(kicks, round(plan.kick_period * sim.freq), sim.freq // sim.state_freq)
    sim.step_pipeline = {"state_control": stages.pop("state_control"), "kick": kick_stage, **stages}
    step = sim.build_step_fn()
    model_input = "rotor_vel" if drone.dynamics == Dynamics.first_principles else "attitude"

    def body(d, cmd):  # noqa: ANN001, ANN202
        s = d.states
        ctrl = d.controls.state.replace(staged_cmd=jnp.broadcast_to(cmd, d.controls.state.staged_cmd.shape))
        d = step(d.replace(controls=d.controls.replace(state=ctrl)), n_sub)
        applied = getattr(d.controls, model_input).cmd  # the command held over this sample
        return d, (s.pos[0, 0], s.quat[0, 0], s.vel[0, 0], s.ang_vel[0, 0], applied[0, 0])

    run = jax.jit(lambda d, c: jax.lax.scan(body, d, c)[1])
    pos, quat, vel, ang_vel, cmd = (np.asarray(a, np.float64) for a in run(data, jnp.asarray(state_cmd, jnp.float32)))
    sim.close()
    rng = np.random.default_rng(seed + 1)
    tilt = quat_from_rotvec(jnp.asarray(rng.normal(0.0, noise.att, (n, 3)), jnp.float32))
    quat = np.asarray(quat_multiply(jnp.asarray(quat, jnp.float32), tilt), np.float64)
    return make_log(
        time=np.arange(n) / log_freq, pos=pos + rng.normal(0.0, noise.pos, pos.shape),
        quat=quat / np.linalg.norm(quat, axis=-1, keepdims=True), vel=vel + rng.normal(0.0, noise.vel, vel.shape),
        cmd=cmd, ang_vel=ang_vel + rng.normal(0.0, noise.gyro, ang_vel.shape),
    )  # fmt: skip


def _hover_start(sim) -> object:  # noqa: ANN001
    """The sim's data with the drone hovering at (0, 0, 1) m, rotors (or thrust state) at hover."""
    data = sim.data
    p, s = data.params, data.states
    weight = p.mass * -p.gravity[..., 2:3]
    if sim.dynamics == Dynamics.first_principles:
        rotor = jnp.broadcast_to(rpm_for_thrust(p.thrust_coef, weight / 4), s.rotor_vel.shape)
    elif p.thrust_lag_coef is not None:
        rotor = jnp.broadcast_to((weight - p.thrust_offset) / p.thrust_gain, s.rotor_vel.shape)
    else:
        rotor = s.rotor_vel
    state_cmd = data.controls.state.staged_cmd.at[..., 2].set(1.0)
    states = s.replace(pos=s.pos.at[..., :].set(jnp.array([0.0, 0.0, 1.0])), rotor_vel=rotor)
    return data.replace(
        states=states, controls=data.controls.replace(state=data.controls.state.replace(staged_cmd=state_cmd))
    )


def recovery_errors(truth: DroneFile, fitted: dict, rpm_range: tuple[float, float] | None = None) -> dict[str, float]:
    """Largest error per fitted key: relative for the scaled fields, in hover thrusts for the additive ones.

    Entries that are zero in the truth are skipped (the fit keeps them zero), and so are those
    `FIT_MASKS` holds at their starting values. With `rpm_range`
    (first_principles) also `thrust_curve` and `torque_curve`: the largest relative error of the
    fitted polynomial over that range of rotor speeds [RPM]. Over the narrow range a flight
    spans, W and W^2 are nearly collinear, so the curve is pinned down far better than its
    coefficients.
    """
    base = params_from_table(truth.table, 1, 1)
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    out = {}
    for field in FIT_FIELDS[truth.dynamics]:
        key = FIELD_SOURCES[field]
        true, got = np.asarray(truth.table[key], np.float64), np.asarray(fitted[key], np.float64)
        if field in ADDITIVE_FIELDS:
            out[key] = float(np.max(np.abs(got - true)) / hover)
        else:
            keep = np.asarray((true != 0) & fit_mask(truth.dynamics, field, true.shape))
            out[key] = float(np.max(np.abs(got[keep] / true[keep] - 1.0)))
    if rpm_range is not None and truth.dynamics == Dynamics.first_principles:
        rpm = np.linspace(*rpm_range, 100)
        for key, name in (("thrust_coef", "thrust_curve"), ("torque_coef", "torque_curve")):
            curve_true, curve_got = (np.polyval(np.asarray(c)[::-1], rpm) for c in (truth.table[key], fitted[key]))
            out[name] = float(np.max(np.abs(curve_got / curve_true - 1.0)))
    return out


def main(argv: list[str] | None = None) -> None:
    """CLI: write a synthetic log and the drone file of its true parameters."""
    import argparse
    from pathlib import Path

    from sim.drone_file import shipped_drone, write_drone_file
    from sim.sysid.log import save_log

    parser = argparse.ArgumentParser(prog="python -m sim.sysid.synthetic", description=main.__doc__)
    parser.add_argument("out", type=Path, help="log file to write (.npz or .csv); the truth goes to <out>.truth.toml")
    parser.add_argument("--dynamics", required=True, choices=[d.value for d in Dynamics])
    parser.add_argument("--drone", default="cf2x_L250")
    parser.add_argument("--duration", type=float, default=30.0, help="[s]")
    parser.add_argument("--log-freq", type=int, default=100, help="[Hz]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    truth = perturb(shipped_drone(args.drone, args.dynamics), seed=args.seed)
    save_log(args.out, fly(truth, duration=args.duration, log_freq=args.log_freq, seed=args.seed + 1))
    truth_path = args.out.with_suffix(".truth.toml")
    write_drone_file(truth_path, truth, f"True parameters of the synthetic log {args.out.name} (seed {args.seed}).")
    print(f"wrote {args.out} and {truth_path}")


if __name__ == "__main__":
    main()
