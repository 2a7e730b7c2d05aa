"""Swarm env: PettingZoo API and seeding, determinism, agent removal, bad input, contacts, rewards."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from crazyflow_envs.swarm import BatchedSwarmEnv, SwarmEnv, core, parallel_env
from crazyflow_envs.swarm.formation import assign_slots, unit_layouts

pytestmark = pytest.mark.integration

SMALL = {"n_drones": 4, "max_episode_time": 1.0}


def move_drones(batch: BatchedSwarmEnv, pos: dict[tuple[int, int], list[float]], vel: float | None = None) -> None:
    """Place drones {(world, drone): xyz} in the current state (and set every velocity to `vel`)."""
    s = batch.state
    p = s.sim.states.pos
    for (w, d), xyz in pos.items():
        p = p.at[w, d].set(jnp.asarray(xyz, p.dtype))
    states = s.sim.states.replace(pos=p)
    if vel is not None:
        states = states.replace(vel=jnp.full_like(states.vel, vel))
    batch.state = s.replace(sim=s.sim.replace(states=states))


def zero_actions(env: SwarmEnv) -> dict[str, np.ndarray]:
    return {a: np.zeros(4, np.float32) for a in env.agents}


def rollout(seed: int, n_steps: int = 500, **kwargs) -> list:
    """Seeded random-action rollout that resets whenever the episode ends; every output recorded."""
    env = parallel_env(**(SMALL | kwargs))
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n_steps):
        if not env.agents:
            obs, _ = env.reset()
            out.append(obs)
        actions = {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}
        out.append(env.step(actions))
    env.close()
    return out


def test_parallel_api():
    env = parallel_env(n_drones=4, max_episode_time=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the test passes a dummy reset option, which we warn about
        parallel_api_test(env, num_cycles=60)
    assert env.observation_space("drone_0") is env.observation_space("drone_0")
    assert env.action_space("drone_3") is not env.action_space("drone_2")


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(**SMALL))


def test_same_seed_same_500_step_rollout_and_different_seeds_differ():
    a, b, c = rollout(3), rollout(3), rollout(4)
    assert len(a) == len(b) > 500
    for x, y in zip(a, b, strict=True):
        jax.tree.map(np.testing.assert_array_equal, x, y)
    diff = [not np.array_equal(x["drone_0"], y["drone_0"]) for x, y in zip(a[:1], c[:1], strict=True)]
    assert all(diff)


def test_observations_always_in_their_spaces():
    env = parallel_env(n_drones=5, max_episode_time=0.6, global_obs=True, n_neighbors=6)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    for _ in range(80):
        if not env.agents:
            obs, _ = env.reset()
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), a
        assert env.state_space.contains(env.state())
        obs, *_ = env.step({a: rng.uniform(-3, 3, 4) for a in env.agents})  # out of range is clipped
    assert env.observation_space("drone_0").shape == (18 + 7 * 6 + 5,)


def test_colliding_agents_leave_and_never_return():
    env = parallel_env(n_drones=4, max_episode_time=2.0, start_speed=(0.0, 0.0))
    env.reset(seed=0)
    p0 = np.asarray(env.batch.state.sim.states.pos[0, 0])
    move_drones(env.batch, {(0, 1): p0 + [0.05, 0.0, 0.0]})
    obs, rew, term, trunc, info = env.step(zero_actions(env))
    assert term == {"drone_0": True, "drone_1": True, "drone_2": False, "drone_3": False}
    assert info["drone_0"]["collision_drone"] and info["drone_1"]["reward_collision"] == 1.0
    assert env.agents == ["drone_2", "drone_3"]
    assert set(obs) == set(rew) == set(info) == {f"drone_{i}" for i in range(4)}  # their last step is reported
    assert np.any(obs["drone_0"] != 0)  # a crashing drone gets its real last observation
    for _ in range(100):
        if not env.agents:
            break
        obs, rew, term, trunc, info = env.step(zero_actions(env))
        assert "drone_0" not in obs and "drone_1" not in env.agents
    assert not env.agents and all(trunc.values())
    assert env.batch.state.alive[0].tolist() == [False, False, True, True] and bool(env.batch.state.done[0])
    env.reset()
    assert env.agents == env.possible_agents


def test_render_returns_an_image():
    env = parallel_env(n_drones=3, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    assert parallel_env(n_drones=2).render() is None


@pytest.mark.parametrize(
    "actions, match",
    [
        ([np.zeros(4)] * 4, "must be a dict"),
        ({f"drone_{i}": np.zeros(4) for i in range(4)} | {"drone_9": np.zeros(4)}, "unknown agents"),
        ({f"drone_{i}": np.zeros(4) for i in range(3)}, "no action for live agents"),
        ({f"drone_{i}": np.zeros(4 if i else 3) for i in range(4)}, "drone_0 must have shape"),
        ({f"drone_{i}": np.array(["a"] * 4) if i == 2 else np.zeros(4) for i in range(4)}, "drone_2 must be numeric"),
    ],
)
def test_bad_actions_raise_and_change_nothing(actions, match):
    env, twin = parallel_env(**SMALL), parallel_env(**SMALL)
    env.reset(seed=5), twin.reset(seed=5)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    a = env.step(zero_actions(env))
    b = twin.step(zero_actions(twin))
    jax.tree.map(np.testing.assert_array_equal, a, b)


def test_nan_action_hovers_that_agent_only_and_dead_agents_actions_are_ignored():
    env, twin = parallel_env(**SMALL), parallel_env(**SMALL)
    env.reset(seed=2), twin.reset(seed=2)
    rng = np.random.default_rng(0)
    acts = {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}
    bad = acts | {"drone_1": np.array([np.nan, 0.2, np.inf, 0.0], np.float32)}
    out = env.step(bad)
    ref = twin.step(acts | {"drone_1": np.zeros(4, np.float32)})
    jax.tree.map(np.testing.assert_array_equal, out[:4], ref[:4])
    assert out[4]["drone_1"]["action_nonfinite"] and not out[4]["drone_0"]["action_nonfinite"]
    # Kill drone_3 in both; afterwards only one env is given (ignored) actions for it.
    for e in (env, twin):
        p = np.asarray(e.batch.state.sim.states.pos[0, 3])
        move_drones(e.batch, {(0, 3): [p[0], p[1], 0.01]})
        e.step(zero_actions(e))
    assert "drone_3" not in env.agents
    a = env.step(zero_actions(env) | {"drone_3": np.ones(4)})
    b = twin.step(zero_actions(twin))
    jax.tree.map(np.testing.assert_array_equal, a, b)


def test_step_before_reset_raises_and_after_the_episode_returns_nothing():
    env = parallel_env(n_drones=2, max_episode_time=0.1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    for _ in range(5):
        env.step(zero_actions(env))
    assert not env.agents
    assert env.step({}) == ({}, {}, {}, {}, {})  # PettingZoo's convention (SuperSuit's black_death steps on)


def test_bad_arguments_and_options():
    with pytest.raises(ValueError, match="n_drones"):
        parallel_env(n_drones=0)
    with pytest.raises(ValueError, match="reward_weights"):
        parallel_env(reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="num_worlds"):
        parallel_env(num_worlds=4)
    with pytest.raises(TypeError):
        parallel_env(n_drone=4)
    env = parallel_env(n_drones=3)
    with pytest.raises(ValueError, match="formation"):
        env.reset(seed=0, options={"formation": "wedge"})
    with pytest.raises(ValueError, match="spacing"):
        env.reset(seed=0, options={"spacing": -1.0})
    with pytest.warns(UserWarning, match="ignored"):
        env.reset(seed=0, options={"colour": "red"})


@pytest.mark.parametrize("formation", ["grid", "circle", "line"])
def test_formation_options_select_shape_and_spacing(formation):
    batch = BatchedSwarmEnv(3, 6, autoreset=False)
    batch.reset(seed=1, options={"formation": formation, "spacing": 0.7})
    s = batch.state
    assert np.all(np.asarray(s.shape) == ["grid", "circle", "line"].index(formation))
    slots = np.asarray(s.slots)
    dist = np.linalg.norm(slots[:, :, None] - slots[:, None], axis=-1) + np.eye(6) * 99
    np.testing.assert_allclose(dist.min(axis=(1, 2)), 0.7, rtol=1e-5)  # nearest slots are `spacing` apart
    assert np.ptp(slots[..., 2], axis=1).max() < 1e-6  # one altitude per formation
    batch.reset()  # the options persist until changed
    assert np.all(np.asarray(batch.state.shape) == ["grid", "circle", "line"].index(formation))


def test_unit_layouts_and_greedy_assignment():
    for n in (1, 2, 7, 16):
        lay = unit_layouts(n)
        assert lay.shape == (3, n, 2)
        if n > 1:
            d = np.linalg.norm(lay[:, :, None] - lay[:, None], axis=-1) + np.eye(n) * 99
            np.testing.assert_allclose(d.min(axis=(1, 2)), 1.0, rtol=1e-9)
    start = jnp.asarray(np.random.default_rng(0).normal(size=(2, 9, 3)), jnp.float32)
    slots = start[:, ::-1] + 0.01  # the nearest slot of each drone is its own, in reversed order
    out = assign_slots(start, slots)
    np.testing.assert_allclose(np.asarray(out), np.asarray(start) + 0.01, rtol=1e-6)


def test_assignment_is_swap_optimal_and_keeps_synchronised_paths_apart():
    rng = np.random.default_rng(3)
    w, n = 64, 8
    start = rng.uniform(-1.5, 1.5, (w, n, 3)).astype(np.float32)
    slots = rng.uniform(-0.8, 0.8, (w, n, 3)).astype(np.float32)
    out = np.asarray(assign_slots(jnp.asarray(start), jnp.asarray(slots)))
    greedy = np.asarray(assign_slots(jnp.asarray(start), jnp.asarray(slots), sweeps=0))
    sq = lambda a, b: np.sum((a - b) ** 2, -1)  # noqa: E731
    for k in range(w):
        # a permutation of the world's slots
        assert sorted(map(tuple, out[k])) == sorted(map(tuple, slots[k]))
        assert sq(start[k], out[k]).sum() <= sq(start[k], greedy[k]).sum() + 1e-5
        for i in range(n):
            for j in range(i + 1, n):
                swapped = sq(start[k, i], out[k, j]) + sq(start[k, j], out[k, i])
                assert swapped >= sq(start[k, i], out[k, i]) + sq(start[k, j], out[k, j]) - 1e-5
                # flown in step (straight lines, arriving together), the pair stays at least
                # 1/sqrt(2) of the smaller of its start and slot separations apart
                t = np.linspace(0.0, 1.0, 101)[:, None]
                gap = np.linalg.norm((1 - t) * (start[k, i] - start[k, j]) + t * (out[k, i] - out[k, j]), axis=-1)
                bound = min(np.linalg.norm(start[k, i] - start[k, j]), np.linalg.norm(out[k, i] - out[k, j]))
                assert gap.min() >= bound / np.sqrt(2) - 1e-5


def test_contacts_match_sim_contacts():
    batch = BatchedSwarmEnv(3, 4, autoreset=False)
    batch.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        pos = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.3], (3, 4, 3))
        move_drones(batch, {(w, d): pos[w, d] for w in range(3) for d in range(4)})
        batch.sim.data = batch.state.sim
        drone, floor, _ = core.contacts(batch.cfg, batch.state.sim, jnp.ones((3, 4), bool))
        np.testing.assert_array_equal(np.asarray(drone | floor), np.asarray(batch.sim.contacts("drones")))
        assert np.any(drone) and not np.all(drone)


@pytest.mark.parametrize("w, d", [(1, 1), (1, 4), (3, 1), (3, 4)])
def test_batched_shapes(w, d):
    batch = BatchedSwarmEnv(w, d, n_neighbors=2)
    obs, info = batch.reset(seed=0)
    assert obs.shape == (w, d, 18 + 14) and obs.dtype == np.float32 and info["alive"].shape == (w, d)
    obs, reward, term, trunc, info = batch.step(np.zeros((w, d, 4)))
    assert obs.shape == (w, d, 32) and reward.shape == term.shape == trunc.shape == (w, d)
    assert info["is_success"].shape == (w,) and info["final_obs"].shape == obs.shape
    assert {k for k in info if k.startswith("reward_")} == {f"reward_{k}" for k in core.DEFAULT_WEIGHTS}
    with pytest.raises(ValueError, match="shape"):
        batch.step(np.zeros((w, d + 1, 4)))


def test_neighbours_nearest_first_padded_and_only_live():
    batch = BatchedSwarmEnv(1, 3, n_neighbors=4, autoreset=False)
    batch.reset(seed=0)
    move_drones(batch, {(0, 0): [0, 0, 1], (0, 1): [1.0, 0, 1], (0, 2): [0, 0.5, 1]}, vel=0.0)
    s = batch.state
    obs = np.asarray(core.observe(batch.cfg, s, s.alive, s.alive))[0, 0, 18:].reshape(4, 7)
    np.testing.assert_allclose(obs[0], [0, 0.5, 0, 0, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(obs[1], [1.0, 0, 0, 0, 0, 0, 1], atol=1e-6)
    assert np.all(obs[2:] == 0)
    visible = jnp.asarray([[True, True, False]])
    obs = np.asarray(core.observe(batch.cfg, s, s.alive, visible))[0, 0, 18:].reshape(4, 7)
    np.testing.assert_allclose(obs[0], [1.0, 0, 0, 0, 0, 0, 1], atol=1e-6)
    assert np.all(obs[1:] == 0)


def test_reward_terms_on_hand_built_states():
    # max_slot_error: drone 2 is moved 4 m off, which must not count as lost here
    batch = BatchedSwarmEnv(1, 3, autoreset=False, start_speed=(0.0, 0.0), max_slot_error=10.0)
    batch.reset(seed=0)
    slots = np.asarray(batch.state.slots[0])
    # drone 0 in its slot, drone 1 0.2 m from drone 0 (near miss, no contact), drone 2 far from both
    move_drones(batch, {(0, 0): slots[0], (0, 1): slots[0] + [0.2, 0, 0], (0, 2): slots[0] + [3.0, 3.0, 0]}, vel=0.0)
    _, reward, term, _, info = batch.step(np.zeros((1, 3, 4)))
    t = {k.removeprefix("reward_"): v[0] for k, v in info.items() if k.startswith("reward_")}
    assert not term.any()
    assert t["precision"][0] > 0.9 and t["slot_error"][0] < 0.02
    intrusion = (0.3 - 0.2) / (0.3 - 0.14)
    np.testing.assert_allclose(t["near_miss"][:2], intrusion, rtol=0.05)
    assert t["near_miss"][2] == 0 and np.all(t["collision"] == 0) and np.all(t["alive"] == 1)
    w = core.DEFAULT_WEIGHTS
    np.testing.assert_allclose(reward[0], sum(w[k] * t[k] for k in w), rtol=1e-5)


def test_success_when_the_whole_formation_is_held_and_masked_reset():
    batch = BatchedSwarmEnv(2, 3, autoreset=False, start_speed=(0.0, 0.0), hold_time=0.2)
    batch.reset(seed=0)
    slots = np.asarray(batch.state.slots)
    move_drones(batch, {(0, d): slots[0, d] for d in range(3)}, vel=0.0)  # world 0 in formation
    hold = batch.cfg.hold_steps
    for i in range(hold):
        *_, info = batch.step(np.zeros((2, 3, 4)))
        assert info["is_success"].tolist() == [i == hold - 1, False]
    before = batch.state
    after = core.reset_worlds(batch.cfg, before, batch.sim.default_data, jnp.asarray([False, True]))
    for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True):
        if x.ndim and x.shape[0] == 2:
            np.testing.assert_array_equal(np.asarray(x[0]), np.asarray(y[0]))
    assert int(after.steps[1]) == 0 and int(after.steps[0]) == hold


def test_128_drones():
    env = parallel_env(n_drones=128, n_neighbors=8)
    obs, _ = env.reset(seed=0)
    assert len(env.agents) == 128 and env.agents[-1] == "drone_127"
    obs, rew, term, trunc, info = env.step(zero_actions(env))
    assert len(obs) == 128 and all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.state().shape == (128 * 17,)
    masks = np.stack([o[18:].reshape(8, 7)[:, 6] for o in obs.values()])
    assert masks.sum(1).min() >= 1  # on the 1 m start grid every drone sees neighbours within 2 m
