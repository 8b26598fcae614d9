"""Low-level policy: Q-network, replay buffer, DQN update, curriculum, training; the greedy
baseline and the pluggable `low_level_actions`."""

from wayfinder_jax.agent.curriculum import Curriculum, sample_episodes
from wayfinder_jax.agent.dqn import q_learning_loss
from wayfinder_jax.agent.evaluate import OutcomeStore, evaluate_records, run_episodes
from wayfinder_jax.agent.greedy import GreedyPolicy, greedy_actions
from wayfinder_jax.agent.lowlevel import load_low_level, low_level_actions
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
    "Curriculum", "GreedyPolicy", "OutcomeStore", "Policy", "QNetwork", "ReplayBuffer",
    "TrainConfig", "TrainState", "Transition", "act", "evaluate_records", "greedy_actions",
    "load_low_level", "load_policy", "low_level_actions", "make_train", "q_learning_loss",
    "q_values", "replay_add", "replay_init", "replay_sample", "run_episodes", "sample_episodes",
    "save_policy",
]
