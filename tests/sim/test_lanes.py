"""`sim.lanes.lane_form`: the fused kernel's per-component form, derived from the array functions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fused import perturbed

from sim import Sim, dynamics, lanes
from sim.config import Integrator
from sim.control import mellinger
from sim.lanes import lane_form
from sim.models import dynamics_model
from sim.stages import integrate_step


def assert_tree_equal(a, b, rtol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=1e-9)


@pytest.mark.parametrize("name", ["first_principles", "so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag"])
def test_every_model_is_the_array_function_lane_by_lane(name):
    sim = Sim(n_worlds=5, dynamics=name, control="attitude")
    data = perturbed(sim)
    cmd = (
        jnp.full((5, 1, 4), 16000.0)
        if name == "first_principles"
        else jnp.tile(jnp.array([0.1, -0.2, 0.3, 0.4]), (5, 1, 1))
    )
    fn = getattr(dynamics, name)
    ref = fn(data.states, cmd, data.params)
    got = lanes.from_lanes(lane_form(fn)(lanes.to_lanes(data.states), lanes.split(cmd), lanes.to_lanes(data.params)))
    assert_tree_equal(got, ref)


@pytest.mark.parametrize("integrator", list(Integrator))
def test_integrators_on_lanes_match_the_array_step(integrator):
    """RK4's looped form (the kernel's) equals its unrolled form (the XLA step's) up to rounding."""
    sim = Sim(n_worlds=5, control="rotor_vel")
    data = perturbed(sim)
    cmd = jnp.full((5, 1, 4), 16000.0)
    model = dynamics_model("first_principles")
    ref = integrate_step(model, integrator, 0.002)(data.states, cmd, data.params)
    looped = lane_form(integrate_step(model, integrator, 0.002, loop=True))
    got = lanes.from_lanes(looped(lanes.to_lanes(data.states), lanes.split(cmd), lanes.to_lanes(data.params)))
    assert_tree_equal(got, ref, rtol=2e-6)
    assert not np.allclose(np.asarray(got.pos), np.asarray(data.states.pos))


def test_mellinger_laws_on_lanes_equal_their_array_form():
    sim = Sim(n_worlds=5, control="state")
    s = perturbed(sim).states
    gains = mellinger.load_mellinger_params(sim.drone)
    cmd = jnp.tile(jnp.array([1.0, -0.5, 1.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0]), (5, 1, 1))
    err = jnp.full((5, 1, 3), 0.01)
    split = lanes.split
    ref = mellinger.state2attitude(s.pos, s.quat, s.vel, cmd, err, params=gains, ctrl_freq=100)
    got = lane_form(mellinger.state2attitude)(split(s.pos), split(s.quat), split(s.vel), split(cmd), split(err),
                                              params=gains, ctrl_freq=100)  # fmt: skip
    assert_tree_equal([lanes.stack(x) for x in got], ref)
    rpyt = ref[0]
    w = jnp.full((5, 1, 3), 0.1)
    ref = mellinger.attitude2force_torque(s.quat, s.ang_vel, rpyt, err, w, w, 2 * w, params=gains, ctrl_freq=500)
    args = [split(x) for x in (s.quat, s.ang_vel, rpyt, err, w, w, 2 * w)]
    got = lane_form(mellinger.attitude2force_torque)(*args, params=gains, ctrl_freq=500)
    assert_tree_equal([lanes.stack(x) for x in got], ref)
    ft = ref[0]
    got = lane_form(mellinger.force_torque2rotor_vel)(split(ft), params=gains)
    assert_tree_equal(lanes.stack(got), mellinger.force_torque2rotor_vel(ft, params=gains))
    rate_cmd = jnp.tile(jnp.array([0.3, -0.2, 0.5, 0.4]), (5, 1, 1))
    got = lane_form(mellinger.body_rate2attitude)(split(s.quat), split(rate_cmd))
    assert_tree_equal([lanes.stack(x) for x in got], mellinger.body_rate2attitude(s.quat, rate_cmd))


def test_a_loop_in_an_array_function_becomes_a_loop_over_lanes():
    def decay(x):
        return jax.lax.fori_loop(0, 5, lambda i, v: 0.5 * v + i, x)

    x = jnp.arange(6.0).reshape(2, 3)
    got = lane_form(decay)(lanes.split(x))
    np.testing.assert_allclose(np.asarray(lanes.stack(got)), np.asarray(decay(x)))
    assert "scan" in str(jax.make_jaxpr(lambda v: lane_form(decay)(v))(lanes.split(x)))


def test_a_primitive_without_a_lane_rule_is_named():
    with pytest.raises(NotImplementedError, match="cumsum"):
        lane_form(lambda v: jnp.cumsum(v, axis=-1))(lanes.split(jnp.ones((2, 3))))
