"""Property-based checks of the simulator's invariants (hypothesis).

One configuration per test keeps a single compiled step; hypothesis varies commands, masks and seeds.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sim import Sim

W, D = 3, 2
SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def attitude_sim():
    return Sim(n_worlds=W, n_drones=D, control="attitude", dynamics="first_principles")


def _bounded_attitude(max_tilt=0.5):
    angles = arrays(np.float32, (W, D, 3), elements=st.floats(-max_tilt, max_tilt, width=32))
    thrust = arrays(np.float32, (W, D, 1), elements=st.floats(0.0, 0.5, width=32))
    return st.tuples(angles, thrust).map(lambda t: np.concatenate(t, axis=-1))


@SETTINGS
@given(cmd=_bounded_attitude())
def test_bounded_commands_keep_states_finite_and_quaternions_unit(attitude_sim, cmd):
    sim = attitude_sim
    sim.reset()
    sim.attitude_control(cmd)
    sim.step(200)
    s = sim.data.states
    for leaf in jax.tree.leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf)))
    norms = np.linalg.norm(np.asarray(s.quat), axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    assert np.all(np.asarray(s.pos[..., 2]) >= -0.001 - 1e-7)  # never below the floor clamp


@SETTINGS
@given(mask=arrays(bool, (W,)), cmd=_bounded_attitude())
def test_masked_reset_touches_only_masked_worlds(attitude_sim, mask, cmd):
    sim = attitude_sim
    sim.reset()
    sim.attitude_control(cmd)
    sim.step(30)
    snapshot = lambda d: jax.tree.map(np.asarray, (d.states, d.core.steps))  # noqa: E731
    before = snapshot(sim.data)
    sim.reset(mask)
    after, default = snapshot(sim.data), snapshot(sim.default_data)
    for b, a, d in zip(jax.tree.leaves(before[0]), jax.tree.leaves(after[0]), jax.tree.leaves(default[0]), strict=True):
        np.testing.assert_array_equal(a[~mask], b[~mask])
        np.testing.assert_array_equal(a[mask], d[mask])
    np.testing.assert_array_equal(after[1][~mask], before[1][~mask])
    assert np.all(after[1][mask] == 0)


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_randomized_rollout(seed):
    from sim.randomize import randomize_initial_state, randomize_mass

    def rollout():
        sim = Sim(n_worlds=W, n_drones=D, control="attitude", dynamics="so_rpy", rng_key=seed)
        sim.reset_pipeline["mass"] = randomize_mass(0.8, 1.2)
        sim.reset_pipeline["start"] = randomize_initial_state(pos_offset=0.3, vel=0.2, angle=0.1)
        sim.build_reset_fn()
        sim.reset()
        cmd = np.zeros((W, D, 4), np.float32)
        cmd[..., 3] = 0.33
        sim.attitude_control(cmd)
        sim.step(25)
        return jax.tree.map(np.asarray, (sim.data.states, sim.data.params.mass))

    a, b = rollout(), rollout()
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
