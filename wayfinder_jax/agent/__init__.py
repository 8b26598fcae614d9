"""Low-level policy: Q-network, replay buffer, DQN update, curriculum, training."""

from wayfinder_jax.agent.curriculum import Curriculum, sample_episodes
from wayfinder_jax.agent.dqn import q_learning_loss
from wayfinder_jax.agent.evaluate import OutcomeStore, evaluate_records, run_episodes
from wayfinder_jax.agent.network import QNetwork
from wayfinder_jax.agent.policy import Policy, act, load_policy, q_values, save_policy
from wayfinder_jax.agent.replay import (
    ReplayBuffer,
    Transition,
    replay_add,
    replay_init,
    replay_sample,
)
from wayfinder_jax.agent.train import TrainConfig, TrainState, make_train

__all__ = [
    "Curriculum", "OutcomeStore", "Policy", "QNetwork", "ReplayBuffer", "TrainConfig",
    "TrainState", "Transition", "act", "evaluate_records", "load_policy", "make_train",
    "q_learning_loss", "q_values", "replay_add", "replay_init", "replay_sample",
    "run_episodes", "sample_episodes", "save_policy",
]
