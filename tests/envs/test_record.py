"""Rollout recording: read the .rrd back with rerun and compare it with what the env returned."""

from __future__ import annotations

import collections
import os

import gymnasium
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401
from crazyflow_envs import record, recorder
from crazyflow_envs.core import reward_terms_of
from crazyflow_envs.record import RecordRollout
from crazyflow_envs.tasks.figure_eight import figure_eight

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

NS = 1e9  # rerun stores durations in nanoseconds


@pytest.fixture(autouse=True)
def rerun_on(monkeypatch):
    monkeypatch.setenv("RERUN", "on")  # RERUN=off would silently record nothing


def read_rrd(path) -> dict[str, dict[str, list]]:
    """{entity: {column: values over rows}}, rows of all chunks of an entity sorted by the step timeline."""
    columns: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            col = batch.column(name)
            columns[chunk.entity_path][name] += col.cast("int64").to_pylist() if name == "sim_time" else col.to_pylist()
    out = {}
    for entity, cols in columns.items():
        if "step" in cols:
            order = np.argsort(cols["step"], kind="stable")
            cols = {k: [v[i] for i in order] for k, v in cols.items()}
        out[entity] = dict(cols)
    return out


def path_of(template: str, **kw) -> str:
    return "/" + template.format(**kw)


def run(env, rec_path, steps, worlds, seed=0, **kwargs):
    """Record `steps` random steps; return what the env returned and the recorded worlds' poses."""
    rec = RecordRollout(env, rec_path, worlds=worlds, **kwargs)
    rec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    base = env.unwrapped
    log = collections.defaultdict(list)
    log["pos"].append(np.asarray(base.sim.data.states.pos))
    log["quat"].append(np.asarray(base.sim.data.states.quat))
    for _ in range(steps):
        action = rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32)
        _, reward, term, trunc, info = rec.step(action)
        for k, v in (("action", action), ("reward", reward), ("term", term), ("trunc", trunc),
                     ("success", info["is_success"]), ("pos", np.asarray(base.sim.data.states.pos)),
                     ("quat", np.asarray(base.sim.data.states.quat)), ("task", base.state.task),
                     ("terms", reward_terms_of(info))):  # fmt: skip
            log[k].append(v)
    rec.close()
    return log


@pytest.fixture(scope="module")
def reach_pos_recording(tmp_path_factory):
    os.environ["RERUN"] = "on"
    path = tmp_path_factory.mktemp("rec") / "reach.rrd"
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=3, max_episode_time=0.3)  # 15-step episodes
    # flush_every=7 splits the rows over several chunks per entity
    log = run(env, path, steps=40, worlds=(0, 2), flush_every=7)
    return read_rrd(path), log, env.unwrapped


def test_entities_per_world_and_drone(reach_pos_recording):
    data, log, _ = reach_pos_recording
    terms = set(log["terms"][0])
    assert terms == {"distance", "precision", "speed", "spin", "action_rate", "crash"}
    for w in (0, 2):
        r = recorder
        expected = [r.DRONE, r.DRONE_BODY, r.DRONE_ARMS, r.DRONE_ROTORS, r.TRAIL, r.ACTION, r.GOAL, r.REWARD,
                    r.SUCCESS, r.EPISODE, r.EVENTS, r.BOUNDS]  # fmt: skip
        expected += [recorder.REWARD_TERM.replace("{term}", t) for t in terms]
        for template in expected:
            assert path_of(template, w=w, d=0) in data, template
    assert not [e for e in data if e.startswith("/world_1")], "world 1 was not asked for"
    assert "/" + recorder.FLOOR in data


def test_row_counts_and_timelines(reach_pos_recording):
    data, log, env = reach_pos_recording
    pose = data[path_of(recorder.DRONE, w=2, d=0)]
    assert pose["step"] == list(range(41))  # the reset and 40 steps
    np.testing.assert_allclose(np.array(pose["sim_time"]) / NS, np.arange(41) / env.freq, atol=1e-9)
    for template in (recorder.REWARD, recorder.SUCCESS, recorder.ACTION):
        assert data[path_of(template, w=2, d=0)]["step"] == list(range(1, 41))


def test_poses_and_scalars_equal_env_outputs(reach_pos_recording):
    data, log, _ = reach_pos_recording
    for w in (0, 2):
        pose = data[path_of(recorder.DRONE, w=w, d=0)]
        trans = np.array([row[0] for row in pose["Transform3D:translation"]])
        quat = np.array([row[0] for row in pose["Transform3D:quaternion"]])
        np.testing.assert_array_equal(trans, np.stack(log["pos"])[:, w, 0].astype(np.float32))
        np.testing.assert_array_equal(quat, np.stack(log["quat"])[:, w, 0].astype(np.float32))

        def scalars(template, w=w, **kw):
            return np.array(data[path_of(template, w=w, **kw)]["Scalars:scalars"])

        np.testing.assert_array_equal(scalars(recorder.REWARD)[:, 0], np.stack(log["reward"])[:, w])
        np.testing.assert_array_equal(scalars(recorder.SUCCESS)[:, 0], np.stack(log["success"])[:, w])
        np.testing.assert_array_equal(scalars(recorder.ACTION, d=0), np.stack(log["action"])[:, w])
        for term in log["terms"][0]:
            got = scalars(recorder.REWARD_TERM.replace("{term}", term))[:, 0]
            np.testing.assert_array_equal(got, np.stack([t[term] for t in log["terms"]])[:, w], err_msg=term)
        goals = np.array([row[0] for row in data[path_of(recorder.GOAL, w=w)]["Points3D:positions"]])
        np.testing.assert_array_equal(goals[1:], np.stack([np.asarray(t["goal"]) for t in log["task"]])[:, w])


def test_episode_boundaries(reach_pos_recording):
    data, log, _ = reach_pos_recording
    for w in (0, 2):
        ended = np.flatnonzero(np.stack(log["term"])[:, w] | np.stack(log["trunc"])[:, w]) + 1  # steps
        assert len(ended) >= 2, "the 15-step episodes end at least twice in 40 steps"
        events = data[path_of(recorder.EVENTS, w=w)]
        texts = [t[0] for t in events["TextLog:text"]]
        end_steps = [s for s, t in zip(events["step"], texts, strict=True) if " ends after " in t]
        assert end_steps == ended.tolist()
        # NextStep autoreset: a world that ended at step t starts its next episode at step t + 1
        start_steps = [s for s, t in zip(events["step"], texts, strict=True) if t.endswith(" starts")]
        assert start_steps == [0] + (ended + 1)[ended < 40].tolist()
        episode = np.array(data[path_of(recorder.EPISODE, w=w)]["Scalars:scalars"])[:, 0]
        expected = np.searchsorted(np.array(start_steps), np.arange(41), side="right") - 1
        np.testing.assert_array_equal(episode, expected)
        # the trail restarts with each episode
        lengths = [len(row[0]) for row in data[path_of(recorder.TRAIL, w=w, d=0)]["LineStrips3D:strips"]]
        since_start = np.arange(41) - np.array(start_steps)[expected] + 1
        np.testing.assert_array_equal(lengths, since_start)


def test_trail_is_the_path_since_the_episode_start(reach_pos_recording):
    data, log, _ = reach_pos_recording
    strips = data[path_of(recorder.TRAIL, w=0, d=0)]["LineStrips3D:strips"]
    pos = np.stack(log["pos"])[:, 0, 0].astype(np.float32)
    last = np.array(strips[10][0])
    np.testing.assert_array_equal(last, pos[11 - len(last) : 11])


def test_every_and_trail_length(tmp_path):
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2)
    run(env, tmp_path / "a.rrd", steps=12, worlds=(1,), every=3, trail_length=2)
    data = read_rrd(tmp_path / "a.rrd")
    assert data[path_of(recorder.DRONE, w=1, d=0)]["step"] == [0, 3, 6, 9, 12]
    assert data[path_of(recorder.REWARD, w=1)]["step"] == [3, 6, 9, 12]
    assert [len(r[0]) for r in data[path_of(recorder.TRAIL, w=1, d=0)]["LineStrips3D:strips"]] == [1, 2, 2, 2, 2]


@pytest.mark.parametrize(
    ("env_id", "templates"),
    [
        ("DroneLanding-v0", [recorder.PAD, recorder.GOAL]),
        ("DroneReachVel-v0", [recorder.TARGET_VEL]),
        ("DroneFigureEightTrajectory-v0", [recorder.REFERENCE, recorder.REFERENCE_NOW]),
    ],
)
def test_task_targets(tmp_path, env_id, templates):
    env = gymnasium.make_vec(env_id, num_envs=2)
    log = run(env, tmp_path / "t.rrd", steps=5, worlds=(1,))
    data = read_rrd(tmp_path / "t.rrd")
    for template in templates:
        assert path_of(template, w=1, d=0) in data, template
    if env_id == "DroneFigureEightTrajectory-v0":
        now = np.array([r[0] for r in data[path_of(recorder.REFERENCE_NOW, w=1)]["Points3D:positions"]])
        period = env.unwrapped.cfg.task.trajectory_time
        np.testing.assert_allclose(now, np.asarray(figure_eight(np.arange(6) / env.unwrapped.freq, period)), atol=1e-6)
        lap = np.array(data[path_of(recorder.REFERENCE, w=1)]["LineStrips3D:strips"][0][0])
        assert lap.shape == (201, 3)
    if env_id == "DroneLanding-v0":
        pads = np.array([r[0] for r in data[path_of(recorder.PAD, w=1)]["Ellipsoids3D:centers"]])
        np.testing.assert_array_equal(pads[1:], np.stack([np.asarray(t["pad"]) for t in log["task"]])[:, 1])


@pytest.fixture(scope="module")
def small_env():
    return gymnasium.make_vec("DroneReachPos-v0", num_envs=2)


@pytest.mark.parametrize("worlds", [(2,), (-1,), (0, 0), (), (0.5,)])
def test_bad_worlds(small_env, tmp_path, worlds):
    with pytest.raises(ValueError, match="worlds"):
        RecordRollout(small_env, tmp_path / "x.rrd", worlds=worlds)
    assert not (tmp_path / "x.rrd").exists()


def test_bad_paths_and_settings(small_env, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="does not exist"):
        RecordRollout(small_env, tmp_path / "missing" / "x.rrd")
    with pytest.raises(ValueError, match="is a directory"):
        RecordRollout(small_env, tmp_path)
    with pytest.raises(ValueError, match="every"):
        RecordRollout(small_env, tmp_path / "x.rrd", every=0)
    with pytest.raises(ValueError, match="path"):
        RecordRollout(small_env, None)
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(RuntimeError, match="RERUN=off"):
        RecordRollout(small_env, tmp_path / "x.rrd")


def test_missing_rerun_is_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "rerun", None)
    with pytest.raises(ImportError, match=r"crazyflow-envs\[rerun\]"):
        record.import_rerun()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["DroneNope-v0"], "unknown env id"),
        (["DroneReachPos-v0", "--policy", "wobble"], "unknown policy"),
        (["DroneReachPos-v0", "--num-envs", "2", "--worlds", "2"], "worlds"),
        (["DroneReachPos-v0", "--out", "/nonexistent/dir/x.rrd"], "does not exist"),
    ],
)
def test_cli_bad_input(tmp_path, capsys, args, message):
    out = ["--out", str(tmp_path / "x.rrd")] if "--out" not in args else []
    assert record.main(args + out) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def test_cli_hover_holds_the_start(tmp_path, capsys):
    path = tmp_path / "hover.rrd"
    assert (
        record.main(["DroneReachPos-v0", "--out", str(path), "--num-envs", "3", "--steps", "60", "--policy", "hover"])
        == 0
    )
    assert "rerun " + str(path) in capsys.readouterr().out
    data = read_rrd(path)
    for w in range(3):
        trans = np.array([row[0] for row in data[path_of(recorder.DRONE, w=w, d=0)]["Transform3D:translation"]])
        assert len(trans) == 61
        # starts move at up to 0.5 m/s; the controller brings them back within a few centimetres
        assert np.abs(trans - trans[0]).max() < 0.1
        assert np.linalg.norm(trans[-1] - trans[0]) < 0.05


def test_cli_zero_policy_drifts_unlike_hover(tmp_path):
    path = tmp_path / "zero.rrd"
    assert (
        record.main(["DroneReachPos-v0", "--out", str(path), "--num-envs", "3", "--steps", "60", "--policy", "zero"])
        == 0
    )
    data = read_rrd(path)
    drift = [np.linalg.norm(np.subtract(*[data[path_of(recorder.DRONE, w=w, d=0)]["Transform3D:translation"][i][0]
                                          for i in (-1, 0)])) for w in range(3)]  # fmt: skip
    assert max(drift) > 0.1  # so the hover test above measures the controller, not an easy start


def test_swarm_batched_recording(tmp_path):
    swarm = pytest.importorskip("crazyflow_envs.swarm")
    env = swarm.BatchedSwarmEnv(3, 4, max_episode_time=0.2)  # 10-step episodes, reset in the same step
    rec = record.RecordSwarmRollout(env, tmp_path / "s.rrd", worlds=(0, 2))
    rec.reset(seed=0)
    rng = np.random.default_rng(0)
    rewards, slots, done, terms = [], [np.asarray(env.state.slots)], [], []
    for _ in range(15):
        _, reward, _, _, info = rec.step(rng.uniform(-0.2, 0.2, (3, 4, 4)).astype(np.float32))
        rewards.append(reward)
        slots.append(np.asarray(env.state.slots))
        done.append(info["world_done"])
        terms.append(reward_terms_of(info))
    rec.close()
    data = read_rrd(tmp_path / "s.rrd")
    for w in (0, 2):
        for d in range(4):
            for template in (recorder.DRONE, recorder.TRAIL, recorder.ACTION):
                assert len(data[path_of(template, w=w, d=d)]["step"]) == (15 if template == recorder.ACTION else 16)
        np.testing.assert_array_equal(
            np.array(data[path_of(recorder.REWARD, w=w)]["Scalars:scalars"]), np.stack(rewards)[:, w]
        )  # one series per drone
        term = next(iter(terms[0]))
        got = np.array(data[path_of(recorder.REWARD_TERM.replace("{term}", term), w=w)]["Scalars:scalars"])
        np.testing.assert_array_equal(got, np.stack([t[term] for t in terms])[:, w])
        goals = np.array(data[path_of(recorder.GOAL, w=w)]["Points3D:positions"])
        np.testing.assert_array_equal(goals, np.stack(slots)[:, w].astype(np.float32))
        events = data[path_of(recorder.EVENTS, w=w)]
        ends = [s for s, t in zip(events["step"], events["TextLog:text"], strict=True) if " ends after " in t[0]]
        assert ends == (np.flatnonzero(np.stack(done)[:, w]) + 1).tolist() == [10]
    assert not [e for e in data if e.startswith("/world_1")]


def test_swarm_parallel_recording(tmp_path):
    swarm = pytest.importorskip("crazyflow_envs.swarm")
    env = swarm.SwarmEnv(n_drones=3, max_episode_time=0.1)
    rec = record.RecordSwarmRollout(env, tmp_path / "p.rrd")
    rec.reset(seed=1)
    rewards = []
    while rec.agents:  # attributes are forwarded to the PettingZoo env
        _, reward, *_ = rec.step({a: np.zeros(4, np.float32) for a in rec.agents})
        rewards.append([reward[a] for a in env.possible_agents])
    rec.close()
    data = read_rrd(tmp_path / "p.rrd")
    np.testing.assert_array_equal(np.array(data[path_of(recorder.REWARD, w=0)]["Scalars:scalars"]), rewards)
    assert [t[0] for t in data[path_of(recorder.EVENTS, w=0)]["TextLog:text"]][-1].startswith(
        "episode 0 ends after 5 steps"
    )
    with pytest.raises(ValueError, match="worlds"):
        record.RecordSwarmRollout(env, tmp_path / "q.rrd", worlds=(1,))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder as train.py leaves it: config.yaml and an (untrained) PPO model.zip."""
    pytest.importorskip("stable_baselines3")
    import yaml
    from stable_baselines3 import PPO

    from agents.vec_env import make_sb3_vec_env

    folder = tmp_path_factory.mktemp("run")
    config = {"env": {"id": "DroneReachPos-v0", "num_envs": 2, "kwargs": {"max_episode_time": 0.2}},
              "agent": {"name": "ppo"}}  # fmt: skip
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    venv = make_sb3_vec_env("DroneReachPos-v0", 2, seed=0, max_episode_time=0.2)
    PPO("MlpPolicy", venv, n_steps=8, batch_size=16, seed=0, device="cpu").save(folder / "model.zip")
    venv.close()
    return folder


def test_record_evaluation_writes_eval_rrd(run_dir):
    from agents.callbacks import EVAL_SEED_OFFSET
    from agents.config import EnvSettings, TrainSettings
    from agents.evaluate import make_eval_env
    from agents.recording import record_evaluation

    settings = TrainSettings(env=EnvSettings(id="DroneReachPos-v0", num_envs=2, kwargs={"max_episode_time": 0.2}))
    path = record_evaluation(settings, run_dir)
    assert path == run_dir / "eval.rrd"
    data = read_rrd(path)
    for w in range(4):
        events = [t[0] for t in data[path_of(recorder.EVENTS, w=w)]["TextLog:text"]]
        # SameStep autoreset, as in the evaluations: the step that ends episode 0 starts episode 1.
        assert events[0] == "episode 0 starts" and events[-2].startswith("episode 0 ends after 10 steps")
        assert events[-1] == "episode 1 starts"
        assert data[path_of(recorder.DRONE, w=w, d=0)]["step"] == list(range(11))  # stops after one episode
    # The recorded worlds are the held-out evaluation's first episodes: same env shape, same seed.
    evaluation = make_eval_env(settings.env.id, settings.eval_episodes, settings.env.kwargs)
    evaluation.seed(settings.seed + EVAL_SEED_OFFSET)
    evaluation.reset()
    start = np.asarray(evaluation.env.sim.data.states.pos)[:4, 0]
    evaluation.close()
    recorded = [data[path_of(recorder.DRONE, w=w, d=0)]["Transform3D:translation"][0][0] for w in range(4)]
    np.testing.assert_allclose(recorded, start, atol=1e-6)


def test_cli_trained_policy(run_dir, tmp_path):
    from agents.checkpoint import load_run_policy
    from agents.vec_env import flatten_obs

    path = tmp_path / "trained.rrd"
    assert (
        record.main(
            ["DroneReachPos-v0", "--out", str(path), "--num-envs", "2", "--steps", "5", "--policy", str(run_dir)]
        )
        == 0
    )
    data = read_rrd(path)
    # the recorded actions are the policy's on the recorded observations: replay them
    policy, _ = load_run_policy(str(run_dir))
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2, max_episode_time=0.2)
    obs, _ = env.reset(seed=0)
    keys = list(env.single_observation_space.spaces)
    recorded = np.array(data[path_of(recorder.ACTION, w=1, d=0)]["Scalars:scalars"])
    for t in range(5):
        action = policy(flatten_obs(obs, keys))
        np.testing.assert_allclose(recorded[t], action[1], atol=1e-6)
        obs, *_ = env.step(action)
    assert record.main(["DroneLanding-v0", "--out", str(tmp_path / "x.rrd"), "--policy", str(run_dir)]) == 2


@pytest.mark.slow  # ~30 s with a cold compile cache (two more env configurations)
def test_hover_policy_with_state_control_and_bad_control():
    from crazyflow_envs.policies import make_policy

    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2, control="state")
    policy = make_policy("hover", env.unwrapped)
    obs, _ = env.reset(seed=0)
    start = obs["pos"].copy()
    for _ in range(50):
        obs, *_ = env.step(policy(obs))
    assert np.abs(obs["pos"] - start).max() < 0.1
    with pytest.raises(ValueError, match="hover policy needs"):
        make_policy("hover", gymnasium.make_vec("DroneReachPos-v0", num_envs=1, control="force_torque",
                                                dynamics="first_principles").unwrapped)  # fmt: skip
