"""Low-level policy: Q-network, replay buffer, DQN update, curriculum, training; the greedy
baseline and the pluggable `low_level_actions`. Names are imported on first use (PEP 562)."""

from __future__ import annotations

from wayfinder_jax._lazy import lazy_exports

_EXPORTS = {  # public name -> the module that defines it
    "Curriculum": "wayfinder_jax.agent.curriculum",
    "GreedyPolicy": "wayfinder_jax.agent.greedy",
    "Policy": "wayfinder_jax.agent.policy",
    "QNetwork": "wayfinder_jax.agent.network",
    "ReplayBuffer": "wayfinder_jax.agent.replay",
    "DQNTrainState": "wayfinder_jax.agent.dqn",
    "RunnerState": "wayfinder_jax.agent.train",
    "TrainConfig": "wayfinder_jax.agent.train_config",
    "Transition": "wayfinder_jax.agent.replay",
    "act": "wayfinder_jax.agent.policy",
    "greedy_actions": "wayfinder_jax.agent.greedy",
    "load_low_level_policy": "wayfinder_jax.agent.lowlevel",
    "load_policy": "wayfinder_jax.agent.policy",
    "low_level_actions": "wayfinder_jax.agent.lowlevel",
    "make_train": "wayfinder_jax.agent.train",
    "q_learning": "wayfinder_jax.agent.dqn",
    "q_values": "wayfinder_jax.agent.policy",
    "replay_add": "wayfinder_jax.agent.replay",
    "replay_init": "wayfinder_jax.agent.replay",
    "replay_sample": "wayfinder_jax.agent.replay",
    "sample_episodes": "wayfinder_jax.agent.curriculum",
    "save_policy": "wayfinder_jax.agent.policy",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
