"""The memoryless greedy low level: the move that most shortens the distance to the target.

    policy = GreedyPolicy()
    action = greedy_actions(env_params, state, target)     # int32 (B,)

At each step, among the 20 actions, take the one whose successor state
`next_state[state, a]` lies closest (2-D) to the current target; when no action brings the
drone closer by more than `GREEDY_MIN_GAIN_M`, rotate clockwise (`config.ROTATE_CW`). Ties go to the
lowest action index. It reads neither the depth images nor the frame history: only the
transition table and the state positions, so it runs on a grid without depth.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from wayfinder_jax.base.config import ROTATE_CW

GREEDY_MIN_GAIN_M = 1e-6
"""An action must shorten the distance by more than this (metres) to be taken."""
GREEDY_DIGEST = "greedy-v1"
"""The outcome-store key of the greedy rule; bump when the rule changes."""


@struct.dataclass
class GreedyPolicy:
    """The greedy baseline: a pytree with no learned parameters (no leaves)."""

    @property
    def preset(self) -> str:
        """The grid preset it flies on (depth is never read; `cpu` is the cheapest)."""
        return "cpu"

    @property
    def config(self) -> dict:
        return {"low_level": "greedy", "min_gain_m": GREEDY_MIN_GAIN_M}


def greedy_actions(env_params, state, target) -> jax.Array:
    """int32 `(B,)` greedy actions of states `(B,)` toward targets float32 `(B, 2)`.

    `env_params` needs `next_state` int32 `(N, 20)` and `state_xy` float32 `(N, 2)`.
    """
    xy = env_params.state_xy[state]  # (B, 2)
    successors = env_params.next_state[state]  # (B, 20)
    now = jnp.linalg.norm(xy - target, axis=-1)  # (B,)
    after = jnp.linalg.norm(env_params.state_xy[successors] - target[:, None, :], axis=-1)
    best = jnp.argmin(after, axis=-1)  # the first of equal minima: the lowest index
    gain = now - jnp.take_along_axis(after, best[:, None], axis=-1)[:, 0]
    return jnp.where(gain > GREEDY_MIN_GAIN_M, best, ROTATE_CW).astype(jnp.int32)
