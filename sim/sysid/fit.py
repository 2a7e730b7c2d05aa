"""Fit a dynamics model's parameters to a flight log by gradient descent through the simulator.

The log is cut into short windows. Each window's rollout starts from the logged state, so errors
cannot grow over the whole flight (multiple shooting): the loss is a sum of short, well
conditioned pieces, all rolled out in one batched call of the sim's step (one world per window).
The position and attitude a window starts from (and is pinned to through a warm-up) are the log
smoothed by a centred local polynomial fit (`smooth_states`), and so is the velocity for the
models whose thrust lags its command: the sensor noise on one sample would otherwise enter the
whole window's prediction and bias the fit (the errors-in-variables bias of a regression on noisy
inputs; a noisy start velocity makes more drag look right, since drag damps its error).
The scored samples are compared with the raw log.
Models with a state the log does not hold (rotor speeds, the so_rpy_rotor* thrust lag) run a
warm-up first: the body state is pinned to the log sample by sample while that hidden state
follows the logged commands, so it has forgotten its guess when the scored part begins.

Parameters are fitted as log-scale factors on their starting values (Adam from `optax`, then a
few Levenberg-Marquardt steps with the Jacobian from forward-mode differentiation), so every
entry keeps its sign and an entry that is zero at the start stays zero (the model's structure,
e.g. the off-diagonal drag terms, is kept); `FIT_MASKS` holds the entries a log cannot separate
at their starting values (the linear terms of first principles' thrust and torque curves).
`thrust_offset`, zero for every shipped drone, is fitted additively in units of the hover
thrust. Mass, inertia, arm length and the thrust limits come from the starting model: weigh and
measure them, the log cannot separate them from the coefficients.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import Control, Dynamics
from sim.drone_file import DroneFile
from sim.params import FIELD_SOURCES, SimParams, derive_params, float_dtype, params_from_table, params_to_table
from sim.rotation import quat_multiply
from sim.sim import Sim
from sim.state import SimData, stage_command
from sim.sysid.log import FlightLog

#: SimParams fields fitted per model.
FIT_FIELDS = {
    Dynamics.so_rpy: ("thrust_gain", "thrust_offset", "rpy_coef", "rpy_rate_coef", "rpy_cmd_coef"),
    Dynamics.so_rpy_rotor: (
        "thrust_gain", "thrust_offset", "thrust_lag_coef", "rpy_coef", "rpy_rate_coef", "rpy_cmd_coef",
    ),
    Dynamics.so_rpy_rotor_drag: (
        "thrust_gain", "thrust_offset", "thrust_lag_coef", "drag_matrix", "rpy_coef", "rpy_rate_coef", "rpy_cmd_coef",
    ),
    Dynamics.first_principles: ("thrust_coef", "torque_coef", "rotor_dyn_rise", "rotor_dyn_fall", "drag_matrix"),
}  # fmt: skip
#: Fields fitted additively, in units of the hover thrust (the others as log-scale factors).
ADDITIVE_FIELDS = ("thrust_offset",)
#: Entries of a fitted field that stay at the starting model's value (False): the linear terms of
#: first principles' thrust and torque curves, k1 and c1. Over the rotor speeds a flight spans
#: (about 9,000 to 23,000 RPM on a cf2x) W and W^2 are nearly collinear: fitted together, k1 and
#: k2 moved 4 % against each other while the curve held to 1 % (docs/simulator/sysid.md). The
#: W^2 terms carry 85 % (thrust) and 95 % (torque) of the curve at hover; k1 and c1 come from
#: the thrust-stand fit of the starting drone.
FIT_MASKS = {
    Dynamics.first_principles: {"thrust_coef": (False, False, True), "torque_coef": (False, False, True)},
}


def fit_mask(dynamics: Dynamics, field: str, shape: tuple[int, ...]) -> np.ndarray:
    """Boolean mask of the fitted entries of `field` (all True unless `FIT_MASKS` says otherwise)."""
    mask = FIT_MASKS.get(dynamics, {}).get(field)
    return np.ones(shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), shape)


#: Default `FitConfig.horizon` per model [s]. Drag acts through the velocity, so its effect on a
#: window's prediction grows with the window's length (velocity error ~ t, position ~ t^2), while
#: that of the noise on the logged start state, where each window begins, stays flat (velocity)
#: or grows ~ t (position): 0.6 s windows halve the drag's noise-driven error against 0.3 s
#: (first_principles, 60 s log: vertical drag 4.3 % -> 2.5 %; docs/simulator/sysid.md). The
#: models without drag keep 0.3 s.
HORIZONS = {
    Dynamics.so_rpy: 0.3, Dynamics.so_rpy_rotor: 0.3, Dynamics.so_rpy_rotor_drag: 0.6, Dynamics.first_principles: 0.6,
}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of `fit`; the defaults suit 100 to 500 Hz Crazyflie logs."""

    horizon: float | None = None  # length of the scored part of each window [s]; None: `HORIZONS` of the model
    warmup: float = 1.5  # pinned warm-up before it, for models with rotor or thrust state [s] (10 rotor time constants)
    stride: float = 0.15  # time between window starts [s]
    smooth: float = 0.05  # span of the centred fit of the start position, attitude, lagged models' velocity [s]; 0: raw
    held_out: float = 0.25  # fraction of the log, at its end, kept out of the fit for validation
    sim_freq: int = 500  # sim step rate of the model [Hz]; a multiple of the log rate
    iterations: int = 100  # Adam steps
    learning_rate: float = 0.03  # Adam step size on the log-scale factors, cosine-decayed
    refine: int = 10  # Levenberg-Marquardt steps after Adam: they finish the valleys Adam crawls along
    pos_scale: float = 0.01  # position error worth one unit of loss [m]
    vel_scale: float = 0.05  # velocity error worth one unit of loss [m/s]
    att_scale: float = 0.02  # attitude error worth one unit of loss [rad]


@dataclasses.dataclass(frozen=True)
class Windows:
    """Log windows in the layout the batched rollout takes: one world per window."""

    pos: jax.Array  # (S, B + H + 1, 3) logged positions [m]
    quat: jax.Array  # (S, B + H + 1, 4)
    vel: jax.Array  # (S, B + H + 1, 3)
    ang_vel: jax.Array  # (S, B + H + 1, 3)
    cmd: jax.Array  # (S, B + H, 4)
    start: tuple[jax.Array, ...]  # (pos, quat, vel, ang_vel), each (S, B + 1, ...): the smoothed pinned states
    warmup: int  # B, pinned samples
    horizon: int  # H, scored samples


@dataclasses.dataclass(frozen=True)
class PredictionError:
    """Open-loop prediction error over the scored part of the windows (RMS over samples)."""

    pos: float  # [m]
    vel: float  # [m/s]
    att: float  # [deg]
    pos_final: float  # RMS position error at the end of the window [m]
    n_windows: int


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What `fit` found."""

    drone: DroneFile  # the fitted model, ready for `sim.drone_file.write_drone_file`
    initial: dict  # starting values of the fitted fields (drones.toml keys)
    fitted: dict  # fitted values of the same fields
    train_error: tuple[PredictionError, PredictionError]  # (starting model, fitted model)
    held_out_error: tuple[PredictionError, PredictionError]  # (starting model, fitted model)
    loss: np.ndarray  # (iterations + refine,) training loss
    seconds: float  # wall time of the fit, compilation included [s]


def smooth_states(log: FlightLog, samples: int, velocity: bool = False) -> tuple[np.ndarray, ...]:
    """(pos, quat, vel, ang_vel) of `log`, pos and quat (with `velocity`, vel too) fitted by local cubics.

    A Savitzky-Golay filter over `samples` samples, centred but within `samples` // 2 of the log's
    ends. Its value at the centre is that of the centred quadratic fit: exact for cubics and for a
    step of the second derivative at the centre, while white noise shrinks by sqrt(3 (3 m^2 + 3 m -
    1) / ((2 m - 1) (2 m + 1) (2 m + 3))), m = (samples - 1) / 2: to 0.70 for 5 samples, 0.45 for
    11. Steps of the second derivative off the centre (a setpoint kick inside the span) bias it,
    more the longer the span: on so_rpy's noise-free 8 s log the attitude fitted over 0.1 s moved
    the pitch gains 1.3 %, over 0.05 s 0.004 % (docs/simulator/sysid.md). Velocities and body rates
    have a kink (a step of their derivative) at each command change, and a centred fit rounds a kink
    off even at the centre: smoothed body rates (0.1 s) moved so_rpy's roll and pitch gains 5 %, so
    they stay raw. The velocity has no kink where the thrust lags its command (rotor speeds, the
    so_rpy_rotor* thrust lag: the acceleration is continuous), and with `velocity` it is smoothed
    too: raw, its 1 cm/s noise biased so_rpy_rotor_drag's drag 2.2 % high (y) and first_principles'
    1.6 % (z); smoothed, 1.3 % and 0.6 % (seed 1, 60 s). The quaternions are first made
    sign-continuous (q and -q are one attitude), then fitted per component and renormalised.
    `samples` < 5 keeps the log as it is; an even number is rounded up.
    """
    from scipy.signal import savgol_filter

    if samples < 5:
        return log.pos, log.quat, log.vel, log.ang_vel
    samples += 1 - samples % 2
    if samples > len(log):
        raise ValueError(f"the start-state fit spans {samples} samples, the log only {len(log)}; lower `smooth`")
    flips = np.sign(np.sum(log.quat[1:] * log.quat[:-1], axis=-1))
    signs = np.cumprod(np.concatenate([[1.0], np.where(flips < 0, -1.0, 1.0)]))
    pos, quat = (savgol_filter(a, samples, 3, axis=0) for a in (log.pos, log.quat * signs[:, None]))
    vel = savgol_filter(log.vel, samples, 3, axis=0) if velocity else log.vel
    return pos, quat / np.linalg.norm(quat, axis=-1, keepdims=True), vel, log.ang_vel


def make_windows(
    log: FlightLog, start: int, stop: int, warmup: int, horizon: int, stride: int, smooth: int = 0,
    smooth_vel: bool = False,
) -> Windows:  # fmt: skip
    """Windows whose scored part starts in samples [start, stop) and ends before `stop`.

    The pinned start states come from `smooth_states(log, smooth)`.
    """
    first = max(start, warmup)
    starts = np.arange(first, stop - horizon, stride)
    if len(starts) == 0:
        raise ValueError(
            f"the log part [{start}, {stop}) of {len(log)} samples is too short for one window of "
            f"{warmup} + {horizon} samples; fly longer or shorten the horizon"
        )
    idx = starts[:, None] + np.arange(-warmup, horizon + 1)[None, :]
    f32 = float_dtype()

    def take(a: np.ndarray, index: np.ndarray) -> jax.Array:
        return jnp.asarray(a[index], f32)

    pinned = idx[:, : warmup + 1]
    return Windows(
        pos=take(log.pos, idx), quat=take(log.quat, idx), vel=take(log.vel, idx), ang_vel=take(log.ang_vel, idx),
        cmd=take(log.cmd, idx[:, :-1]), start=tuple(take(a, pinned) for a in smooth_states(log, smooth, smooth_vel)),
        warmup=warmup, horizon=horizon,
    )  # fmt: skip


def model_sim(base: str, dynamics: Dynamics, n_worlds: int, sim_freq: int) -> Sim:
    """The sim the fit rolls out: the model's own input as the command, no floor clip."""
    control = Control.rotor_vel if dynamics == Dynamics.first_principles else Control.attitude
    sim = Sim(n_worlds=n_worlds, drone=base, dynamics=dynamics, control=control, freq=sim_freq,
              attitude_freq=sim_freq, devices=1)  # fmt: skip
    del sim.step_pipeline["clip_floor"]  # a log may start on the ground; the clip would zero gradients
    if control == Control.rotor_vel:
        # The logged rotor commands are what the motors got: clipping them again at the limits of
        # the parameters being fitted (rpm_max follows thrust_coef) would change the input.
        sim.step_pipeline["rotor_vel_control"] = _commit_logged_rotor_cmd
    sim.build_step_fn()
    return sim


def _commit_logged_rotor_cmd(data: SimData) -> SimData:
    """Rotor-speed stage of the fit: commit the staged command as it is."""
    rotor = data.controls.rotor_vel
    return data.replace(controls=data.controls.replace(rotor_vel=rotor.replace(cmd=rotor.staged_cmd)))


def rollout(step, data: SimData, params: SimParams, win: Windows, n_sub: int, control: Control) -> tuple:  # noqa: ANN001
    """Predicted (pos, quat, vel), each (S, H, ...), after each scored sample of `win`."""
    s = data.states
    cmd0 = win.cmd[:, 0]
    if control == Control.rotor_vel:
        rotor0 = cmd0  # rotors spinning at the first command; the warm-up corrects the guess
    elif params.thrust_lag_coef is not None:
        rotor0 = jnp.broadcast_to(cmd0[:, 3:4], cmd0.shape)
    else:
        rotor0 = jnp.zeros_like(cmd0)
    data = data.replace(params=params, states=s.replace(rotor_vel=rotor0[:, None]))

    def body(d: SimData, k: jax.Array) -> tuple[SimData, tuple]:
        pin = k <= win.warmup  # pin the body to the log through the warm-up and at the scored start

        def pinned(logged: jax.Array, own: jax.Array) -> jax.Array:
            return jnp.where(pin, logged[:, jnp.minimum(k, win.warmup)][:, None], own)

        st = d.states
        pos, quat, vel, ang_vel = win.start
        st = st.replace(
            pos=pinned(pos, st.pos), quat=pinned(quat, st.quat), vel=pinned(vel, st.vel),
            ang_vel=pinned(ang_vel, st.ang_vel),
        )  # fmt: skip
        d = step(stage_command(d.replace(states=st), win.cmd[:, k][:, None], control), n_sub)
        return d, (d.states.pos[:, 0], d.states.quat[:, 0], d.states.vel[:, 0])

    _, (pos, quat, vel) = jax.lax.scan(body, data, jnp.arange(win.warmup + win.horizon))
    scored = slice(win.warmup, None)
    return tuple(jnp.swapaxes(a[scored], 0, 1) for a in (pos, quat, vel))


def residuals(pred: tuple, win: Windows) -> jax.Array:
    """Per-sample signed errors (S, H, 9): position [m], velocity [m/s], attitude [rad] (3 each).

    The attitude part is twice the vector part of the rotation from the logged to the predicted
    attitude: its norm is the chord 2 sin(angle / 2), the angle itself to 0.1 % below 5 deg.
    """
    pos, quat, vel = pred
    target = slice(win.warmup + 1, None)
    q_log = win.quat[:, target]
    dq = quat_multiply(q_log * jnp.array([-1.0, -1.0, -1.0, 1.0], q_log.dtype), quat)
    att = 2.0 * dq[..., :3] * jnp.sign(dq[..., 3:4])
    return jnp.concatenate([pos - win.pos[:, target], vel - win.vel[:, target], att], axis=-1)


def errors(res: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Squared errors (S, H) of `residuals`: position [m^2], velocity [(m/s)^2], attitude [rad^2]."""
    sq = res * res
    return jnp.sum(sq[..., 0:3], -1), jnp.sum(sq[..., 3:6], -1), jnp.sum(sq[..., 6:9], -1)


def _summary(err: tuple[jax.Array, ...]) -> PredictionError:
    pos, vel, att = (np.asarray(e, np.float64) for e in err)
    rms = lambda a: float(np.sqrt(np.mean(a)))
    return PredictionError(pos=rms(pos), vel=rms(vel), att=float(np.degrees(rms(att))),
                           pos_final=rms(pos[:, -1]), n_windows=pos.shape[0])  # fmt: skip


def fit(log: FlightLog, start: DroneFile, config: FitConfig | None = None, verbose: bool = False) -> FitResult:
    """Fit the `FIT_FIELDS` of `start.dynamics` to `log`, starting from the model `start`.

    Needs `optax` (the `train` extra). The last `config.held_out` of the log is not fitted on;
    the prediction error there is the validation figure.
    """
    import optax

    cfg = config or FitConfig()
    t0 = time.perf_counter()
    dynamics, fields = start.dynamics, FIT_FIELDS[start.dynamics]
    n_sub = cfg.sim_freq / log.rate
    if abs(n_sub - round(n_sub)) > 1e-3 or round(n_sub) < 1:
        raise ValueError(f"sim_freq={cfg.sim_freq} Hz must be a multiple of the log rate {log.rate:.3f} Hz")
    n_sub = round(n_sub)
    has_hidden = dynamics != Dynamics.so_rpy  # rotor speeds or the thrust lag
    warmup = round(cfg.warmup * log.rate) if has_hidden else 0
    horizon_s = HORIZONS[dynamics] if cfg.horizon is None else cfg.horizon
    horizon, stride = max(1, round(horizon_s * log.rate)), max(1, round(cfg.stride * log.rate))
    split = round(len(log) * (1.0 - cfg.held_out))
    smooth = round(cfg.smooth * log.rate)
    train = make_windows(log, 0, split, warmup, horizon, stride, smooth, has_hidden)
    test = make_windows(log, split, len(log), warmup, horizon, stride, smooth, has_hidden)

    base = params_from_table(start.table, 1, 1)
    f32 = base.mass.dtype
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    control = Control.rotor_vel if dynamics == Dynamics.first_principles else Control.attitude

    masks = {name: jnp.asarray(fit_mask(dynamics, name, getattr(base, name).shape), f32) for name in fields}

    def params_of(theta: dict[str, jax.Array]) -> SimParams:
        changes = {}
        for name, t in theta.items():
            nominal, t = getattr(base, name), t * masks[name]
            changes[name] = nominal + hover * t if name in ADDITIVE_FIELDS else nominal * jnp.exp(t)
        return derive_params(base.replace(**changes))

    def make_predict(win: Windows):  # noqa: ANN202
        sim = model_sim(start.base, dynamics, win.pos.shape[0], cfg.sim_freq)
        step, data = sim.build_step_fn(), sim.data
        n = win.pos.shape[0]

        def predict(theta: dict[str, jax.Array]) -> tuple[jax.Array, ...]:
            params = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape[1:])), params_of(theta))
            return residuals(rollout(step, data, params, win, n_sub, control), win)

        return predict

    predict_train, predict_test = make_predict(train), make_predict(test)

    scale = jnp.repeat(jnp.array([cfg.pos_scale, cfg.vel_scale, cfg.att_scale]), 3)

    def weighted(theta: dict[str, jax.Array]) -> jax.Array:  # (S * H * 9,) residuals in loss units
        res = predict_train(theta) / scale
        return res.reshape(-1) / np.sqrt(res.shape[0] * res.shape[1])

    def loss_fn(theta: dict[str, jax.Array]) -> jax.Array:
        return jnp.sum(weighted(theta) ** 2)

    theta = {name: jnp.zeros_like(getattr(base, name)) for name in fields}
    opt = optax.adam(optax.cosine_decay_schedule(cfg.learning_rate, max(cfg.iterations, 1), alpha=0.01))
    opt_state = opt.init(theta)

    @jax.jit
    def update(theta: dict, opt_state: optax.OptState) -> tuple:
        value, grad = jax.value_and_grad(loss_fn)(theta)
        updates, opt_state = opt.update(grad, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, value

    theta0 = theta
    history = []
    for i in range(cfg.iterations):
        theta, opt_state, value = update(theta, opt_state)
        history.append(float(value))
        if not np.isfinite(history[-1]):
            raise FloatingPointError(f"the fit diverged at iteration {i} (loss {history[-1]}); lower learning_rate")
        if verbose and i % 50 == 0:
            print(f"adam {i:4d}: loss {history[-1]:.5g}")
    theta, refined = _gauss_newton(weighted, theta, cfg.refine, verbose)
    history += refined

    evaluate = jax.jit(lambda th: (errors(predict_train(th)), errors(predict_test(th))))
    (tr0, te0), (tr1, te1) = evaluate(theta0), evaluate(theta)
    keys = _table_keys(fields)
    initial, fitted_all = params_to_table(params_of(theta0)), params_to_table(params_of(theta))
    fitted_table = start.table | {k: fitted_all[k] for k in keys}
    drone = dataclasses.replace(start, table=fitted_table)
    return FitResult(
        drone=drone, initial={k: initial[k] for k in keys}, fitted={k: fitted_all[k] for k in keys},
        train_error=(_summary(tr0), _summary(tr1)), held_out_error=(_summary(te0), _summary(te1)),
        loss=np.asarray(history), seconds=time.perf_counter() - t0,
    )  # fmt: skip


#: Relative singular-value cutoff of the Levenberg-Marquardt solve on unit-column Jacobians: well
#: above float32 rounding of the rollout's derivatives, well below the weakest identifiable
#: direction (the yaw triple of the so_rpy family, 1e-2).
_RCOND = 1e-5


def _gauss_newton(weighted, theta: dict, iterations: int, verbose: bool) -> tuple[dict, list[float]]:  # noqa: ANN001
    """Levenberg-Marquardt on the residual vector `weighted(theta)`; the Jacobian comes from forward mode.

    With a dozen parameters the Jacobian costs a dozen tangents of one rollout, and each step
    solves the damped normal equations exactly: where Adam crawls along an ill-conditioned
    valley (the joint scale of rpy_coef, rpy_rate_coef and rpy_cmd_coef), this lands in a few steps.
    """
    from jax.flatten_util import ravel_pytree

    flat, unravel = ravel_pytree(theta)
    fun = jax.jit(lambda x: weighted(unravel(x)))
    jac = jax.jit(jax.jacfwd(lambda x: weighted(unravel(x))))
    res = fun(flat)
    loss, damping, history = float(res @ res), 1e-3, []
    for i in range(iterations):
        j = jac(flat)
        norms = jnp.linalg.norm(j, axis=0)
        # The step is solved for the parameters scaled to unit Jacobian columns (Marquardt's
        # scaling): least squares on [J D^-1; sqrt(damping) I], D = diag(|J_i|), by SVD, not the
        # squared-conditioned normal equations (float32). The column norms span two orders of
        # magnitude (first_principles: thrust k2 45, vertical drag 0.4), and lstsq's default
        # cutoff, eps * (number of residuals) = 2 % of the largest singular value, dropped the
        # drag's direction from every unscaled step: the fit stopped with the vertical drag 30 %
        # off. Scaled, the singular values lie between 0.6 and 1.4 there (0.009 to 1.4 for
        # so_rpy_rotor_drag, whose yaw triple scales together); below `_RCOND` they are float32
        # noise. Structurally zero entries (no effect on the residuals) take no step.
        d = jnp.where(norms > 0, norms, 1.0)
        reg = jnp.diag(jnp.sqrt(damping) * (norms > 0) + (norms == 0))
        a, b = jnp.concatenate([j / d, reg]), jnp.concatenate([-res, jnp.zeros_like(flat)])
        step = jnp.linalg.lstsq(a, b, rcond=_RCOND)[0] / d
        new_res = fun(flat + step)
        new_loss = float(new_res @ new_res)
        if np.isfinite(new_loss) and new_loss < loss:
            flat, res, loss, damping = flat + step, new_res, new_loss, damping / 3
        else:
            damping *= 4
        history.append(loss)
        if verbose:
            print(f"gauss-newton {i:3d}: loss {loss:.5g} (damping {damping:.1e})")
    return unravel(flat), history


def _table_keys(fields: tuple[str, ...]) -> list[str]:
    """drones.toml keys of SimParams fields."""
    return [FIELD_SOURCES[f] for f in fields]
