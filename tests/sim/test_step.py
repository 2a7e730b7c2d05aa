"""The compiled step: transforms agree, masked resets, determinism, world isolation, every config."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DYNAMICS

from sim import ConfigError, Sim
from sim.disturbance import make_disturbance_stage
from sim.randomize import randomize_inertia, randomize_initial_state, randomize_mass, randomize_motor_coef

CONTROLS = ("state", "body_rate", "attitude", "force_torque", "rotor_vel")
INTEGRATORS = ("euler", "symplectic_euler", "rk4")
TRANSFORM_RTOL = 1e-5


def hover_cmd(sim: Sim) -> np.ndarray:
    """A command of the sim's control mode that holds roughly a hover at 1 m, distinct per world."""
    w, d = sim.n_worlds, sim.n_drones
    k = np.broadcast_to(np.arange(w, dtype=np.float32)[:, None, None], (w, d, 1))
    mass = float(sim.data.params.mass[0, 0, 0])
    if sim.control == "state":
        cmd = np.zeros((w, d, 13), np.float32)
        cmd[..., 2:3] = 1.0 + 0.1 * k
        return cmd
    if sim.control == "attitude":
        return np.concatenate([0.05 * k, -0.03 * k, 0.1 * k, np.full((w, d, 1), 1.2 * mass * 9.81)], -1).astype(
            np.float32
        )
    if sim.control == "body_rate":
        return np.concatenate([0.2 * k, -0.1 * k, 0.3 * k, np.full((w, d, 1), 1.2 * mass * 9.81)], -1).astype(
            np.float32
        )
    if sim.control == "force_torque":
        return np.concatenate([np.full((w, d, 1), 1.2 * mass * 9.81), 1e-6 * k, -1e-6 * k, 1e-6 * k], -1).astype(
            np.float32
        )
    return np.full((w, d, 4), 20000.0, np.float32) + 100.0 * k


def command(sim: Sim, cmd: np.ndarray) -> None:
    getattr(sim, f"{sim.control.value}_control")(cmd)


def airborne_sim(**kwargs) -> Sim:
    sim = Sim(**kwargs)
    s = sim.data.states
    sim.data = sim.data.replace(states=s.replace(pos=s.pos.at[..., 2].add(0.5)))
    command(sim, hover_cmd(sim))
    return sim


def assert_trees_close(a, b, rtol: float = TRANSFORM_RTOL, atol: float = 1e-6) -> None:
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def run_jit(step, data, n):
    return step(data, n)


def run_eager(step, data, n):
    with jax.disable_jit():
        return step(data, n)


def run_vmap(step, data, n):
    """Stack two copies of the data on a new leading axis, step them under vmap, return the first."""
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), data)
    out = jax.vmap(lambda d: step(d, n))(stacked)
    return jax.tree.map(lambda x: x[0], out)


@pytest.mark.parametrize("transform", [run_eager, run_vmap], ids=["eager", "vmap"])
@pytest.mark.parametrize("control,dynamics", [("state", "first_principles"), ("attitude", "so_rpy_rotor_drag")])
def test_transforms_agree_with_jit(transform, control, dynamics):
    sim = airborne_sim(n_worlds=2, n_drones=2, control=control, dynamics=dynamics, integrator="rk4")
    step = sim.build_step_fn()
    n = 6  # spans two ticks (sim steps 0 and 5) of the 100 Hz state controller
    expected = run_jit(step, sim.data, n)
    assert_trees_close(transform(step, sim.data, n), expected)
    assert not np.allclose(expected.states.pos, sim.data.states.pos)


def test_step_n_equals_n_single_steps():
    a = airborne_sim(n_worlds=2, control="state")
    b = airborne_sim(n_worlds=2, control="state")
    a.step(10)
    for _ in range(10):
        b.step(1)
    assert_trees_close(a.data, b.data)


def stepped_sim(**kwargs) -> Sim:
    sim = airborne_sim(n_worlds=4, control="attitude", **kwargs)
    sim.step(20)
    return sim


def test_masked_reset_touches_only_masked_worlds():
    sim = stepped_sim()
    sim.reset_pipeline["randomize_mass"] = randomize_mass(0.8, 1.2)
    sim.reset_pipeline["randomize_initial_state"] = randomize_initial_state(0.1, 0.1, 0.1, 0.1)
    sim.build_reset_fn()
    before = sim.data
    mask = np.array([True, False, True, False])
    sim.reset(mask)
    after = sim.data
    for x, y, path in zip(
        jax.tree.leaves(before), jax.tree.leaves(after), jax.tree_util.tree_leaves_with_path(after), strict=True
    ):
        if x.ndim == 0 or jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            continue
        np.testing.assert_array_equal(np.asarray(x)[~mask], np.asarray(y)[~mask], err_msg=str(path[0]))
    np.testing.assert_array_equal(after.core.steps[mask], 0)
    nominal = float(sim.default_data.params.mass[0, 0, 0])
    assert np.all(np.abs(np.asarray(after.params.mass)[mask] / nominal - 1.0) <= 0.2 + 1e-6)
    assert not np.allclose(np.asarray(after.params.mass)[mask], nominal)
    np.testing.assert_array_equal(after.controls.attitude.steps[mask], -1)


def randomized_rollout(seed: int) -> jax.Array:
    sim = Sim(n_worlds=3, control="attitude", rng_key=seed)
    sim.reset_pipeline.update(
        mass=randomize_mass(), inertia=randomize_inertia(), motor=randomize_motor_coef(),
        init=randomize_initial_state(0.2, 0.2, 0.2, 0.5),
    )  # fmt: skip
    sim.build_reset_fn()
    sim.step_pipeline = {"disturbance": make_disturbance_stage(0.005, 1e-6), **sim.step_pipeline}
    sim.build_step_fn()
    trajectory = []
    for _ in range(3):
        sim.reset()
        command(sim, hover_cmd(sim))
        sim.step(10)
        trajectory.append(sim.data.states.pos)
    return jnp.stack(trajectory)


def test_same_seed_same_rollout_different_seed_differs():
    a, b, c = randomized_rollout(1), randomized_rollout(1), randomized_rollout(2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a[0], a[1])  # every reset draws fresh values


def test_seed_restarts_the_random_stream():
    sim = Sim(n_worlds=2, rng_key=3)
    sim.reset_pipeline["init"] = randomize_initial_state(pos_offset=0.5)
    sim.build_reset_fn()
    sim.reset()
    first = sim.data.states.pos
    sim.reset()
    assert not np.allclose(first, sim.data.states.pos)
    sim.seed(3)
    sim.reset()
    np.testing.assert_array_equal(first, sim.data.states.pos)


@pytest.mark.parametrize("control", ["state", "attitude", "rotor_vel"])
def test_nan_command_in_one_world_changes_no_other_world(control):
    ref = airborne_sim(n_worlds=3, control=control)
    bad = airborne_sim(n_worlds=3, control=control)
    cmd = hover_cmd(bad)
    cmd[1] = np.nan
    command(bad, cmd)
    ref.step(15)
    bad.step(15)
    assert not bool(jnp.all(jnp.isfinite(bad.data.states.pos[1])))  # the NaN did reach world 1
    for x, y in zip(jax.tree.leaves(ref.data), jax.tree.leaves(bad.data), strict=True):
        if x.ndim > 0 and x.shape[0] == 3:
            np.testing.assert_array_equal(np.asarray(x)[[0, 2]], np.asarray(y)[[0, 2]])


VALID_PAIRS = [
    (dyn, ctrl, integ)
    for dyn, ctrl, integ in itertools.product(DYNAMICS, CONTROLS, INTEGRATORS)
    if dyn == "first_principles" or ctrl in ("state", "attitude")
]


@pytest.mark.parametrize("dynamics,control,integrator", VALID_PAIRS)
def test_every_configuration_steps_finitely(dynamics, control, integrator):
    sim = airborne_sim(n_worlds=2, n_drones=2, dynamics=dynamics, control=control, integrator=integrator)
    sim.step(10)
    for leaf in jax.tree.leaves(sim.data):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert bool(jnp.all(jnp.isfinite(leaf)))
    assert bool(jnp.any(sim.data.states.pos != sim.default_data.states.pos))


@pytest.mark.parametrize("dynamics", DYNAMICS[1:])
@pytest.mark.parametrize("control", ["body_rate", "force_torque", "rotor_vel"])
def test_rotor_level_control_needs_first_principles(dynamics, control):
    with pytest.raises(ConfigError, match="first_principles"):
        Sim(dynamics=dynamics, control=control)
