"""The low-level Q-network: an Atari-style CNN over the tau = 3 depth frames plus the vector
history, then three 128-unit ReLU layers and one Q-value per action.

    net = QNetwork(feature_dim=256)            # the released model; 0 = the paper's network
    params = init_network(key, net, "cpu")
    q = net.apply(params, obs.depth, obs.vector)   # (B, 20) for depth (B, tau, H, W)

With VALID convolutions the flattened conv features are 14 x 28 x 64 = 25,088 at the `paper`
preset (144 x 256) and 1 x 4 x 64 = 256 at the `cpu` preset (36 x 64).

The convolutions are computed as strided slices + one matmul (`PatchConv`, the same
parameters as `flax.linen.Conv`): XLA:CPU runs `lax.conv` about 5x slower inside a
`lax.scan` body than at top level (measured 10 ms -> 50-100 ms per batch-32 gradient), while
the patch form stays at ~9 ms in both.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from wayfinder_jax.base.config import HISTORY_LEN, NUM_ACTIONS, get_preset
from wayfinder_jax.envs.env import FEATURES_PER_FRAME, depth_to_float

CONV_LAYERS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # (features, kernel, stride)
VECTOR_SIZE = HISTORY_LEN * FEATURES_PER_FRAME


def conv_output_hw(height: int, width: int) -> tuple[int, int]:
    """Spatial size after the three VALID convolutions."""
    for _, k, s in CONV_LAYERS:
        height, width = (height - k) // s + 1, (width - k) // s + 1
    return height, width


def flat_features(height: int, width: int) -> int:
    h, w = conv_output_hw(height, width)
    return h * w * CONV_LAYERS[-1][0]


class PatchConv(nn.Module):
    """VALID 2D convolution over NHWC input as k*k strided slices and one matmul.

    Parameters `kernel` `(k, k, C_in, features)` and `bias` `(features,)` as `nn.Conv`.
    """

    features: int
    kernel: int
    stride: int

    @nn.compact
    def __call__(self, x):
        k, s, cin = self.kernel, self.stride, x.shape[-1]
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, k, cin, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        ho, wo = (x.shape[-3] - k) // s + 1, (x.shape[-2] - k) // s + 1
        cols = [x[..., i:i + s * (ho - 1) + 1:s, j:j + s * (wo - 1) + 1:s, :]
                for i in range(k) for j in range(k)]
        return jnp.concatenate(cols, -1) @ w.reshape(k * k * cin, self.features) + b


class QNetwork(nn.Module):
    """Q-values `(..., num_actions)` of depth `(..., tau, H, W)` and vector `(..., 12)`.

    depth is the env's uint8 (scaled here, `x.astype(float32) / 255`) or float32 already in
    [0, 1] (used as it is); vector is taken as `env.observe_history` emits it, in the frame the
    policy was trained in (`Policy.goal_frame`).

    feature_dim: width of the released model's Linear + ReLU after the flatten (256);
    0 leaves it out (the paper's description). hidden: the MLP widths.
    """

    feature_dim: int = 256
    hidden: tuple[int, ...] = (128, 128, 128)
    num_actions: int = NUM_ACTIONS

    @nn.compact
    def __call__(self, depth, vector):
        batch_shape = depth.shape[:-3]
        depth = depth_to_float(depth)
        x = jnp.moveaxis(depth, -3, -1).reshape((-1, *depth.shape[-2:], depth.shape[-3]))
        for i, (features, kernel, stride) in enumerate(CONV_LAYERS):
            x = nn.relu(PatchConv(features, kernel, stride, name=f"Conv_{i}")(x))
        x = x.reshape((x.shape[0], -1))
        if self.feature_dim:
            x = nn.relu(nn.Dense(self.feature_dim)(x))
        x = jnp.concatenate([x, vector.reshape((-1, vector.shape[-1]))], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        q = nn.Dense(self.num_actions)(x)
        return q.reshape((*batch_shape, self.num_actions))


def dummy_inputs(preset: str, batch: int = 1):
    cam = get_preset(preset).camera
    return (jnp.zeros((batch, HISTORY_LEN, cam.height, cam.width), jnp.uint8),
            jnp.zeros((batch, VECTOR_SIZE), jnp.float32))


@functools.partial(jax.jit, static_argnums=(1, 2))
def init_network(key, net: QNetwork, preset: str):
    """Parameters of `net` for the image size of `preset` (one compiled program: run op by
    op, the first call compiles each of its operations, about 11 s on a CPU core against
    3 s; the same values)."""
    return net.init(key, *dummy_inputs(preset))


def param_count(params) -> int:
    return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))
