"""`agents.jax_policy.init_networks`: the JAX agents' networks start orthogonal, as SB3's, in flax's layout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents.jax_policy import MLP, init_networks

NETS = {"actor": MLP((64, 32), 4, "tanh", 0.01), "critic": MLP((64, 32), 1, "tanh", 1.0)}
IN_DIM = 19


@pytest.fixture(scope="module")
def params() -> dict:
    return jax.jit(lambda k: init_networks(k, NETS, IN_DIM))(jax.random.key(0))


def test_layout_is_flax_init_so_apply_and_checkpoints_work(params: dict) -> None:
    x = jnp.ones((3, IN_DIM))
    for name, net in NETS.items():
        flax_tree = net.init(jax.random.key(1), x)
        assert jax.tree.structure(params[name]) == jax.tree.structure(flax_tree)
        for ours, theirs in zip(jax.tree.leaves(params[name]), jax.tree.leaves(flax_tree), strict=True):
            assert ours.shape == theirs.shape and ours.dtype == theirs.dtype
        assert net.apply(params[name], x).shape == (3, net.out_size)


@pytest.mark.parametrize("name", sorted(NETS))
def test_kernels_are_orthogonal_with_sb3_gains_and_biases_zero(params: dict, name: str) -> None:
    net, layers = NETS[name], params[name]["params"]
    gains = [np.sqrt(2.0)] * len(net.hidden) + [net.out_scale]
    for layer, gain in zip(layers, gains, strict=True):
        k = np.asarray(layers[layer]["kernel"], np.float64) / gain
        gram = k.T @ k if k.shape[0] >= k.shape[1] else k @ k.T  # orthonormal columns, or rows if wide
        np.testing.assert_allclose(gram, np.eye(len(gram)), atol=1e-5)
        assert not np.any(np.asarray(layers[layer]["bias"]))


def test_same_key_same_networks_and_every_kernel_its_own(params: dict) -> None:
    again = init_networks(jax.random.key(0), NETS, IN_DIM)
    other = init_networks(jax.random.key(2), NETS, IN_DIM)
    assert all(jnp.array_equal(a, b) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(again), strict=True))
    first = [params[n]["params"]["Dense_0"]["kernel"] for n in NETS]
    assert not jnp.allclose(first[0], first[1])  # same shape, separate numbers
    assert not jnp.allclose(first[0], other["actor"]["params"]["Dense_0"]["kernel"])
