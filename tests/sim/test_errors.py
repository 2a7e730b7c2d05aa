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


@pytest.mark.parametrize("n", [0, -1, 1.5, True, "3", 2**31, np.int64(2**40)])
def test_step_needs_a_positive_int32_count(sim, n):
    with pytest.raises(ValueError, match=r"n_steps must be an integer in \[1, 2147483647\]"):
        sim.step(n)


@pytest.mark.parametrize("seed", [1.5, -1, True, "3", np.float64(2.0)])
def test_seed_needs_a_non_negative_integer(sim, seed):
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        sim.seed(seed)


@pytest.mark.parametrize("key", [-1, -(2**70), 2.0])
def test_rng_key_needs_a_non_negative_integer(key):
    with pytest.raises(ConfigError, match="rng_key must be an integer >= 0"):
        Sim(rng_key=key)


def _key_data(s: Sim) -> np.ndarray:
    import jax

    return np.asarray(jax.random.key_data(s.data.core.rng_key))


def test_any_non_negative_int_seeds_and_different_seeds_differ():
    import jax

    seeds = [0, 5, 2**31, 2**32, 2**32 + 5, 2**63, 2**63 + 1, 2**64, 2**100, np.uint64(2**63)]
    keys = [_key_data(Sim(rng_key=s)) for s in seeds]
    assert len({k.tobytes() for k in keys}) == len(seeds) - 1  # np.uint64(2**63) is 2**63
    np.testing.assert_array_equal(keys[1], jax.random.key_data(jax.random.key(5)))  # small seeds unchanged
    s = Sim(rng_key=1)
    s.seed(2**63)
    np.testing.assert_array_equal(_key_data(s), keys[5])
    np.testing.assert_array_equal(np.asarray(jax.random.key_data(s.default_data.core.rng_key)), keys[5])


@pytest.mark.parametrize("name", ["n_worlds", "n_drones", "freq", "state_freq", "attitude_freq", "force_torque_freq"])
@pytest.mark.parametrize("kind", [np.int64, np.int32, np.uint16])
def test_numpy_integers_are_accepted(name, kind):
    value = {"n_worlds": 2, "n_drones": 2, "freq": 500, "state_freq": 100}.get(name, 500)
    s = Sim(**{name: kind(value)})
    assert getattr(s, name) == value and type(getattr(s, name)) is int
    s.step(np.int64(2))
    assert int(s.data.core.steps[0, 0]) == 2


def test_data_from_another_sim_is_refused_before_any_step():
    sim2 = Sim(n_worlds=2)
    with pytest.raises(ValueError, match=r"sim.data.*core.n_worlds=3, expected 2"):
        sim2.data = Sim(n_worlds=3).data
    sim2.step(1)  # unchanged and still usable
    sim2.reset()


@pytest.mark.parametrize(
    "change, match",
    [
        (
            lambda d: d.replace(states=d.states.replace(pos=d.states.pos[..., :2])),
            r"sim.data.states.pos must have shape \(2, 1, 3\)",
        ),
        (
            lambda d: d.replace(states=d.states.replace(vel=d.states.vel.astype(np.int32))),
            r"sim.data.states.vel .*dtype float32.*int32",
        ),
        (lambda d: d.replace(states=d.states.replace(crashed=np.zeros((2, 1), bool))), r"states.crashed unexpected"),
        (lambda d: d.states, r"structure of the sim's data"),
    ],
)
def test_data_setter_checks_structure_shapes_and_dtypes(change, match):
    s = Sim(n_worlds=2)
    before = s.data
    with pytest.raises(ValueError, match=match):
        s.data = change(before)
    assert s.data is before


def test_data_setter_takes_data_of_the_right_shape():
    s = Sim(n_worlds=2)
    d = s.data
    s.data = d.replace(states=d.states.replace(pos=d.states.pos.at[..., 2].set(1.0)))
    s.step(1)
    assert np.all(np.asarray(s.data.states.pos[..., 2]) > 0.99)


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
