"""Load a trained low-level policy and act greedily.

    policy = load_policy()                         # the shipped wayfinder_jax/data/policy.msgpack
    action = act(policy, obs)                      # obs: Observation, batched (B, ...) or single

A policy file is msgpack (flax.serialization) holding `{"format", "config", "params"}`, where
`config` is the JSON of the `TrainConfig` that trained it; no pickle.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.base.rundir import POLICY_FILE
from wayfinder_jax.envs.env import GOAL_FRAMES, Observation

POLICY_FORMAT = 1
DEFAULT_POLICY = Path(__file__).resolve().parents[1] / "data" / POLICY_FILE
LAYOUTS_POLICY = DEFAULT_POLICY.with_name("policy-layouts.msgpack")
SHIPPED_POLICIES = {"shipped": DEFAULT_POLICY, "layouts": LAYOUTS_POLICY}
"""The policy files in the package, by the names `--policy` takes: `shipped` (the NH-only
default, the paper's protocol row) and `layouts` (issue 29: trained on four layouts of the
training world, docs/training/issue29)."""


def policy_file(name_or_path: str | Path) -> str:
    """The file of a `SHIPPED_POLICIES` name, else `name_or_path` unchanged (a path)."""
    return str(SHIPPED_POLICIES.get(str(name_or_path), name_or_path))
TRAIN_HINT = ("train one with `wayfinder train --map neighborhood --preset cpu --minutes 60` "
              "and pass its run directory's policy.msgpack, or copy that file to {default}")


@struct.dataclass
class Policy:
    """Q-network parameters plus the (static) network and the JSON config that made it."""

    params: dict
    net: QNetwork = struct.field(pytree_node=False)
    config_json: str = struct.field(pytree_node=False, default="{}")

    @property
    def config(self) -> dict:
        return json.loads(self.config_json)

    @property
    def preset(self) -> str:
        return self.config.get("preset", "cpu")

    @property
    def goal_frame(self) -> str:
        """The frame of the vector features the network was trained on (`env.GOAL_FRAMES`):
        observe with `env.observe_history(..., goal_frame=policy.goal_frame)`."""
        return self.config.get("goal_frame", "world")


def network_from_config(config: dict, source: str = "policy config") -> QNetwork:
    """The QNetwork a policy config describes; ValueError naming the first bad field."""
    if not isinstance(config, dict):
        raise ValueError(f"{source}: the config is a {type(config).__name__}, not an object")
    feature_dim = config.get("feature_dim", 256)
    hidden = config.get("hidden", (128, 128, 128))
    goal_frame = config.get("goal_frame", "world")
    if isinstance(feature_dim, bool) or not isinstance(feature_dim, int) or feature_dim < 0:
        raise ValueError(f"{source}: feature_dim must be an integer >= 0, got {feature_dim!r}")
    if not isinstance(hidden, list | tuple) or not hidden or not all(
            isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden):
        raise ValueError(f"{source}: hidden must be a list of positive integers, got "
                         f"{hidden!r}")
    if goal_frame not in GOAL_FRAMES:
        raise ValueError(f"{source}: goal_frame must be one of {GOAL_FRAMES}, got "
                         f"{goal_frame!r}")
    if config.get("preset", "cpu") not in ("cpu", "paper"):
        raise ValueError(f"{source}: preset must be 'cpu' or 'paper', got "
                         f"{config.get('preset')!r}")
    return QNetwork(feature_dim=feature_dim, hidden=tuple(hidden))


def _check_parameters(stored, source: str) -> None:
    """ValueError unless every parameter is a finite floating-point array."""
    for key, value in jax.tree_util.tree_flatten_with_path(stored)[0]:
        arr = np.asarray(value)
        name = jax.tree_util.keystr(key)
        if arr.dtype.kind != "f":
            raise ValueError(f"{source}: parameter {name} has dtype {arr.dtype}; a policy "
                             f"holds floating-point parameters")
        if not np.isfinite(arr).all():
            raise ValueError(f"{source}: parameter {name} holds NaN or infinite values; the "
                             f"training that wrote it diverged or the file was altered")


def policy_bytes(params, config: dict) -> bytes:
    return serialization.msgpack_serialize({
        "format": POLICY_FORMAT, "config": json.dumps(config, sort_keys=True),
        "params": serialization.to_state_dict(jax.device_get(params))})


def save_policy(file: str | Path, params, config: dict) -> Path:
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    tmp = file.with_name(file.name + ".tmp")
    tmp.write_bytes(policy_bytes(params, config))
    tmp.replace(file)
    return file


def _shapes(tree) -> dict:
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(k): tuple(jnp.shape(v)) for k, v in flat}


def load_policy(file: str | Path | None = None) -> Policy:
    """Read a policy file (default: the shipped one); ValueError with the fix when it is
    missing, unreadable, or its parameters do not match the network its config describes."""
    file = Path(file) if file is not None else DEFAULT_POLICY
    if not file.exists():
        which = "the shipped policy" if file == DEFAULT_POLICY else "policy file"
        raise ValueError(f"{which} {file} does not exist; "
                         + TRAIN_HINT.format(default=DEFAULT_POLICY))
    try:
        raw = serialization.msgpack_restore(file.read_bytes())
        config = json.loads(raw["config"])
        stored = raw["params"]
        fmt = raw.get("format")
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"{file} is not a wayfinder policy file ({err})") from err
    if fmt != POLICY_FORMAT:
        raise ValueError(f"{file} has policy format {fmt!r}; this version reads "
                         f"{POLICY_FORMAT}")
    net = network_from_config(config, str(file))
    preset = config.get("preset", "cpu")
    template = jax.eval_shape(lambda: init_network(jax.random.key(0), net, preset))
    want, got = _shapes(template), _shapes(stored)
    if want != got:
        diff = sorted(set(want.items()) ^ set(got.items()))[:4]
        raise ValueError(
            f"{file}: the checkpoint's parameters do not match the network its config "
            f"describes (preset {preset!r}, feature_dim {net.feature_dim}, hidden "
            f"{net.hidden}); first differences (name, shape): {diff}. The file was saved by "
            f"a different network or its config was edited; retrain or fix the config.")
    _check_parameters(stored, str(file))
    params = serialization.from_state_dict(template, stored)
    params = jax.tree_util.tree_map(jnp.asarray, params)
    return Policy(params=params, net=net, config_json=json.dumps(config, sort_keys=True))


def q_values(policy: Policy, obs: Observation) -> jax.Array:
    """`(..., 20)` Q-values of an observation (batched or not)."""
    return policy.net.apply(policy.params, obs.depth, obs.vector)


@jax.jit
def act(policy: Policy, obs: Observation) -> jax.Array:
    """Greedy action(s): int32 `(B,)` for a batched observation, `()` for a single one."""
    return jnp.argmax(q_values(policy, obs), axis=-1).astype(jnp.int32)
