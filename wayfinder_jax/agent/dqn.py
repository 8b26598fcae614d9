"""The DQN update (Stable-Baselines3 2.3.2 semantics) as pure functions, rlax-shaped.

`q_learning` and `double_q_learning` take one transition and return its TD error (as
`rlax.q_learning` / `rlax.double_q_learning`). The trainer's loss (`batch_loss`) is the mean
`optax.huber_loss` (PyTorch's smooth_l1 with beta 1, what SB3 uses) of `vmap(q_learning)`:
the plain DQN target, the target network's max at s_t; `double_q_learning` is for library
users and no loss here computes it. The bootstrap discount is the batch's
(`gamma * (1 - terminated)`, or gamma^m for an m-step return), so a truncated episode (step
limit) still bootstraps from s_t while a terminated one does not. Sampling,
gathering observations and augmentation live with the replay buffer (`replay.sample_batch`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax.training import train_state

from wayfinder_jax.agent.replay import ObservedBatch


class DQNTrainState(train_state.TrainState):
    """flax's `TrainState` (step = updates made, params, Adam state; `apply_fn` and `tx` are
    static) plus the target network's parameters."""

    target_params: Any


def create_learner(apply_fn, params, optimizer) -> DQNTrainState:
    """A learner at step 0 whose target network is a copy of `params`."""
    return DQNTrainState(step=jnp.int32(0), apply_fn=apply_fn, params=params, tx=optimizer,
                         opt_state=optimizer.init(params), target_params=params)


def _check_ranks(**arrays_and_ranks) -> None:
    """Trace-time check: each `name=(array, rank)` has that rank (ValueError naming it)."""
    for name, (value, rank) in arrays_and_ranks.items():
        if jnp.ndim(value) != rank:
            raise ValueError(f"{name} must have rank {rank} (one transition), got shape "
                             f"{jnp.shape(value)}; vmap over the batch")


def q_learning(q_tm1, a_tm1, r_t, discount_t, q_t):
    """TD error `r_t + discount_t * max_a q_t[a] - q_tm1[a_tm1]` of one transition.

    q_tm1: `(A,)` online Q at s_tm1; a_tm1: () action taken; r_t, discount_t: ();
    q_t: `(A,)` target-network Q at s_t. The target is not differentiated.
    """
    _check_ranks(q_tm1=(q_tm1, 1), a_tm1=(a_tm1, 0), r_t=(r_t, 0),
                 discount_t=(discount_t, 0), q_t=(q_t, 1))
    target = jax.lax.stop_gradient(r_t + discount_t * jnp.max(q_t))
    return target - q_tm1[a_tm1]


def double_q_learning(q_tm1, a_tm1, r_t, discount_t, q_t_value, q_t_selector):
    """Double DQN's TD error: the bootstrap action is `argmax q_t_selector` (online network),
    its value `q_t_value` (target network); other arguments as `q_learning`."""
    _check_ranks(q_tm1=(q_tm1, 1), a_tm1=(a_tm1, 0), r_t=(r_t, 0),
                 discount_t=(discount_t, 0), q_t_value=(q_t_value, 1),
                 q_t_selector=(q_t_selector, 1))
    a_t = jnp.argmax(q_t_selector)
    target = jax.lax.stop_gradient(r_t + discount_t * q_t_value[a_t])
    return target - q_tm1[a_tm1]


def make_optimizer(learning_rate: float = 1e-4, max_grad_norm: float = 10.0,
                   final_learning_rate: float | None = None, decay_updates: int = 1):
    """Global-norm clip then Adam (PyTorch defaults: betas 0.9 / 0.999, eps 1e-8).

    With `final_learning_rate` the step size falls linearly from `learning_rate` to it over
    `decay_updates` updates, then stays there (None = constant, as SB3).
    """
    lr = learning_rate if final_learning_rate is None else optax.linear_schedule(
        learning_rate, final_learning_rate, max(decay_updates, 1))
    return optax.chain(optax.clip_by_global_norm(max_grad_norm),
                       optax.adam(lr, b1=0.9, b2=0.999, eps=1e-8))


def batch_loss(params, target_params, apply_fn, batch: ObservedBatch):
    """Mean Huber loss of `vmap(q_learning)` over a sampled batch, and (mean |td|, mean Q)
    for logging. apply_fn: the Q-network's `(params, depth, vector) -> (B, A)`."""
    q_tm1 = apply_fn(params, batch.obs_tm1.depth, batch.obs_tm1.vector)
    q_t = apply_fn(target_params, batch.obs_t.depth, batch.obs_t.vector)
    td = jax.vmap(q_learning)(q_tm1, batch.action, batch.reward, batch.discount, q_t)
    return optax.huber_loss(td).mean(), (jnp.abs(td).mean(), q_tm1.mean())


def update_step(learner: DQNTrainState, batch: ObservedBatch, axis_name: str | None = None):
    """One gradient step on `batch_loss`: (learner, loss, mean |td|, mean Q). With
    `axis_name` (inside `shard_map`, each device its share of the batch) the gradients and
    the logged means are averaged over that axis first, so every device takes the same step:
    the one of the whole batch, up to the order of the sums."""
    (loss, (td, q)), grads = jax.value_and_grad(batch_loss, has_aux=True)(
        learner.params, learner.target_params, learner.apply_fn, batch)
    if axis_name is not None:
        grads, loss, td, q = jax.lax.pmean((grads, loss, td, q), axis_name)
    return learner.apply_gradients(grads=grads), loss, td, q


def linear_epsilon(step, total_steps: int, fraction: float, start: float, end: float):
    """SB3's linear schedule: start -> end over the first `fraction` of `total_steps`."""
    progress = jnp.asarray(step, jnp.float32) / max(total_steps, 1)
    return start + (end - start) * jnp.clip(progress / max(fraction, 1e-12), 0.0, 1.0)
