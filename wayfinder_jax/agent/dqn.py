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
from wayfinder_jax.agent.replay import NStepBatch, Transition, gather
from wayfinder_jax.config import NUM_ACTIONS
from wayfinder_jax.env import (
    MIRRORED_ACTION,
    EnvParams,
    Observation,
    mirror_observation,
    move_reward,
    observe,
)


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


def mirror_where(mirror, obs: Observation, action) -> tuple[Observation, jax.Array]:
    """Batched `(B,)`: the mirrored observation and action where `mirror` is True."""
    flipped = mirror_observation(obs)
    pick = lambda a, b: jnp.where(mirror.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
    return (jax.tree_util.tree_map(pick, flipped, obs),
            jnp.where(mirror, jnp.asarray(MIRRORED_ACTION)[action], action))


def shift_depth(depth, offsets, pixels: int):
    """DrQ's random shift: depth `(B, tau, H, W)` with transition b's frames moved by
    `offsets[b] - pixels` rows and columns (int32 `(B, 2)` in [0, 2 pixels]), the border
    replicated. Offsets of `pixels` give the frames back unchanged."""
    _, tau, height, width = depth.shape
    padded = jnp.pad(depth, ((0, 0), (0, 0), (pixels, pixels), (pixels, pixels)), mode="edge")
    crop = lambda frames, o: jax.lax.dynamic_slice(frames, (0, o[0], o[1]), (tau, height, width))
    return jax.vmap(crop)(padded, offsets)


def batch_loss(params, target_params, net: QNetwork, env_params: EnvParams,
               batch: Transition | NStepBatch, gamma: float, double_dqn: bool = False,
               mirror=None, shift=None, shift_pixels: int = 0):
    """Mean Huber loss over a sampled batch and (mean |td|, mean Q) for logging; an
    `NStepBatch` carries its own reward sum and discount. mirror: None, or bool `(B,)`
    transitions to mirror across the heading axis (both observations and the action).
    shift: None, or int32 `(2, B, 2)` offsets of `shift_depth` for the depth of s_tm1 and
    of s_t (drawn independently, as DrQ-v2), `shift_pixels` the largest shift."""
    obs_tm1, obs_t = gather(env_params, batch)
    action = batch.action.astype(jnp.int32)
    if mirror is not None:
        obs_tm1, action = mirror_where(mirror, obs_tm1, action)
        obs_t, _ = mirror_where(mirror, obs_t, action)
    if shift is not None:
        obs_tm1 = obs_tm1.replace(depth=shift_depth(obs_tm1.depth, shift[0], shift_pixels))
        obs_t = obs_t.replace(depth=shift_depth(obs_t.depth, shift[1], shift_pixels))
    q_tm1 = net.apply(params, obs_tm1.depth, obs_tm1.vector)
    q_t_target = net.apply(target_params, obs_t.depth, obs_t.vector)
    q_t_select = net.apply(params, obs_t.depth, obs_t.vector) if double_dqn else None
    discount_t = (batch.discount if isinstance(batch, NStepBatch)
                  else gamma * (1.0 - batch.terminated.astype(jnp.float32)))
    loss, td = jax.vmap(q_learning_loss, in_axes=(0, 0, 0, 0, 0, None if q_t_select is None
                                                   else 0))(
        q_tm1, action, batch.reward, discount_t, q_t_target, q_t_select)
    return loss.mean(), (jnp.abs(td).mean(), q_tm1.mean())


def model_rewards(env_params: EnvParams, state_tm1, target, reward_scale: float):
    """What every action would have given from `state_tm1`, read off the cache's transition
    table (the environment is deterministic): next states int32 `(A,)`, scaled rewards
    float32 `(A,)` without the timeout penalty, and goal reached bool `(A,)` (in training the
    target is the goal)."""
    nxt = env_params.next_state[state_tm1]
    reward, reached = move_reward(env_params, env_params.state_xy[state_tm1],
                                  env_params.state_xy[nxt], target)
    return nxt, reward_scale * reward, reached


def model_targets(target_params, net: QNetwork, env_params: EnvParams, batch: Transition,
                  actions, gamma: float, reward_scale: float):
    """TD targets `(B, K)` of actions `(B, K)` at every sampled s_tm1, the taken one or not.

    The next history of action a is `[next_state[s_tm1, a], s_tm1, s_tm2]`. The stored
    reward of the taken action fixes the timeout penalty (stored minus model reward), which
    then applies to every action that does not reach the goal.
    """
    state_tm1 = batch.states[:, 1]
    nxt, reward, reached = jax.vmap(model_rewards, in_axes=(None, 0, 0, None))(
        env_params, state_tm1, batch.target, reward_scale)  # (B, A) each
    taken = jnp.take_along_axis(reward, batch.action.astype(jnp.int32)[:, None], 1)[:, 0]
    timeout = batch.reward - taken  # (B,): 0, or the scaled timeout penalty
    pick = lambda x: jnp.take_along_axis(x, actions, 1)
    nxt, reward, reached = pick(nxt), pick(reward), pick(reached)  # (B, K)
    reward = reward + jnp.where(reached, 0.0, timeout[:, None])
    history = jnp.concatenate([nxt[..., None], jnp.broadcast_to(
        batch.states[:, None, 1:3], (*nxt.shape, 2))], -1)  # (B, K, tau)
    obs = jax.vmap(jax.vmap(observe, in_axes=(None, 0, None)), in_axes=(None, 0, 0))(
        env_params, history, batch.target)
    q_next = net.apply(target_params, obs.depth, obs.vector)  # (B, K, A)
    discount = gamma * (1.0 - reached.astype(jnp.float32))
    return jax.lax.stop_gradient(reward + discount * q_next.max(-1))


def target_actions(key, taken, k: int):
    """int32 `(B, k)`: the taken action first, then k - 1 distinct others drawn uniformly."""
    scores = jax.random.uniform(key, (*taken.shape, NUM_ACTIONS))
    scores = jnp.where(jnp.arange(NUM_ACTIONS) == taken[:, None], -1.0, scores)
    return jnp.argsort(scores, axis=-1)[:, :k].astype(jnp.int32)


def model_loss(params, target_params, net: QNetwork, env_params: EnvParams,
               batch: Transition, actions, gamma: float, reward_scale: float):
    """Mean Huber loss over the (sampled state, action) pairs of `actions` `(B, K)`, and
    (mean |td|, mean Q)."""
    obs_tm1 = jax.vmap(observe, in_axes=(None, 0, 0))(env_params, batch.history_tm1,
                                                      batch.target)
    q_tm1 = jnp.take_along_axis(net.apply(params, obs_tm1.depth, obs_tm1.vector), actions, 1)
    td = model_targets(target_params, net, env_params, batch, actions, gamma,
                       reward_scale) - q_tm1
    return huber(td).mean(), (jnp.abs(td).mean(), q_tm1.mean())


def update_step(params, target_params, opt_state, optimizer, net: QNetwork,
                env_params: EnvParams, batch: Transition | NStepBatch, gamma: float,
                double_dqn: bool = False, actions=None, reward_scale: float = 1.0,
                mirror=None, shift=None, shift_pixels: int = 0):
    """One gradient step. Returns (params, opt_state, loss, mean |td|, mean Q).

    actions: None for the DQN loss of the taken action, or int32 `(B, K)` actions whose
    Q-values regress on their model targets (`model_loss`; double_dqn does not apply).
    mirror, shift, shift_pixels: augmentation of the DQN loss (`batch_loss`).
    """
    if actions is not None:
        grad_fn = jax.value_and_grad(model_loss, has_aux=True)
        (loss, (td, q)), grads = grad_fn(params, target_params, net, env_params, batch,
                                         actions, gamma, reward_scale)
    else:
        grad_fn = jax.value_and_grad(batch_loss, has_aux=True)
        (loss, (td, q)), grads = grad_fn(params, target_params, net, env_params, batch,
                                         gamma, double_dqn, mirror, shift, shift_pixels)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, td, q


def linear_epsilon(step, total_steps: int, fraction: float, start: float, end: float):
    """SB3's linear schedule: start -> end over the first `fraction` of `total_steps`."""
    progress = jnp.asarray(step, jnp.float32) / max(total_steps, 1)
    return start + (end - start) * jnp.clip(progress / max(fraction, 1e-12), 0.0, 1.0)
