"""The pluggable low level: one function that acts for every kind of low-level policy.

    policy = load_low_level_policy("dqn")     # or "greedy"; or load_policy(...) / GreedyPolicy()
    action = low_level_actions(policy, env_params, env_states)    # int32 (B,)

The one device loop (`closedloop.rollout.advance`: WayFinder, and with the trigger off the
low level's evaluation) acts through `low_level_actions`; it dispatches on the
policy's Python type at trace time, so each kind compiles to its own program:

- `Policy` (the DQN): the observation of the frame history from the cache
  (`env.observe_history`) in the policy's goal frame, argmax of the Q-values;
- `GreedyPolicy`: the greedy rule of `agent.greedy` (no observation, no depth).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from wayfinder_jax.agent.greedy import GreedyPolicy, greedy_actions
from wayfinder_jax.agent.policy import Policy, load_policy
from wayfinder_jax.base.config import LOW_LEVELS
from wayfinder_jax.envs.env import EnvParams, EnvState, observe_history

LowLevel = Policy | GreedyPolicy


def low_level_actions(policy: LowLevel, env_params: EnvParams, env: EnvState) -> jax.Array:
    """int32 `(B,)` actions of the low level for batched env states `(B,)`."""
    if isinstance(policy, GreedyPolicy):
        return greedy_actions(env_params, env.state, env.target)
    if isinstance(policy, Policy):
        obs = jax.vmap(functools.partial(observe_history, goal_frame=policy.goal_frame),
                       in_axes=(None, 0, 0))(env_params, env.history, env.target)
        q = policy.net.apply(policy.params, obs.depth, obs.vector)
        return jnp.argmax(q, -1).astype(jnp.int32)
    raise ValueError(f"unknown low-level policy type {type(policy).__name__}; expected "
                     f"Policy (the DQN) or GreedyPolicy")


def load_low_level_policy(kind: str, policy_path=None) -> LowLevel:
    """The low level named `kind` (one of `LOW_LEVELS`); `policy_path` is the DQN's file
    (default: the shipped policy) and is refused for the greedy rule."""
    if kind == "dqn":
        return load_policy(policy_path)
    if kind == "greedy":
        if policy_path is not None:
            raise ValueError("--policy names a DQN policy file; the greedy low level has "
                             "none (drop --policy or use --low-level dqn)")
        return GreedyPolicy()
    raise ValueError(f"unknown low level {kind!r}; choose one of {LOW_LEVELS}")


def low_level_name(policy: LowLevel) -> str:
    """The `LOW_LEVELS` name of a low level: `"greedy"` for `GreedyPolicy`, else `"dqn"`."""
    return "greedy" if isinstance(policy, GreedyPolicy) else "dqn"
