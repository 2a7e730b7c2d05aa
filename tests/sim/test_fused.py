"""The fused step (sim/fused.py, per-component stages of sim/soa.py) against the XLA step.

On a CPU the kernel runs through Pallas' interpreter; where an NVIDIA GPU is present the same
tests also run the compiled Triton kernel against the XLA step on that GPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.spatial.transform import Rotation
from test_step import airborne_sim

from sim import ConfigError, Sim
from sim.disturbance import make_disturbance_stage
from sim.fused import fused_twins
from sim.stages import make_refresh_deriv
from sim.step import compile_step


def _gpu_present() -> bool:
    try:
        return bool(jax.devices("gpu"))
    except RuntimeError:
        return False


KERNELS = ["interpret"] + (["pallas"] if _gpu_present() else [])
N_STEPS = 50

# Every dynamics model, control mode and integrator at least once, the controllers at their default
# rates (state at 100 Hz: gated every 5th sim step) and at other rates.
CONFIGS = [
    ("first_principles", "attitude", "euler", {}),
    ("first_principles", "state", "rk4", {}),
    ("first_principles", "force_torque", "symplectic_euler", {"force_torque_freq": 250}),
    ("first_principles", "rotor_vel", "euler", {}),
    ("first_principles", "body_rate", "rk4", {"body_rate_freq": 250}),
    ("first_principles", "state", "euler", {"attitude_freq": 250, "state_freq": 50}),
    ("so_rpy", "attitude", "rk4", {}),
    ("so_rpy_rotor", "state", "symplectic_euler", {}),
    ("so_rpy_rotor_drag", "attitude", "euler", {"attitude_freq": 100}),
]


def both_paths(sim: Sim, kernel: str):
    stages = tuple(sim.step_pipeline.values())
    finalize = make_refresh_deriv(sim.dynamics)
    return compile_step(stages, finalize, kernel), compile_step(stages, finalize, "xla")


def make_sim(dynamics: str, control: str, integrator: str, kernel: str, n_worlds: int = 3, **kw) -> Sim:
    device = "gpu" if kernel == "pallas" else "cpu"
    return airborne_sim(
        n_worlds=n_worlds, n_drones=2, dynamics=dynamics, control=control, integrator=integrator, device=device, **kw
    )


def perturbed(sim: Sim):
    """Airborne data with a per-drone tilt, spin and disturbance, so every term of the model is live."""
    w, d = sim.n_worlds, sim.n_drones
    k = jnp.arange(w * d, dtype=jnp.float32).reshape(w, d, 1) / (w * d)
    s = sim.data.states
    rotvec = jnp.concatenate([0.1 * k, -0.05 * k, 0.3 * k], -1)
    quat = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(w, d, 4)
    s = s.replace(
        quat=quat.astype(s.quat.dtype),
        vel=s.vel + jnp.concatenate([0.2 * k, -0.1 * k, 0.05 * k], -1),
        ang_vel=s.ang_vel + jnp.concatenate([0.5 * k, -0.3 * k, 0.2 * k], -1),
        force=s.force + 1e-3 * jnp.concatenate([k, -k, 0.5 * k], -1),
        torque=s.torque + 1e-6 * jnp.concatenate([-k, k, k], -1),
    )
    return jax.device_put(sim.data.replace(states=s), sim.device)


def assert_close(a, b, tol: float) -> None:
    """Leaves equal up to `tol` times the leaf's largest magnitude (integers and keys exactly)."""
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b), strict=True):
        name = jax.tree_util.keystr(path)
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        x, y = np.asarray(x), np.asarray(y)
        if not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y, err_msg=name)
            continue
        scale = float(np.max(np.abs(y), initial=0.0))
        np.testing.assert_allclose(x, y, rtol=0.0, atol=tol * max(scale, 1e-6), err_msg=name)


# Float32: the closed loops amplify rounding differences (the two paths sum in a different order)
# to at most ~1e-4 of a leaf's scale; float64 shows the arithmetic is the same.
F32_TOL, F64_TOL = 3e-4, 1e-10


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("dynamics,control,integrator,freqs", CONFIGS)
def test_fused_matches_xla(dynamics, control, integrator, freqs, kernel):
    sim = make_sim(dynamics, control, integrator, kernel, **freqs)
    assert fused_twins(tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics)) is not None
    fused, xla = both_paths(sim, kernel)
    data = perturbed(sim)
    new, old = fused(data, N_STEPS), xla(data, N_STEPS)
    assert_close(new, old, F32_TOL)
    assert not np.allclose(new.states.pos, data.states.pos)
    # One step, and a world count that is no multiple of the kernel's block, take the same path.
    assert_close(fused(data, 1), xla(data, 1), 1e-5)


@pytest.mark.parametrize("dynamics,control,integrator,freqs", CONFIGS[:2] + CONFIGS[5:7])
def test_fused_matches_xla_in_float64(dynamics, control, integrator, freqs):
    with jax.enable_x64(True):
        sim = make_sim(dynamics, control, integrator, "interpret", **freqs)
        fused, xla = both_paths(sim, "interpret")
        data = perturbed(sim)
        new, old = fused(data, N_STEPS), xla(data, N_STEPS)
        assert new.states.pos.dtype == jnp.float64
        assert_close(new, old, F64_TOL)


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_hands_back_untouched_leaves(kernel):
    sim = make_sim("first_principles", "state", "euler", kernel)
    fused, xla = both_paths(sim, kernel)
    data = perturbed(sim)
    new, old = fused(data, 2), xla(data, 2)
    # Parameters and commands no stage writes come back as the very input arrays, as on XLA.
    params = zip(jax.tree.leaves(new.params), jax.tree.leaves(old.params), jax.tree.leaves(data.params), strict=True)
    for x, y, z in params:
        assert x is z and y is z
    assert new.controls.state.staged_cmd is data.controls.state.staged_cmd


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_gradient_is_the_xla_gradient(kernel):
    sim = make_sim("first_principles", "attitude", "euler", kernel, n_worlds=2)
    fused, xla = both_paths(sim, kernel)
    data = perturbed(sim)

    def height_after(step, thrust):
        ctrl = data.controls.attitude
        cmd = ctrl.staged_cmd.at[..., 3].set(thrust)
        d = data.replace(controls=data.controls.replace(attitude=ctrl.replace(staged_cmd=cmd)))
        return jnp.sum(step(d, 20).states.pos[..., 2])

    thrust = data.controls.attitude.staged_cmd[..., 3]
    g_fused = jax.grad(lambda t: height_after(fused, t))(thrust)
    g_xla = jax.grad(lambda t: height_after(xla, t))(thrust)
    np.testing.assert_allclose(np.asarray(g_fused), np.asarray(g_xla), rtol=1e-5)
    assert np.all(np.asarray(g_fused) > 0)  # more thrust, higher after 40 ms


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_nan_stays_in_its_world(kernel):
    sim = make_sim("first_principles", "state", "euler", kernel)
    fused, _ = both_paths(sim, kernel)
    data = sim.data
    data = data.replace(states=data.states.replace(vel=data.states.vel.at[1].set(jnp.nan)))
    pos = np.asarray(fused(data, 20).states.pos)
    assert np.all(np.isfinite(pos[[0, 2]])) and np.any(np.isnan(pos[1]))


def test_user_stage_falls_back_to_xla():
    sim = airborne_sim(n_worlds=2, control="attitude")
    seen = []

    def spy(data):
        seen.append(type(data.states.pos))
        return data

    pipeline = (spy, *sim.step_pipeline.values())
    assert fused_twins(pipeline, make_refresh_deriv(sim.dynamics)) is None
    sim.step_pipeline = {"disturbance": make_disturbance_stage(0.005, 1e-6), "spy": spy, **sim.step_pipeline}
    step = compile_step(tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics), "interpret")
    out = step(sim.data, 3)
    assert seen and all(t is not tuple for t in seen)
    assert out.states.pos.shape == (2, 1, 3)


def test_step_kernel_argument():
    assert Sim(n_worlds=2).step_kernel == "xla"  # "auto" on a CPU
    assert Sim(n_worlds=2, step_kernel="xla").step_kernel == "xla"
    with pytest.raises(ConfigError, match="step_kernel must be one of"):
        Sim(step_kernel="triton")
    if not _gpu_present():
        with pytest.raises(ConfigError, match="step_kernel='pallas' needs exactly one NVIDIA GPU"):
            Sim(step_kernel="pallas")
    with pytest.raises(ValueError, match="kernel must be one of"):
        compile_step((), make_refresh_deriv(Sim().dynamics), "cuda")


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_step_under_vmap(kernel):
    sim = make_sim("first_principles", "attitude", "euler", kernel, n_worlds=2)
    fused, xla = both_paths(sim, kernel)
    data = perturbed(sim)
    lifted = data.replace(states=data.states.replace(vel=data.states.vel + 0.3))
    stack = jax.tree.map(lambda a, b: jnp.stack([a, b]), data, lifted)
    new = jax.vmap(lambda d: fused(d, 10))(stack)
    for i, d in enumerate((data, lifted)):
        assert_close(jax.tree.map(lambda x, i=i: x[i], new), xla(d, 10), 1e-5)


@pytest.mark.parametrize("dynamics,control,integrator", [
    ("first_principles", "attitude", "euler"), ("so_rpy", "state", "symplectic_euler"),
    ("so_rpy_rotor_drag", "attitude", "rk4"), ("first_principles", "body_rate", "euler"),
])  # fmt: skip
def test_fused_kernel_lowers_to_triton_for_cuda(dynamics, control, integrator):
    """Every op of the lane stages has a Pallas Triton lowering (checked without a GPU)."""
    from jax import export

    from sim import fused
    from sim.stages import make_refresh_deriv

    sim = Sim(n_worlds=256, n_drones=1, dynamics=dynamics, control=control, integrator=integrator, devices=1)
    twins = fused.fused_twins(tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics))
    advance = fused.make_fused_advance(*twins, fallback=sim.build_step_fn())
    triton = export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
    exported = export.export(jax.jit(lambda d: advance(d, 10)), platforms=["cuda"], disabled_checks=[triton])(sim.data)
    assert "__gpu$xla.gpu.triton" in exported.mlir_module()
