"""Floor 4, the environment over the grid cache (`env`), the scheduler of batched episodes
(`episode_pool`), stacked training layouts, and the gymnax / Gymnasium surfaces."""
