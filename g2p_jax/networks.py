"""Encoders, recurrent core and actor-critic heads.

Every policy is a :class:`ActorCritic` built from a :class:`NetConfig` (a frozen, JSON-serialisable
dataclass, so checkpoints can rebuild the network with :func:`make_network`). Inputs are flat over
the batch: an observation dict whose leaves are ``[N, ...]`` with ``N = num_envs * num_agents``;
the rollout code folds the agent axis into the batch, which is what parameter sharing across agents
means.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

# (features, kernel, stride) per conv layer.
ConvSpec = Sequence[tuple[int, int, int]]

# habitat-lab's SimpleCNN: conv 32 k8 s4, conv 64 k4 s2, conv 32 k3 s1, linear.
SIMPLE_CNN: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (32, 3, 1))
# Four conv blocks for the egocentric top-down grid (GridToPix's grid agent).
GRID_CNN: tuple[tuple[int, int, int], ...] = ((32, 3, 2), (64, 3, 2), (64, 3, 2), (64, 3, 2))
# Mnih et al. 2015 (football pixels).
NATURE_CNN: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (64, 3, 1))
# The paper's predator-prey variant of the Nature CNN: 32, 64, 64 filters, all k4 s2.
NATURE_CNN_K4: tuple[tuple[int, int, int], ...] = ((32, 4, 2), (64, 4, 2), (64, 4, 2))

# name -> (conv layers, ReLU after the last conv?); None for the MLP encoder.
ENCODERS: dict[str, tuple[tuple[tuple[int, int, int], ...], bool] | None] = {
    # habitat's SimpleCNN has no ReLU after its last conv.
    "simple_cnn": (SIMPLE_CNN, False),
    "grid_cnn": (GRID_CNN, True),
    "nature_cnn": (NATURE_CNN, True),
    "nature_cnn_k4": (NATURE_CNN_K4, True),
    "mlp": None,
}


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Static description of a policy network.

    Attributes:
        encoder: a key of :data:`ENCODERS` ("simple_cnn", "grid_cnn", "nature_cnn",
            "nature_cnn_k4", "mlp").
        num_actions: size of the categorical action distribution.
        image_key: observation key fed to the conv encoder (e.g. "rgb", "map"); ``None`` for mlp.
        polar_key: observation key holding a (rho, phi) goal, embedded as (rho, cos phi, sin phi)
            and concatenated to the visual feature; ``None`` when absent.
        vector_keys: further float observation keys concatenated as they are (mlp input).
        feature_size: width of the encoder's final linear layer.
        hidden_size: GRU width (ignored when not recurrent).
        mlp_layers: widths of the mlp encoder's linear layers.
        recurrent: whether a GRU sits between encoder and heads.
    """

    encoder: str
    num_actions: int
    image_key: str | None = None
    polar_key: str | None = None
    vector_keys: tuple[str, ...] = ()
    feature_size: int = 512
    hidden_size: int = 512
    mlp_layers: tuple[int, ...] = (64, 64, 64)
    recurrent: bool = True

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}; choose from {sorted(ENCODERS)}")
        if ENCODERS[self.encoder] is not None and self.image_key is None:
            raise ValueError(f"encoder {self.encoder!r} needs an image_key")
        if self.num_actions < 1:
            raise ValueError("num_actions must be positive")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        d = dict(d)
        d["vector_keys"] = tuple(d.get("vector_keys", ()))
        d["mlp_layers"] = tuple(d.get("mlp_layers", (64, 64, 64)))
        return cls(**d)


class ConvEncoder(nn.Module):
    """Conv stack + linear + ReLU. Input ``[N, H, W, C]`` (uint8 pixels are scaled to [0, 1])."""

    convs: ConvSpec
    feature_size: int
    relu_last: bool = True

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        if x.dtype == jnp.uint8:
            x = x.astype(jnp.float32) / 255.0
        for i, (features, kernel, stride) in enumerate(self.convs):
            x = nn.Conv(features, (kernel, kernel), (stride, stride), padding="VALID")(x)
            if i < len(self.convs) - 1 or self.relu_last:
                x = nn.relu(x)
        x = x.reshape((x.shape[0], -1))
        return nn.relu(nn.Dense(self.feature_size)(x))


class MLPEncoder(nn.Module):
    layers: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.layers:
            x = nn.relu(nn.Dense(width)(x))
        return x


def polar_embedding(goal: jax.Array) -> jax.Array:
    """(rho, phi) f32[N, 2] -> (rho, cos phi, sin phi) f32[N, 3]."""
    rho, phi = goal[..., 0:1], goal[..., 1:2]
    return jnp.concatenate([rho, jnp.cos(phi), jnp.sin(phi)], axis=-1)


class ActorCritic(nn.Module):
    """Encoder -> (GRU) -> linear actor and critic.

    ``__call__(obs, carry, start)``:
        obs: dict of ``[N, ...]`` arrays; carry: f32[N, hidden_size]; start: bool[N], True where
        ``obs`` is the first observation of an episode (the carry is zeroed there first).
    Returns ``(carry f32[N, hidden], pi: distrax.Categorical over num_actions, value f32[N])``.
    """

    config: NetConfig

    @nn.compact
    def __call__(
        self, obs: dict[str, jax.Array], carry: jax.Array, start: jax.Array
    ) -> tuple[jax.Array, distrax.Categorical, jax.Array]:
        cfg = self.config
        parts = []
        spec = ENCODERS[cfg.encoder]
        if spec is not None:
            convs, relu_last = spec
            encoder = ConvEncoder(convs, cfg.feature_size, relu_last, name="encoder")
            parts.append(encoder(obs[cfg.image_key]))
        if cfg.polar_key is not None:
            parts.append(polar_embedding(obs[cfg.polar_key].astype(jnp.float32)))
        for key in cfg.vector_keys:
            v = obs[key]
            v = v.astype(jnp.float32) / 255.0 if v.dtype == jnp.uint8 else v.astype(jnp.float32)
            parts.append(v.reshape((v.shape[0], -1)))
        x = jnp.concatenate(parts, axis=-1)
        if spec is None:
            x = MLPEncoder(cfg.mlp_layers, name="encoder")(x)
        if cfg.recurrent:
            carry = jnp.where(start[:, None], jnp.zeros_like(carry), carry)
            carry, x = nn.GRUCell(cfg.hidden_size, name="gru")(carry, x)
        logits = nn.Dense(
            cfg.num_actions, kernel_init=nn.initializers.orthogonal(0.01), name="actor"
        )(x)
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="critic")(x)
        return carry, distrax.Categorical(logits=logits), value[:, 0]

    def initial_carry(self, batch: int) -> jax.Array:
        """Zero recurrent state f32[batch, hidden_size] (width 1 when not recurrent)."""
        width = self.config.hidden_size if self.config.recurrent else 1
        return jnp.zeros((batch, width), jnp.float32)


def make_network(config: NetConfig) -> ActorCritic:
    return ActorCritic(config)


def init_params(
    network: ActorCritic, key: jax.Array, obs_spec: dict[str, jax.ShapeDtypeStruct]
) -> dict:
    """Initialise parameters from an observation spec with leaves ``[num_agents, ...]``."""
    dummy = {k: jnp.zeros(v.shape, v.dtype) for k, v in obs_spec.items()}
    n = next(iter(dummy.values())).shape[0]
    carry = network.initial_carry(n)
    return network.init(key, dummy, carry, jnp.ones((n,), bool))


def num_params(params: dict) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))
