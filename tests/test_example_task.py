"""The example task of docs "Add a task" (examples/tasks/gate.py): checker-clean, steps, records its gate, trains."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # examples/ is imported by name, as train.py run from the checkout does
ENV_ID = "examples.tasks.gate:DroneGate-v0"  # Gymnasium's module:id form imports the module first


@pytest.fixture(scope="module")
def gate():
    return importlib.import_module("examples.tasks.gate")


def test_check_env_and_rollout(gate):
    out = gate.main(steps=20, num_envs=2)  # the checker runs with warnings as errors
    assert "difference_to_gate" in out["obs_keys"]


def test_crossing_inside_passes_and_outside_crashes(gate):
    env = gymnasium.make_vec(ENV_ID, num_envs=2).unwrapped
    env.reset(seed=0)
    task, state = env.cfg.task, env.state
    gate_pos = np.asarray(state.task["gate"])
    s = env.sim.data.states
    # world 0 just through the opening's centre, world 1 through the plane 0.4 m to the side
    pos = np.asarray(s.pos).copy()
    pos[:, 0, 0] = gate_pos[:, 0] + 0.01
    pos[:, 0, 1:] = gate_pos[:, 1:]
    pos[1, 0, 1] += 0.4
    data = env.sim.data.replace(states=s.replace(pos=pos.astype(np.float32)))
    prev_x = np.asarray(state.task["prev_x"])
    assert np.all(prev_x < gate_pos[:, 0])
    new = task.update(data, state.task, state.steps)
    np.testing.assert_array_equal(np.asarray(new["passed"]), [True, False])
    np.testing.assert_array_equal(np.asarray(task.crashed(data, data, new)), [False, True])
    np.testing.assert_array_equal(np.asarray(task.success(data, new, state.steps, new["passed"])), [True, False])
    env.close()


def test_recording_draws_the_gate(gate, tmp_path, monkeypatch):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from crazyflow_envs import record, recorder

    monkeypatch.setenv("RERUN", "on")
    path = tmp_path / "gate.rrd"
    assert record.main([ENV_ID, "--out", str(path), "--num-envs", "2", "--steps", "5", "--policy", "zero"]) == 0
    strips: list = []
    entities = set()
    for chunk in RrdReader(path).stream().to_chunks():
        entities.add(chunk.entity_path)
        if chunk.entity_path == "/" + recorder.VISUAL.format(w=1, name="gate"):
            strips += chunk.to_record_batch().column("LineStrips3D:strips").to_pylist()
    assert {"/world_1/gate", "/world_1/goal", "/world_0/gate"} <= entities
    assert len(strips) == 6  # the reset and 5 steps
    frame = np.array(strips[0][0])  # a closed square of side 2 * gate_half_size in the y-z plane
    assert frame.shape == (5, 3)
    np.testing.assert_allclose(frame[0], frame[-1])
    np.testing.assert_allclose(np.ptp(frame, axis=0), [0.0, 0.5, 0.5], atol=1e-6)


@pytest.mark.slow  # a train.py process: SB3 and torch imports, two compilations
def test_trains_with_train_py_and_records_the_gate(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    run = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "env=gate", f"hydra.run.dir={run}", "env.num_envs=16",
           "agent.kwargs.n_steps=16", "agent.kwargs.batch_size=128", "agent.kwargs.n_epochs=1",
           "agent.total_timesteps=256", "eval_episodes=4", "eval_every=256", "checkpoint_every=256"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN="on")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((run / "summary.json").read_text())["env"] == ENV_ID
    entities = {chunk.entity_path for chunk in RrdReader(run / "eval.rrd").stream().to_chunks()}
    assert "/world_0/gate" in entities


def test_module_ids_and_bad_registrations_are_clear_errors():
    from crazyflow_envs.registration import register, resolve_id

    assert resolve_id(ENV_ID) == "DroneGate-v0"
    assert resolve_id("DroneReachPos-v0") == "DroneReachPos-v0"
    with pytest.raises(ValueError, match="cannot import module 'examples.tasks.nope'"):
        resolve_id("examples.tasks.nope:DroneGate-v0")
    with pytest.raises(ValueError, match="unknown env id 'examples.tasks.gate:DroneNope-v0'"):
        resolve_id("examples.tasks.gate:DroneNope-v0")
    with pytest.raises(ValueError, match="env_id must be a non-empty string"):
        register("", object)
    with pytest.raises(ValueError, match="vector_entry_point must be a class"):
        register("DroneX-v0", 3)
