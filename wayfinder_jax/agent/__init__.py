"""Low-level policy: Q-network, replay buffer, DQN update, curriculum, training."""
