"""System identification: log schema, drone files, and fits that recover known parameters."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import Dynamics
from sim.drone_file import load_drone_file, make_sim, shipped_drone, write_drone_file
from sim.params import make_params
from sim.sysid import FitConfig, fit, load_log, make_log, save_log
from sim.sysid.log import body_rates_from_quat
from sim.sysid.synthetic import (
    BOX_PLAN,
    DEFAULT_PLANS,
    FlightPlan,
    SensorNoise,
    fly,
    perturb,
    recovery_errors,
    reference,
    waypoints,
)


def _log(n: int = 50, rate: float = 100.0):
    t = np.arange(n) / rate
    quat = np.zeros((n, 4))
    quat[:, 2], quat[:, 3] = np.sin(0.25 * t), np.cos(0.25 * t)  # yawing at 0.5 rad/s
    return make_log(time=t, pos=np.ones((n, 3)), quat=quat, vel=np.zeros((n, 3)), cmd=np.ones((n, 4)))


@pytest.mark.unit
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_log_round_trip(tmp_path, suffix):
    log = _log()
    back = load_log(save_log(tmp_path / f"log{suffix}", log))
    for key in ("time", "pos", "quat", "vel", "cmd", "ang_vel"):
        np.testing.assert_allclose(getattr(back, key), getattr(log, key), rtol=1e-6, atol=1e-9)


@pytest.mark.unit
def test_body_rates_estimated_from_quaternions():
    np.testing.assert_allclose(_log().ang_vel, np.tile([0.0, 0.0, 0.5], (50, 1)), atol=1e-6)
    t = np.arange(4) * 0.01
    flipped = _log(4).quat * np.array([[1], [-1], [1], [-1]])  # q and -q are the same attitude
    np.testing.assert_allclose(body_rates_from_quat(flipped, t), np.tile([0.0, 0.0, 0.5], (4, 1)), atol=1e-6)


@pytest.mark.unit
def test_bad_logs_name_the_field(tmp_path):
    log = _log()
    with pytest.raises(ValueError, match="'pos' must have shape"):
        make_log(time=log.time, pos=log.pos[:, :2], quat=log.quat, vel=log.vel, cmd=log.cmd)
    with pytest.raises(ValueError, match="'time' must increase by a constant step"):
        make_log(time=log.time**2, pos=log.pos, quat=log.quat, vel=log.vel, cmd=log.cmd)
    with pytest.raises(ValueError, match="'vel' holds NaN"):
        make_log(time=log.time, pos=log.pos, quat=log.quat, vel=log.vel * np.nan, cmd=log.cmd)
    with pytest.raises(ValueError, match="'quat' must hold unit quaternions"):
        make_log(time=log.time, pos=log.pos, quat=2 * log.quat, vel=log.vel, cmd=log.cmd)
    np.savez(tmp_path / "partial.npz", time=log.time, pos=log.pos)
    with pytest.raises(ValueError, match=r"lacks the field\(s\) \['quat', 'vel', 'cmd'\]"):
        load_log(tmp_path / "partial.npz")


@pytest.mark.unit
@pytest.mark.parametrize("dynamics", ["so_rpy", "first_principles"])
def test_drone_file_round_trip_gives_the_shipped_params(tmp_path, dynamics):
    path = write_drone_file(tmp_path / "d.toml", shipped_drone("cf2x_L250", dynamics, name="copy"), "a copy")
    drone = load_drone_file(path)
    assert (drone.name, drone.base, drone.dynamics.value) == ("copy", "cf2x_L250", dynamics)
    sim = make_sim(path, n_worlds=2)
    for a, b in zip(jax_leaves(sim.data.params), jax_leaves(make_params("cf2x_L250", dynamics, 2, 1)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    with pytest.raises(TypeError, match="'dynamics' from the drone file"):
        make_sim(path, dynamics="so_rpy")


def jax_leaves(tree):
    import jax

    return [np.asarray(x) for x in jax.tree.leaves(tree)]


@pytest.mark.unit
def test_bad_drone_files_raise(tmp_path):
    (tmp_path / "two.toml").write_text('[drone.a]\nbase = "cf2x_L250"\n[drone.b]\nbase = "cf2x_L250"\n')
    with pytest.raises(ValueError, match=r"exactly one \[drone.<name>\]"):
        load_drone_file(tmp_path / "two.toml")
    (tmp_path / "base.toml").write_text('[drone.a]\nbase = "nope"\n[drone.a.so_rpy]\nthrust_gain = 1.0\n')
    with pytest.raises(ValueError, match="base: drone='nope' is unknown"):
        load_drone_file(tmp_path / "base.toml")
    with pytest.raises(ValueError, match="does not exist"):
        load_drone_file(tmp_path / "missing.toml")


@pytest.mark.unit
def test_flight_plan_glides_through_passes_and_climbs():
    plan = FlightPlan()
    points, legs = waypoints(60.0, plan, seed=0)
    t = np.arange(0.0, 60.0, 0.002)
    ref = reference(t, points, legs)
    half = plan.pass_length / 2
    assert np.abs(ref[:, 0]).max() == pytest.approx(half) and np.abs(ref[:, 1]).max() == pytest.approx(half)
    assert (ref[:, 2].min(), ref[:, 2].max()) == (pytest.approx(plan.z_low), pytest.approx(plan.z_high))
    speed = np.linalg.norm(ref[:, 3:6], axis=1).max()
    assert speed >= np.pi / 2 * plan.pass_length / plan.hold * 0.99
    # the velocity feed-forward is the derivative of the glide, continuous across the legs
    np.testing.assert_allclose(np.gradient(ref[:, :3], t, axis=0)[1:-1], ref[1:-1, 3:6], atol=2e-3)
    with pytest.raises(ValueError, match="shorter than"):
        reference(np.arange(0.0, 100.0, 0.01), points, legs)


@pytest.mark.unit
def test_each_model_flies_its_identification_plan_by_default():
    assert set(DEFAULT_PLANS) == set(Dynamics)
    assert DEFAULT_PLANS[Dynamics.so_rpy] == BOX_PLAN and DEFAULT_PLANS[Dynamics.first_principles] == FlightPlan()
    points, legs = waypoints(30.0, BOX_PLAN, seed=0)
    assert np.abs(points[:, :2]).max() <= BOX_PLAN.box and (legs == BOX_PLAN.hold).all()
    fast = FlightPlan(climb_hold=1.5, descent_hold=1.2)  # legs shorter than `hold` still cover the flight
    points, legs = waypoints(60.0, fast, seed=0)
    assert legs.sum() > 60.0 and set(legs) == {fast.hold, 1.5, 1.2}
    with pytest.raises(ValueError, match="cycle must be a non-empty tuple of legs"):
        FlightPlan(cycle=("box", "loop"))


@pytest.mark.unit
def test_perturb_holds_the_linear_curve_terms_the_fit_holds():
    start = shipped_drone("cf2x_L250", "first_principles")
    truth = perturb(start, seed=1)
    for key in ("thrust_coef", "torque_coef"):
        assert truth.table[key][:2] == start.table[key][:2]  # k0, k1 (c0, c1): sim.sysid.fit.FIT_MASKS
        assert truth.table[key][2] != start.table[key][2]
    k2_true, k2_start = truth.table["thrust_coef"][2], start.table["thrust_coef"][2]
    assert recovery_errors(truth, start.table)["thrust_coef"] == pytest.approx(abs(k2_start / k2_true - 1))


@pytest.mark.unit
def test_levenberg_marquardt_steps_along_weak_columns_of_a_tall_jacobian():
    """A parameter whose Jacobian column is 0.5 % of the largest still moves (the vertical drag's case).

    With 200,000 residuals, lstsq's default cutoff (float32 eps times the number of rows, 2.4 %)
    would drop that direction from an unscaled step and leave the parameter at its start.
    """
    import jax.numpy as jnp

    from sim.sysid.fit import _gauss_newton

    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.normal(size=(200_000, 2)) * [1.0, 0.005] / np.sqrt(200_000), jnp.float32)
    truth = jnp.array([0.3, -0.2], jnp.float32)
    theta, loss = _gauss_newton(lambda th: a @ (th["x"] - truth), {"x": jnp.zeros(2, jnp.float32)}, 3, False)
    np.testing.assert_allclose(theta["x"], truth, rtol=1e-3)
    assert loss[-1] < 1e-6 * float(jnp.sum((a @ truth) ** 2))


@pytest.mark.unit
def test_start_states_are_smoothed_without_bias_and_across_quaternion_sign_flips():
    """`smooth_states` keeps a cubic motion exact, shrinks white noise to 0.45 (11 samples), aligns q and -q."""
    from sim.sysid.fit import smooth_states

    n, rate = 400, 100.0
    t = np.arange(n) / rate
    yaw = 0.4 * t + 0.3 * t**2 - 0.1 * t**3  # a cubic in time: the local cubic fit is exact for it
    quat = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)
    pos = np.stack([t, t**2, t**3], axis=-1)
    clean = make_log(time=t, pos=pos, quat=quat, vel=np.zeros((n, 3)), cmd=np.ones((n, 4)))
    s_pos, s_quat, _, _ = smooth_states(clean, 11)
    np.testing.assert_allclose(s_pos, pos, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(s_quat * quat, -1)), 1.0, atol=1e-6)  # the cubic yaw up to O(rate^-4)

    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.003, n)
    flips = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]  # a log may hold q or -q at any sample
    noisy_quat = flips * np.stack([np.zeros(n), np.zeros(n), np.sin((yaw + noise) / 2), np.cos((yaw + noise) / 2)], -1)
    noisy = make_log(time=t, pos=pos, quat=noisy_quat, vel=np.zeros((n, 3)), cmd=np.ones((n, 4)))
    s_quat = smooth_states(noisy, 11)[1]
    np.testing.assert_allclose(np.linalg.norm(s_quat, axis=-1), 1.0, atol=1e-12)
    err = 2.0 * np.arccos(np.clip(np.abs(np.sum(s_quat * quat, -1)), 0.0, 1.0))
    assert np.sqrt(np.mean(err**2)) < 0.55 * 0.003
    assert smooth_states(noisy, 4)[1] is noisy.quat  # no smoothing: the raw samples

    # Velocities stay raw unless asked (so_rpy's have kinks), and are fitted like positions when asked.
    vel = np.stack([t, t**2, t**3], axis=-1)
    noisy_vel = make_log(time=t, pos=pos, quat=quat, vel=vel + rng.normal(0.0, 0.01, (n, 3)), cmd=np.ones((n, 4)))
    assert smooth_states(noisy_vel, 11)[2] is noisy_vel.vel
    s_vel = smooth_states(noisy_vel, 11, velocity=True)[2]
    assert np.sqrt(np.mean((s_vel - vel) ** 2)) < 0.55 * 0.01
    with pytest.raises(ValueError, match="smooth"):
        smooth_states(noisy, n + 1)


def _replay(sim, log, start: int, n: int) -> np.ndarray:
    """Positions (n, 3) of `sim` fed the logged attitude commands from the logged state at `start`."""
    s = sim.data.states
    states = s.replace(
        pos=s.pos.at[0, 0].set(log.pos[start]),
        quat=s.quat.at[0, 0].set(log.quat[start]),
        vel=s.vel.at[0, 0].set(log.vel[start]),
        ang_vel=s.ang_vel.at[0, 0].set(log.ang_vel[start]),
    )
    sim.data = sim.data.replace(states=states)
    out = []
    for k in range(start, start + n):
        sim.attitude_control(log.cmd[k].reshape(1, 1, 4))
        sim.step(sim.freq // 100)
        out.append(np.asarray(sim.data.states.pos[0, 0]))
    return np.array(out)


@pytest.mark.integration
def test_so_rpy_fit_recovers_a_noise_free_model_and_its_file_flies_it(tmp_path):
    start = shipped_drone("cf2x_L250", "so_rpy", name="fit")
    truth = perturb(start, seed=1)
    clean = fly(truth, duration=8.0, log_freq=100, seed=2, noise=SensorNoise(0.0, 0.0, 0.0, 0.0))
    result = fit(clean, start, FitConfig(iterations=30, refine=8, stride=0.3))
    assert max(recovery_errors(truth, result.fitted).values()) < 0.005
    te0, te1 = result.held_out_error
    assert te1.att < te0.att / 20 and te1.pos_final < te0.pos_final / 20
    # The fitted file, flown by a plain Sim from a held-out state, follows the log; the start model does not.
    path = write_drone_file(tmp_path / "fit.toml", result.drone)
    kwargs = dict(control="attitude", attitude_freq=500)
    k0, n = int(0.8 * len(clean)), 50
    fitted = _replay(make_sim(path, **kwargs), clean, k0, n)
    nominal = _replay(make_sim(start, **kwargs), clean, k0, n)
    fitted_err = np.abs(fitted[-1] - clean.pos[k0 + n]).max()
    assert fitted_err < 1e-3
    assert fitted_err < np.abs(nominal[-1] - clean.pos[k0 + n]).max() / 10


@pytest.mark.slow
def test_so_rpy_fit_recovers_parameters_within_2_percent_from_a_noisy_log():
    start = shipped_drone("cf2x_L250", "so_rpy")
    truth = perturb(start, seed=1)
    result = fit(fly(truth, duration=30.0, log_freq=100, seed=2), start)
    assert max(recovery_errors(truth, result.fitted).values()) < 0.02  # 1.7 % (yaw): docs/simulator/sysid.md
    te0, te1 = result.held_out_error
    assert te1.att < te0.att / 5


@pytest.mark.slow
def test_so_rpy_rotor_drag_fit_recovers_drag_lag_and_attitude_within_2_percent():
    """The run of docs/simulator/sysid.md's table: 60 s of the full plan, every key within 2 % (1.4 %)."""
    start = shipped_drone("cf2x_L250", "so_rpy_rotor_drag")
    truth = perturb(start, seed=1)
    result = fit(fly(truth, duration=60.0, log_freq=100, seed=2), start)
    assert max(recovery_errors(truth, result.fitted).values()) < 0.02
    te0, te1 = result.held_out_error
    assert te1.pos_final < te0.pos_final / 4


@pytest.mark.slow
def test_first_principles_fit_recovers_thrust_torque_and_rotor_dynamics_within_2_percent():
    start = shipped_drone("cf2x_L250", "first_principles")
    truth = perturb(start, seed=1)
    log = fly(truth, duration=30.0, log_freq=500, seed=2)
    result = fit(log, start)
    errs = recovery_errors(truth, result.fitted)
    assert max(errs[k] for k in ("thrust_coef", "torque_coef", "rotor_dyn_rise", "rotor_dyn_fall")) < 0.02
    # k1 and c1 stay at the starting drone's values (sim.sysid.fit.FIT_MASKS)
    assert result.fitted["thrust_coef"][1] == pytest.approx(start.table["thrust_coef"][1])
    assert result.fitted["torque_coef"][1] == pytest.approx(start.table["torque_coef"][1])
    te0, te1 = result.held_out_error
    assert te1.pos_final < te0.pos_final / 5
