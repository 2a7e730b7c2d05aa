"""train.py's JAX settings (`agents.jax_cache`) and the JAX trainers' concurrent compiles."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from agents import jax_cache
from agents.ppo_jax import compile_chain


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> pytest.MonkeyPatch:
    for name in ("XLA_FLAGS", jax_cache.AUTOTUNE_SWITCH, jax_cache.SWITCH, "JAX_COMPILATION_CACHE_DIR",
                 "XLA_PYTHON_CLIENT_PREALLOCATE", "TF_CPP_MIN_LOG_LEVEL"):  # fmt: skip
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    return monkeypatch


def test_gpu_autotune_is_turned_off_and_other_flags_kept(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert jax_cache.configure_gpu_autotune()
    assert jax_cache.os.environ["XLA_FLAGS"].split() == [
        "--xla_force_host_platform_device_count=2", "--xla_gpu_autotune_level=0"
    ]  # fmt: skip


def test_a_users_autotune_flag_wins(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv("XLA_FLAGS", "--xla_gpu_autotune_level=4")
    assert not jax_cache.configure_gpu_autotune()
    assert jax_cache.os.environ["XLA_FLAGS"] == "--xla_gpu_autotune_level=4"


def test_the_autotune_switch_keeps_xla_flags_untouched(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv(jax_cache.AUTOTUNE_SWITCH, "on")
    assert not jax_cache.configure_gpu_autotune()
    assert "XLA_FLAGS" not in jax_cache.os.environ


def test_gpu_memory_is_allocated_as_needed_unless_the_user_chose(clean_env: pytest.MonkeyPatch) -> None:
    assert jax_cache.configure_gpu_memory()
    assert jax_cache.os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
    clean_env.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "true")
    assert not jax_cache.configure_gpu_memory()
    assert jax_cache.os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "true"


def test_compilation_cache_is_in_the_users_cache_dir_with_an_off_switch(
    clean_env: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    got = jax_cache.configure_compilation_cache()
    assert got == tmp_path / "crazyflow_envs" / "jax" / jax_cache.host_key()
    assert jax_cache.os.environ["TF_CPP_MIN_LOG_LEVEL"] == "3"  # the cache's loads log no spurious errors
    clean_env.delenv("JAX_COMPILATION_CACHE_DIR")
    clean_env.setenv("TF_CPP_MIN_LOG_LEVEL", "0")  # a user's choice wins
    jax_cache.configure_compilation_cache()
    assert jax_cache.os.environ["TF_CPP_MIN_LOG_LEVEL"] == "0"
    clean_env.delenv("JAX_COMPILATION_CACHE_DIR")
    clean_env.delenv("TF_CPP_MIN_LOG_LEVEL")
    clean_env.setenv(jax_cache.SWITCH, "off")
    assert jax_cache.configure_compilation_cache() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in jax_cache.os.environ
    assert "TF_CPP_MIN_LOG_LEVEL" not in jax_cache.os.environ


def _first(x: jax.Array, k: float) -> tuple:
    return jnp.sin(x) * k, {"y": x.sum()}


def _second(a: jax.Array, b: dict) -> jax.Array:
    return a.mean() + b["y"]


def test_compile_chain_compiles_each_program_once(caplog: pytest.LogCaptureFixture) -> None:
    first, second = jax.jit(_first), jax.jit(_second)
    x = jax.device_put(jnp.arange(6.0).reshape(2, 3), jax.devices()[0])

    def compiled() -> list[str]:
        msgs = (r.getMessage() for r in caplog.records)
        return sorted(m.split()[4] for m in msgs if m.startswith("Finished XLA compilation"))

    jax.config.update("jax_log_compiles", True)  # not `jax.log_compiles()`: that one is the calling thread's
    try:
        with caplog.at_level("WARNING"):
            compile_chain(first, second, x, 2.0)
            assert compiled() == ["jit(_first)", "jit(_second)"]
            out = second(*first(x, 2.0))  # what the trainer calls next: nothing left to compile
            assert compiled() == ["jit(_first)", "jit(_second)"]
    finally:
        jax.config.update("jax_log_compiles", False)
    assert float(out) == pytest.approx(float(jnp.mean(jnp.sin(x) * 2.0) + x.sum()))


@pytest.mark.parametrize("agent", ["ppo_jax", "apg"])
def test_first_iteration_compiled_ahead_from_shapes_compiles_nothing_more(
    caplog: pytest.LogCaptureFixture, agent: str
) -> None:
    """train_jax compiles the first iteration from the state's shapes while the env resets: once, not twice."""
    from agents.config import AgentSettings, EnvSettings, TrainSettings
    from agents.jax_training import _build_learner, _compile_ahead

    kwargs = {"horizon": 4} if agent == "apg" else {"n_steps": 4, "n_epochs": 1, "n_minibatches": 1}
    settings = TrainSettings(env=EnvSettings(num_envs=4), agent=AgentSettings(name=agent, net_arch=[8], kwargs=kwargs))
    learner, env = _build_learner(settings)
    key = jax.random.key(3)
    iteration, _ = learner.programs()

    def compiled() -> list[str]:
        msgs = (r.getMessage() for r in caplog.records)
        return sorted(m.split()[4] for m in msgs if m.startswith("Finished XLA compilation"))

    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level("WARNING"):
            init = jax.jit(learner.init)
            ahead = _compile_ahead(iteration, init, key, env)
            env.reset(seed=3)
            state = init(key, env.state)
            ahead.result()
            before = compiled()
            new_state, metrics = iteration(state, env.sim.default_data)
            jax.block_until_ready(metrics)
            assert compiled() == before  # the iteration compiled ahead is the one that runs
    finally:
        jax.config.update("jax_log_compiles", False)
        env.close()
    assert any("iteration" in name or "rollout" in name for name in before)
    assert bool(jnp.isfinite(metrics["mean_reward"]))
