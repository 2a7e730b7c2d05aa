"""A task's visuals: pytrees that pass through jit, and a clear TypeError for what the recorder cannot draw."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crazyflow_envs.visuals import Arrows, Disk, Points, Polyline, check_visuals


def test_visuals_are_pytrees_with_static_drawing_settings():
    vis = {"pad": Disk(jnp.ones((3, 3)), radius=0.2), "gate": Polyline(jnp.zeros((3, 5, 3)), color=(1, 2, 3))}
    out = jax.jit(lambda v: jax.tree.map(lambda x: x[jnp.array([2])] + 1, v))(vis)
    assert out["pad"].radius == 0.2 and out["gate"].color == (1, 2, 3)
    np.testing.assert_array_equal(out["pad"].center, np.full((1, 3), 2.0))
    assert out["gate"].points.shape == (1, 5, 3)
    assert len(jax.tree.leaves(vis)) == 2  # radius and colour are not leaves


@pytest.mark.parametrize(
    ("visuals", "match"),
    [
        ([Points(np.zeros((1, 1, 3)))], "must return a dict"),
        ({"goal": np.zeros((1, 3))}, "'goal' must be a Points, Arrows, Disk or Polyline, got ndarray"),
        ({"reward": Points(np.zeros((1, 1, 3)))}, "names must be"),
        ({"drone_0": Arrows(np.zeros((1, 1, 3)))}, "names must be"),
        ({"": Points(np.zeros((1, 1, 3)))}, "names must be"),
    ],
)
def test_bad_visuals_name_the_hook(visuals, match):
    with pytest.raises(TypeError, match=match):
        check_visuals(visuals, "MyTask.visuals()")
    with pytest.raises(TypeError, match=r"MyTask\.visuals\(\)"):
        check_visuals(visuals, "MyTask.visuals()")
