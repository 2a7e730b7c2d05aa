"""Small sims keep what the step changes packed between steps: users must see exactly the same sim.

`Sim.step` on up to `MAX_PACKED_DRONES` drones hands packed buffers from one step to the next and
holds a NumPy command on the host until the next step (`sim/packed_step.py`); these tests hold it
to the pure step `build_step_fn()` returns, which never packs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import Control, Sim
from sim.packed_step import MAX_PACKED_DRONES
from sim.state import CMD_SIZE, stage_command


def _gpu_present() -> bool:
    try:
        return bool(jax.devices("gpu"))
    except RuntimeError:
        return False


DEVICES = ["cpu"] + (["gpu"] if _gpu_present() else [])  # on a GPU: the fused kernel inside the packed step
CONFIGS = [
    ("attitude", "first_principles", "euler", 1, 1),
    ("state", "first_principles", "rk4", 3, 2),
    ("rotor_vel", "first_principles", "euler", 2, 1),
    ("attitude", "so_rpy", "euler", 4, 1),
]


def _hover_ish_cmd(control: str, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    k = CMD_SIZE[Control(control)]
    if control == "attitude":
        base = np.array([0.0, 0.0, 0.0, 0.3])
        return (base + rng.normal(0, 0.02, (*shape, k))).astype(np.float32)
    if control == "state":
        return rng.normal(0, 0.2, (*shape, k)).astype(np.float32) + np.eye(k, dtype=np.float32)[2]
    return rng.uniform(14000, 18000, (*shape, k)).astype(np.float32)


def _assert_same(a, b) -> None:  # noqa: ANN001
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("control,dynamics,integrator,n_worlds,n_drones", CONFIGS)
def test_packed_sim_matches_the_pure_step(control, dynamics, integrator, n_worlds, n_drones, device):
    kw = {"control": control, "dynamics": dynamics, "integrator": integrator, "device": device}
    sim = Sim(n_worlds=n_worlds, n_drones=n_drones, **kw)
    assert sim._packs
    step, ref = sim.build_step_fn(), sim.data
    rng = np.random.default_rng(0)
    set_cmd = getattr(sim, f"{control}_control")
    for i, n in enumerate([1, 1, 3, 1, 10, 2, 1]):
        cmd = _hover_ish_cmd(control, rng, (n_worlds, n_drones))
        if i != 3:  # one step keeps the previous command
            set_cmd(cmd)
            ref = stage_command(ref, jax.device_put(cmd, jax.devices(device)[0]), sim.control)
        sim.step(n)
        ref = step(ref, n)
        if i % 2:  # read between some steps only: reading must not change what follows
            _assert_same(sim.data, ref)
    _assert_same(sim.data, ref)
    assert sim.data.states.pos.devices() == {jax.devices(device)[0]}


def test_a_command_is_visible_before_the_step_and_copied_when_given():
    sim = Sim(n_worlds=2, control="attitude")
    cmd = np.zeros((2, 1, 4), np.float32)
    cmd[..., 3] = 0.3
    sim.attitude_control(cmd)
    cmd[..., 3] = 99.0  # the caller reuses its array: the sim must keep what it was given
    np.testing.assert_array_equal(sim.data.controls.attitude.staged_cmd[..., 3], np.float32(0.3))
    sim.step(1)
    np.testing.assert_array_equal(sim.data.controls.attitude.cmd[..., 3], np.float32(0.3))


def test_assigning_data_replaces_the_pending_command_and_the_packed_state():
    sim = Sim(n_worlds=1, control="attitude")
    start = sim.data
    sim.step(5)
    sim.attitude_control(np.full((1, 1, 4), 0.1, np.float32))
    sim.data = start  # as before the packed form: assigning data drops what came before
    assert sim.data is start
    np.testing.assert_array_equal(sim.data.controls.attitude.staged_cmd, 0.0)
    sim.step(5)
    fresh = Sim(n_worlds=1, control="attitude")
    fresh.step(5)
    _assert_same(sim.data, fresh.data)


def test_reading_twice_gives_the_same_arrays():
    sim = Sim(n_worlds=1, control="attitude")
    sim.step(3)
    assert sim.data is sim.data


def test_editing_the_pipeline_after_packed_steps_keeps_the_state():
    sim = Sim(n_worlds=1, control="rotor_vel")
    sim.rotor_vel_control(np.full((1, 1, 4), 20000.0, np.float32))
    sim.step(20)
    lifted = sim.data.states.pos
    del sim.step_pipeline["clip_floor"]
    sim.build_step_fn()
    np.testing.assert_array_equal(sim.data.states.pos, lifted)
    sim.step(1)
    assert sim.data.core.steps[0, 0] == 21


def test_large_sims_step_without_packing():
    sim = Sim(n_worlds=MAX_PACKED_DRONES + 1, control="attitude")
    assert not sim._packs
    sim.attitude_control(np.full((MAX_PACKED_DRONES + 1, 1, 4), 0.3, np.float32))
    sim.step(2)
    assert not sim._carry.is_packed and sim._pending_cmd is None
    np.testing.assert_array_equal(sim.data.controls.attitude.cmd[..., 3], np.float32(0.3))


def test_step_counts_with_the_same_changed_leaves_share_one_packed_form():
    sim = Sim(n_worlds=2, control="attitude")
    sim.step(1)
    sim.step(10)  # the buffers of step(1) go straight on: no unpacking and repacking in between
    assert sim._specs[1] is sim._specs[10]
    fresh = Sim(n_worlds=2, control="attitude")
    fresh.step(11)
    _assert_same(sim.data, fresh.data)
