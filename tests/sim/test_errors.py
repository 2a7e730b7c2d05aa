"""Bad input fails loudly with a ValueError/ConfigError that names the argument and what was expected."""

from __future__ import annotations

import numpy as np
import pytest

from sim import ConfigError, Control, Dynamics, Integrator, Sim


@pytest.fixture(scope="module")
def sim() -> Sim:
    return Sim(n_worlds=2, n_drones=1, control="attitude")


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_enums_are_strings_and_accept_plain_strings():
    assert Dynamics("so_rpy") is Dynamics.so_rpy and Dynamics.so_rpy == "so_rpy"
    assert Control("state") is Control.state and Integrator.rk4 == "rk4"
    assert Sim(dynamics="so_rpy", control="attitude", integrator="rk4").integrator is Integrator.rk4


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"drone": "cf9_unknown"}, r"drone='cf9_unknown'.*cf2x_L250"),
        ({"n_worlds": 0}, r"n_worlds must be an integer >= 1, got 0"),
        ({"n_worlds": 2.5}, r"n_worlds"),
        ({"n_drones": 0}, r"n_drones must be an integer >= 1"),
        ({"n_drones": -3}, r"n_drones"),
        ({"freq": 0}, r"freq must be a positive integer"),
        ({"freq": -500}, r"freq"),
        ({"state_freq": 0}, r"state_freq"),
        ({"attitude_freq": 1000}, r"attitude_freq=1000 Hz must not exceed freq=500 Hz"),
        ({"state_freq": 600}, r"state_freq=600 Hz must not exceed freq"),
        ({"force_torque_freq": 300}, r"force_torque_freq=300 Hz must divide freq=500 Hz"),
        ({"state_freq": 30}, r"state_freq=30 Hz must divide"),
        ({"dynamics": "so_rpq"}, r"dynamics='so_rpq'.*first_principles"),
        ({"control": "thrust"}, r"control='thrust'.*attitude"),
        ({"integrator": "rk45"}, r"integrator='rk45'.*rk4"),
        ({"freq": 20_000, "state_freq": 100, "attitude_freq": 500, "force_torque_freq": 500}, r"float64"),
        ({"control": "rotor_vel", "dynamics": "so_rpy"}, r"control='rotor_vel' needs dynamics='first_principles'"),
        ({"device": "tpu"}, r"device='tpu'"),
        ({"rng_key": "zero"}, r"rng_key"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Sim(**kwargs)


@pytest.mark.parametrize("shape", [(2, 1), (2, 1, 3), (1, 1, 4), (2, 2, 4), (4,)])
def test_command_of_wrong_shape(sim, shape):
    with pytest.raises(ValueError, match=r"cmd for attitude_control must have shape \(2, 1, 4\)"):
        sim.attitude_control(np.zeros(shape))


def test_command_that_is_not_numeric(sim):
    with pytest.raises(ValueError, match="numeric"):
        sim.attitude_control(np.full((2, 1, 4), "a"))


@pytest.mark.parametrize("mode", ["state", "force_torque", "rotor_vel"])
def test_command_for_another_control_mode(sim, mode):
    size = 13 if mode == "state" else 4
    with pytest.raises(ConfigError, match=rf"{mode}_control\(\) needs control='{mode}'.*attitude_control\(\)"):
        getattr(sim, f"{mode}_control")(np.zeros((2, 1, size)))


@pytest.mark.parametrize("mask", [np.ones(3, bool), np.ones((2, 1), bool), np.ones(2, int), [True]])
def test_mask_of_wrong_shape_or_dtype(sim, mask):
    with pytest.raises(ValueError, match=r"mask must be a bool array of shape \(2,\)"):
        sim.reset(mask)


@pytest.mark.parametrize("n", [0, -1, 1.5, True, "3"])
def test_step_needs_a_positive_integer(sim, n):
    with pytest.raises(ValueError, match=r"n_steps must be an integer >= 1"):
        sim.step(n)


def test_seed_needs_an_integer(sim):
    with pytest.raises(ValueError, match="seed must be an integer"):
        sim.seed(1.5)


def test_closed_sim_refuses_to_step():
    sim = Sim()
    sim.close()
    with pytest.raises(RuntimeError, match="closed"):
        sim.step()


def test_bad_randomization_ranges():
    from sim.disturbance import make_disturbance_stage
    from sim.randomize import randomize_initial_state, randomize_mass

    with pytest.raises(ValueError, match="randomize_mass.*low <= high"):
        randomize_mass(1.2, 0.8)
    with pytest.raises(ValueError, match="positive"):
        randomize_mass(0.0, 1.0)
    with pytest.raises(ValueError, match="angle must be >= 0"):
        randomize_initial_state(angle=-0.1)
    with pytest.raises(ValueError, match="force_std"):
        make_disturbance_stage(-1.0)
