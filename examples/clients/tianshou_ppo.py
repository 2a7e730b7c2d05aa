"""tianshou 2.x: PPO on the single env (flat observations) through its procedural API.

    python examples/clients/tianshou_ppo.py

tianshou steps a list of single envs; use its in-process `DummyVectorEnv` (its subprocess vector
envs fork after JAX started, which deadlocks). The algorithm (`PPO` around a
`ProbabilisticActorPolicy`) builds its on-policy trainer; each epoch collects
`collection_step_num_env_steps` transitions per training step into the replay buffer, updates
the networks, then tests on whole episodes of the test envs. `trainer.run()` runs every epoch and
returns the final `InfoStats`; stepping `execute_epoch` as below keeps each epoch's losses too.
"""

from __future__ import annotations

import gymnasium
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, EpochStats, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch.distributions import Distribution, Independent, Normal

import crazyflow_envs  # noqa: F401 - registers the ids

ENV_ID = "DroneReachPos-v0"


def _make_env() -> gymnasium.Env:
    return gymnasium.make(ENV_ID, obs_mode="box")


def _gaussian(loc_scale: tuple[torch.Tensor, torch.Tensor]) -> Distribution:
    loc, scale = loc_scale
    return Independent(Normal(loc, scale), 1)


def main(
    max_epochs: int = 5, epoch_num_steps: int = 10_000, num_envs: int = 4, test_episodes: int = 4, seed: int = 0
) -> list[EpochStats]:
    """Train PPO for `max_epochs` epochs of `epoch_num_steps` env steps; return each epoch's stats."""
    torch.manual_seed(seed)
    env = _make_env()
    obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
    train_envs = DummyVectorEnv([_make_env for _ in range(num_envs)])
    test_envs = DummyVectorEnv([_make_env for _ in range(test_episodes)])
    train_envs.seed(seed)
    test_envs.seed(seed + num_envs)

    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=(64, 64), activation=torch.nn.Tanh),
        action_shape=act_shape,
        unbounded=True,
    )
    critic = ContinuousCritic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=(64, 64), activation=torch.nn.Tanh)
    )
    # The env's actions already lie in [-1, 1]: no rescaling, Gaussian samples are clipped to the Box.
    policy = ProbabilisticActorPolicy(
        actor=actor, dist_fn=_gaussian, action_space=env.action_space, action_scaling=False, action_bound_method="clip"
    )
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=3e-4), max_grad_norm=0.5)

    buffer = VectorReplayBuffer(total_size=epoch_num_steps, buffer_num=num_envs)
    trainer = algorithm.create_trainer(
        OnPolicyTrainerParams(
            training_collector=Collector(algorithm, train_envs, buffer),
            test_collector=Collector(algorithm, test_envs),
            max_epochs=max_epochs,
            epoch_num_steps=epoch_num_steps,
            collection_step_num_env_steps=min(2048, epoch_num_steps),
            update_step_num_repetitions=4,
            batch_size=256,
            test_step_num_episodes=test_episodes,
            show_progress=False,
        )
    )
    trainer.reset()  # as `trainer.run()` does before its first epoch
    epochs = [trainer.execute_epoch() for _ in range(max_epochs)]
    train_envs.close()
    test_envs.close()
    env.close()
    return epochs


if __name__ == "__main__":
    for stats in main():
        loss = stats.training_stat.get_loss_stats_dict()["loss"]
        test = stats.test_collect_stat
        print(f"epoch {stats.epoch}: env steps {stats.info_stat.train_step}, loss {loss:.3f}, "
              f"test return {test.returns_stat.mean:.1f} over {test.n_collected_episodes} episodes")  # fmt: skip
