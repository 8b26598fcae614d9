"""The DQN update (Stable-Baselines3 2.3.2 semantics) as pure functions, rlax style.

`q_learning_loss` is written for one transition and vmapped over the batch; the bootstrap
discount is `gamma * (1 - terminated)`, so a truncated episode (step limit) still
bootstraps from s_t while a terminated one (goal reached) does not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from wayfinder_jax.agent.network import QNetwork
from wayfinder_jax.agent.replay import Transition, gather
from wayfinder_jax.env import EnvParams


def huber(x, delta: float = 1.0):
    """PyTorch's smooth_l1_loss with beta = 1 (what SB3 uses)."""
    ax = jnp.abs(x)
    return jnp.where(ax <= delta, 0.5 * x * x, delta * (ax - 0.5 * delta))


def q_learning_loss(q_tm1, a_tm1, r_t, discount_t, q_t_target, q_t_select=None):
    """Huber TD loss of one transition.

    q_tm1, q_t_target: `(A,)` online Q at s_tm1 and target-network Q at s_t; q_t_select:
    online Q at s_t for double DQN (None = max over the target network, as SB3).
    """
    a_t = jnp.argmax(q_t_target if q_t_select is None else q_t_select)
    target = jax.lax.stop_gradient(r_t + discount_t * q_t_target[a_t])
    td = target - q_tm1[a_tm1]
    return huber(td), td


def make_optimizer(learning_rate: float = 1e-4, max_grad_norm: float = 10.0):
    """Global-norm clip then Adam (PyTorch defaults: betas 0.9 / 0.999, eps 1e-8)."""
    return optax.chain(optax.clip_by_global_norm(max_grad_norm),
                       optax.adam(learning_rate, b1=0.9, b2=0.999, eps=1e-8))


def batch_loss(params, target_params, net: QNetwork, env_params: EnvParams, batch: Transition,
               gamma: float, double_dqn: bool = False):
    """Mean Huber loss over a sampled batch and (mean |td|, mean Q) for logging."""
    obs_tm1, obs_t = gather(env_params, batch)
    q_tm1 = net.apply(params, obs_tm1.depth, obs_tm1.vector)
    q_t_target = net.apply(target_params, obs_t.depth, obs_t.vector)
    q_t_select = net.apply(params, obs_t.depth, obs_t.vector) if double_dqn else None
    discount_t = gamma * (1.0 - batch.terminated.astype(jnp.float32))
    loss, td = jax.vmap(q_learning_loss, in_axes=(0, 0, 0, 0, 0, None if q_t_select is None
                                                   else 0))(
        q_tm1, batch.action.astype(jnp.int32), batch.reward, discount_t, q_t_target, q_t_select)
    return loss.mean(), (jnp.abs(td).mean(), q_tm1.mean())


def update_step(params, target_params, opt_state, optimizer, net: QNetwork,
                env_params: EnvParams, batch: Transition, gamma: float,
                double_dqn: bool = False):
    """One gradient step. Returns (params, opt_state, loss, mean |td|, mean Q)."""
    grad_fn = jax.value_and_grad(batch_loss, has_aux=True)
    (loss, (td, q)), grads = grad_fn(params, target_params, net, env_params, batch, gamma,
                                     double_dqn)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, td, q


def linear_epsilon(step, total_steps: int, fraction: float, start: float, end: float):
    """SB3's linear schedule: start -> end over the first `fraction` of `total_steps`."""
    progress = jnp.asarray(step, jnp.float32) / max(total_steps, 1)
    return start + (end - start) * jnp.clip(progress / max(fraction, 1e-12), 0.0, 1.0)
