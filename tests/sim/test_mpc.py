"""Sampling MPC: the example tracks its curve past the poles; the obstacle geometry is exact."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from sim.mpc import MPPI, MPPIConfig, Obstacles

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "control" / "sampling.py"


def load_example():
    spec = importlib.util.spec_from_file_location("example_sampling", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_capsule_distance():
    obstacles = Obstacles(centers=np.array([[1.0, 0.0]]), radii=np.array([0.1]), height=2.0)
    pos = jnp.array([[1.0, 0.5, 1.0], [1.0, 0.0, 2.5], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(obstacles.distance(pos)[:, 0], [0.4, 0.4, np.sqrt(2.0) - 0.1], rtol=1e-6)


@pytest.mark.unit
def test_mppi_rejects_a_mismatched_model():
    from sim import Sim

    with pytest.raises(ValueError, match="n_samples=4 worlds"):
        MPPI(MPPIConfig(n_samples=4), model=Sim(n_worlds=3, dynamics="so_rpy", control="attitude", attitude_freq=50))


@pytest.mark.integration
def test_sampling_example_tracks_better_than_hovering_and_never_touches(tmp_path):
    summary = load_example().main(samples=128, duration=4.0, rerun_path=str(tmp_path / "mpc.rrd"), quiet=True)
    assert summary["rms_tracking_error_m"] < 0.5 * summary["hover_rms_error_m"]
    assert summary["min_obstacle_distance_m"] > MPPIConfig().drone_radius  # the drone sphere stays clear
    assert not summary["touched_obstacle"]  # MuJoCo's contact check on the scene agrees
    assert (tmp_path / "mpc.rrd").stat().st_size > 0
