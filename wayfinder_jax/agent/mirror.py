"""The mirror augmentation of the replay sampler (`replay.sample_batch`, `mirror_prob`).

The world mirrored across the drone's heading axis: depth columns reversed, the world
bearing reflected about the heading, and each action swapped for its mirror image (cw <->
ccw, right <-> left). It acts on the released world-frame features, before the sampler puts
them in the policy's goal frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.base.config import FORWARD, ROTATE_CCW, ROTATE_CW, STRAFE_LEFT, STRAFE_RIGHT
from wayfinder_jax.envs.env import Observation, frame_angles, scale_feature, tree_where

MIRRORED_ACTION = np.array([ROTATE_CCW, ROTATE_CW, *STRAFE_LEFT.values(),
                            *STRAFE_RIGHT.values(), *FORWARD.values()], np.int32)
"""The action that mirrors each action across the heading axis (cw <-> ccw, right <-> left)."""


def mirror_observation(obs: Observation) -> Observation:
    """The observation of the world mirrored across the drone's heading axis (a data
    augmentation): depth columns reversed, world bearing b -> 2 x heading - b; distances and
    the heading stay. Works on single or batched observations; empty frames stay 0."""
    frames, bearing, heading = frame_angles(obs.vector)
    mirrored = jnp.mod(2 * heading - bearing + jnp.pi, 2 * jnp.pi) - jnp.pi
    bearing_feature = jnp.where(frames[..., 0] > 0, scale_feature(mirrored, -jnp.pi, jnp.pi),
                                0.0)
    frames = frames.at[..., 1].set(bearing_feature)
    return Observation(depth=obs.depth[..., ::-1], vector=frames.reshape(obs.vector.shape))


def mirror_where(mirror, obs: Observation, action) -> tuple[Observation, jax.Array]:
    """Batched `(B,)`: the mirrored observation and action where `mirror` is True."""
    return (tree_where(mirror, mirror_observation(obs), obs),
            jnp.where(mirror, jnp.asarray(MIRRORED_ACTION)[action], action))
