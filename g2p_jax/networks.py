"""Encoders, recurrent core and actor-critic heads.

Every policy is a :class:`ActorCritic` built from a :class:`NetConfig` (a frozen, JSON-serialisable
dataclass, so checkpoints can rebuild the network as ``ActorCritic(config)``). Inputs are flat over
the batch: an observation dict whose leaves are ``[N, ...]`` with ``N = num_envs * num_agents``;
the rollout code folds the agent axis into the batch, which is what parameter sharing across agents
means.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp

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

# name -> (conv layers, ReLU after the last conv?, padding); None for the MLP encoder.
ENCODERS: dict[str, tuple[tuple[tuple[int, int, int], ...], bool, str] | None] = {
    # habitat's SimpleCNN has no ReLU after its last conv.
    "simple_cnn": (SIMPLE_CNN, False, "VALID"),
    # SAME padding: the map's border cells matter, and small maps (16x16) still fit four blocks.
    "grid_cnn": (GRID_CNN, True, "SAME"),
    "nature_cnn": (NATURE_CNN, True, "VALID"),
    "nature_cnn_k4": (NATURE_CNN_K4, True, "VALID"),
    "mlp": None,
}


CORES = ("gru", "lstm", "none")
COMMS = ("mean", "talk_reply")

COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Static description of a policy network.

    Attributes:
        encoder: a key of :data:`ENCODERS` ("simple_cnn", "grid_cnn", "nature_cnn",
            "nature_cnn_k4", "mlp").
        num_actions: size of the categorical action distribution.
        image_key: observation key fed to the conv encoder (e.g. "rgb", "map"); ``None`` for mlp.
        polar_keys: observation keys holding (rho, phi) polar coordinates, each embedded as
            (rho, cos phi, sin phi) and concatenated to the visual feature.
        vector_keys: further float observation keys concatenated as they are (mlp input).
        conv_widths: output channels of the encoder's conv layers, overriding the
            architecture's (same length); ``None`` keeps the paper's widths. Small presets narrow
            the convs to fit a CPU budget.
        feature_size: width of the encoder's final linear layer.
        hidden_size: width of the recurrent core (ignored for ``core="none"``).
        mlp_layers: widths of the mlp encoder's linear layers.
        core: the recurrent core between encoder and heads: "gru", "lstm" or "none"
            (feed-forward).
        conv_impl: "auto", "lax", "patches", "hybrid", "s2d" or "s2d_pad" (see :class:`Conv2D`; same
            params).
        action_bias: initial bias of the actor's logits (one per action), i.e. the initial
            policy's log-prior over actions; ``None`` for zeros (a uniform initial policy).
        compute_dtype: "float32" or "bfloat16": the dtype the encoder's convs and linear layers
            compute in (params stay float32; the features, GRU and heads are float32).
        encode_chunks: a loss over stored sequences (:func:`g2p_jax.rollout.unroll`) encodes
            its T * n frames in this many sequential chunks, each rematerialised in the
            backward pass, so the gradient holds one chunk's conv activations at a time instead
            of all of them; the same result for about one more encoder forward per gradient.
            1 encodes all frames in one batch.
        joint: the policy is one distribution over the joint actions of all agents of an
            environment (:class:`JointActorCritic`) rather than one per agent with shared
            parameters (:class:`ActorCritic`).
        mixture_components: for a joint policy, the number of products of per-agent marginals
            it mixes (1: independent marginals).
        comm: a joint policy's communication between its agents' states: ``"mean"`` (one
            round: each agent's state with the mean of all agents') or ``"talk_reply"``
            (cordial-sync's SYNC: two rounds, talk then reply, each agent saying a soft choice
            among ``comm_symbols`` symbols whose ``comm_size``-d embeddings the others hear,
            with a residual update of its state; the mixture weights are read from all
            agents' replies).
        comm_symbols, comm_size: the vocabulary size and symbol embedding width of
            ``"talk_reply"``.
        component_init_scale: gain of the orthogonal init of a joint policy's component
            logits. The default 0.01 (the usual small policy-head init) starts every
            component at nearly the same marginals, so they receive nearly the same gradients
            and may not separate (FurnMove's SYNC net fitted to CORDIAL alone stalls at 0.01
            and not at 1.0 or 3.0: results/furnmove/cordial-fit/).
        cell_embedding: > 0: the image is a grid of binary cell vectors (``[N, H, W, C]``),
            each cell embedded as the mean of the embeddings (``C x cell_embedding``) of its
            set channels before the convs (cordial-sync's grid agents); 0: the image as it is.
        feature_norm: a LayerNorm over the encoder's features before the core. Small frames
            of a mostly static scene give features that barely vary across states at
            initialisation; normalised, the state-dependent part reaches the core and heads
            at unit scale (see results/predator_prey/README.md, the student plateau).
    """

    encoder: str
    num_actions: int
    image_key: str | None = None
    polar_keys: tuple[str, ...] = ()
    vector_keys: tuple[str, ...] = ()
    conv_widths: tuple[int, ...] | None = None
    feature_size: int = 512
    hidden_size: int = 512
    mlp_layers: tuple[int, ...] = (64, 64, 64)
    core: str = "gru"
    conv_impl: str = "auto"
    action_bias: tuple[float, ...] | None = None
    compute_dtype: str = "float32"
    encode_chunks: int = 1
    joint: bool = False
    mixture_components: int = 1
    comm: str = "mean"
    comm_symbols: int = 2
    comm_size: int = 16
    component_init_scale: float = 0.01
    cell_embedding: int = 0
    feature_norm: bool = False

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}; choose from {sorted(ENCODERS)}")
        if ENCODERS[self.encoder] is not None and self.image_key is None:
            raise ValueError(f"encoder {self.encoder!r} needs an image_key")
        if self.core not in CORES:
            raise ValueError(f"unknown core {self.core!r}; choose from {CORES}")
        if self.num_actions < 1:
            raise ValueError("num_actions must be positive")
        if self.compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(f"compute_dtype {self.compute_dtype!r}: choose from "
                             f"{sorted(COMPUTE_DTYPES)}")
        if self.comm not in COMMS:
            raise ValueError(f"unknown comm {self.comm!r}; choose from {COMMS}")
        if self.cell_embedding < 0 or (self.cell_embedding and ENCODERS[self.encoder] is None):
            raise ValueError("cell_embedding needs a conv encoder and must be >= 0")
        if self.mixture_components < 1:
            raise ValueError(f"mixture_components must be >= 1, got {self.mixture_components}")
        if not self.component_init_scale > 0:
            raise ValueError(f"component_init_scale must be > 0, got {self.component_init_scale}")
        if self.encode_chunks < 1:
            raise ValueError(f"encode_chunks must be >= 1, got {self.encode_chunks}")
        if self.action_bias is not None and len(self.action_bias) != self.num_actions:
            raise ValueError("action_bias needs one value per action")
        spec = ENCODERS[self.encoder]
        if self.conv_widths is not None and (spec is None or len(self.conv_widths) != len(spec[0])):
            raise ValueError(
                f"conv_widths {self.conv_widths} do not match encoder {self.encoder!r}"
            )

    @property
    def convs(self) -> tuple[tuple[int, int, int], ...]:
        """(features, kernel, stride) of the conv layers, with ``conv_widths`` applied."""
        spec = ENCODERS[self.encoder]
        if spec is None:
            return ()
        widths = self.conv_widths or tuple(f for f, _, _ in spec[0])
        return tuple((w, k, s) for w, (_, k, s) in zip(widths, spec[0], strict=True))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        d = dict(d)
        # Configs saved before ``core`` and ``polar_keys`` existed.
        if "recurrent" in d:
            d["core"] = "gru" if d.pop("recurrent") else "none"
        if "polar_key" in d:
            key = d.pop("polar_key")
            d["polar_keys"] = () if key is None else (key,)
        d["polar_keys"] = tuple(d.get("polar_keys", ()))
        d["vector_keys"] = tuple(d.get("vector_keys", ()))
        d["mlp_layers"] = tuple(d.get("mlp_layers", (64, 64, 64)))
        for key in ("conv_widths", "action_bias"):
            if d.get(key) is not None:
                d[key] = tuple(d[key])
        return cls(**d)


def _same_padding(size: int, kernel: int, stride: int) -> tuple[int, int]:
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def image_patches(x: jax.Array, kernel: int, stride: int) -> jax.Array:
    """[N, H, W, C] -> [N, H', W', kernel * kernel * C] (VALID), ordered (row, col, channel)
    like a flattened ``[k, k, C, F]`` conv kernel, from strided slices only."""
    n, h, w, c = x.shape
    ho, wo = (h - kernel) // stride + 1, (w - kernel) // stride + 1
    cols = [
        x[:, i : i + stride * (ho - 1) + 1 : stride, j : j + stride * (wo - 1) + 1 : stride, :]
        for i in range(kernel)
        for j in range(kernel)
    ]
    return jnp.concatenate(cols, axis=-1)


def _pad_same(x: jax.Array, kernel: int, stride: int) -> jax.Array:
    pads = [(0, 0), _same_padding(x.shape[1], kernel, stride),
            _same_padding(x.shape[2], kernel, stride), (0, 0)]
    return jnp.pad(x, pads)


def _lax_conv(x: jax.Array, w: jax.Array, stride: int, padding: str) -> jax.Array:
    return jax.lax.conv_general_dilated(
        x, w, (stride, stride), padding, dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def _patch_conv(x: jax.Array, w: jax.Array, stride: int, padding: str) -> jax.Array:
    if padding == "SAME":
        x = _pad_same(x, w.shape[0], stride)
    return image_patches(x, w.shape[0], stride) @ w.reshape((-1, w.shape[-1]))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _hybrid_conv(x: jax.Array, w: jax.Array, stride: int, padding: str) -> jax.Array:
    return _lax_conv(x, w, stride, padding)


def _hybrid_fwd(x, w, stride, padding):
    return _lax_conv(x, w, stride, padding), (x, w)


def _hybrid_bwd(stride, padding, residuals, g):
    x, w = residuals
    _, vjp = jax.vjp(lambda x, w: _patch_conv(x, w, stride, padding), x, w)
    return vjp(g)


_hybrid_conv.defvjp(_hybrid_fwd, _hybrid_bwd)


def _space_to_depth_conv(x: jax.Array, w: jax.Array, stride: int, padding: str) -> jax.Array:
    """A strided VALID conv whose kernel is a multiple of its stride ``s``, run as a stride-1
    conv over ``s x s`` blocks folded into channels: the same sums, regrouped. A 3-channel
    k8 s4 conv becomes a 48-channel k2 s1 one; why try it: 3 input channels leave a GPU's
    tensor cores mostly idle. On one H100 it doubled GridToPix's training rate at 256x256 in
    bfloat16 (72.9k against 37.4k frames/s, ``results/bench/*-train-pix256.md``). Other convs
    run as ``lax``."""
    k, s = w.shape[0], stride
    if padding != "VALID" or s == 1 or k % s:
        return _lax_conv(x, w, stride, padding)
    n, h, wd, c = x.shape
    # The rows and columns a VALID conv reads: (out - 1) * s + k, a multiple of s here.
    hc, wc = ((h - k) // s + k // s) * s, ((wd - k) // s + k // s) * s
    x = x[:, :hc, :wc].reshape(n, hc // s, s, wc // s, s, c)
    x = x.transpose(0, 1, 3, 2, 4, 5).reshape(n, hc // s, wc // s, s * s * c)
    w = w.reshape(k // s, s, k // s, s, c, -1).transpose(0, 2, 1, 3, 4, 5)
    return _lax_conv(x, w.reshape(k // s, k // s, s * s * c, -1), 1, "VALID")


def _padded_space_to_depth_conv(x: jax.Array, w: jax.Array, stride: int, padding: str
                                ) -> jax.Array:
    """Any strided conv as ``s2d``: SAME becomes explicit zero padding, and a kernel that is
    not a multiple of the stride gets zero taps (and the input zero rows) appended up to the
    next multiple, which adds products of zeros but no new terms. The grid expert's k3 s2 SAME
    convs become k4 s2 VALID ones (16/9 the multiplies) over 4x the channels; why try it: its
    first conv reads a map of a few channels, which leaves tensor cores mostly idle."""
    k, s = w.shape[0], stride
    if s == 1:
        return _lax_conv(x, w, stride, padding)
    if padding == "SAME":
        x = _pad_same(x, k, s)
    kp = -(-k // s) * s
    if kp != k:
        w = jnp.pad(w, ((0, kp - k), (0, kp - k), (0, 0), (0, 0)))
        x = jnp.pad(x, ((0, 0), (0, kp - k), (0, kp - k), (0, 0)))
    return _space_to_depth_conv(x, w, s, "VALID")


CONV_IMPLS = {"lax": _lax_conv, "patches": _patch_conv, "hybrid": _hybrid_conv,
              "s2d": _space_to_depth_conv, "s2d_pad": _padded_space_to_depth_conv}


class Conv2D(nn.Module):
    """A 2-D convolution (params ``kernel`` f32[k, k, C, F], ``bias`` f32[F]) with
    interchangeable implementations over the same params, so a checkpoint moves between them:

    - ``"lax"``: ``lax.conv_general_dilated`` forward and backward;
    - ``"patches"``: strided slices + one matmul;
    - ``"hybrid"``: ``lax`` forward, the patch form's gradient. XLA's CPU backend runs a
      convolution's gradient inside a ``while`` loop (every ``lax.scan`` of updates) 20-100x
      slower than outside one, while its forward conv is fine; the matmul-form gradient has no
      such cliff;
    - ``"s2d"``: a strided VALID conv whose kernel is a multiple of its stride as a stride-1
      ``lax`` conv over space-to-depth blocks (more channels, smaller kernel); others as
      ``lax``. Twice ``lax``'s speed for SimpleCNN at 256x256 on an H100 (bfloat16);
    - ``"s2d_pad"``: every strided conv as ``s2d``, SAME padding and kernels that are not a
      multiple of the stride included (zero padding, zero taps); stride 1 as ``lax``;
    - ``"auto"``: ``"hybrid"`` when the default backend is the CPU, else ``"s2d_pad"`` (for
      SimpleCNN's VALID convs, whose kernels are multiples of their strides, the same
      computation as ``"s2d"``).
    """

    features: int
    kernel: int
    stride: int
    padding: str = "VALID"
    impl: str = "auto"
    dtype: jnp.dtype = jnp.float32  # compute dtype; params are float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k = self.kernel
        w = self.param(
            "kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], self.features)
        )
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        impl = self.impl
        if impl == "auto":
            # On one H100 (bfloat16): the s2d fold ran GridToPix at 256x256 1.95x faster than
            # lax, and s2d_pad, which also folds the grid expert's k3 s2 SAME convs, ran the
            # expert 1.18x faster than lax (results/bench/*-train-expert-convs*.md).
            impl = "hybrid" if jax.default_backend() == "cpu" else "s2d_pad"
        if impl not in CONV_IMPLS:
            raise ValueError(f"unknown conv impl {impl!r}; choose from {sorted(CONV_IMPLS)}")
        x, w, b = (a.astype(self.dtype) for a in (x, w, b))
        return CONV_IMPLS[impl](x, w, self.stride, self.padding) + b


class ConvEncoder(nn.Module):
    """Conv stack + linear + ReLU. Input ``[N, H, W, C]`` (uint8 pixels are scaled to [0, 1]);
    output f32[N, feature_size] (computed in ``dtype``, returned as float32)."""

    convs: ConvSpec
    feature_size: int
    relu_last: bool = True
    padding: str = "VALID"
    impl: str = "auto"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        if x.dtype == jnp.uint8:
            x = x.astype(jnp.float32) / 255.0
        for i, (features, kernel, stride) in enumerate(self.convs):
            x = Conv2D(features, kernel, stride, self.padding, self.impl, self.dtype)(x)
            if i < len(self.convs) - 1 or self.relu_last:
                x = nn.relu(x)
        x = x.reshape((x.shape[0], -1))
        x = nn.Dense(self.feature_size, dtype=self.dtype)(x)
        return nn.relu(x).astype(jnp.float32)


class MLPEncoder(nn.Module):
    layers: Sequence[int]
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.layers:
            x = nn.relu(nn.Dense(width, dtype=self.dtype)(x))
        return x.astype(jnp.float32)


class CellEmbedding(nn.Module):
    """Binary cell vectors ``[N, H, W, C]`` (any dtype, 0/1) -> f32[N, H, W, D]: each cell the
    mean of the learned embeddings (``C x D``) of its set channels (zeros for an empty cell)."""

    size: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = x.astype(jnp.float32)
        table = self.param("embedding", nn.initializers.normal(1.0), (x.shape[-1], self.size))
        return (x @ table) / jnp.maximum(x.sum(-1, keepdims=True), 1.0)


def polar_embedding(goal: jax.Array) -> jax.Array:
    """(rho, phi) f32[N, 2] -> (rho, cos phi, sin phi) f32[N, 3]."""
    rho, phi = goal[..., 0:1], goal[..., 1:2]
    return jnp.concatenate([rho, jnp.cos(phi), jnp.sin(phi)], axis=-1)


Carry = Any  # a recurrent state: a pytree of arrays with leading row axis [N, ...]


def reset_carry(carry: Carry, start: jax.Array) -> Carry:
    """``carry`` with the rows where ``start`` (bool[N]) zeroed; leaves are ``[N, ...]``."""
    return jax.tree.map(
        lambda c: jnp.where(start.reshape(start.shape + (1,) * (c.ndim - start.ndim)),
                            jnp.zeros_like(c), c),
        carry,
    )


def joint_index(actions: jax.Array, num_actions: int) -> jax.Array:
    """int32[..., A] per-agent actions -> int32[...] joint indices
    ``sum_a x_a * n ** (A - 1 - a)`` (agent 0 most significant)."""
    weights = num_actions ** jnp.arange(actions.shape[-1] - 1, -1, -1)
    return (actions * weights).sum(-1).astype(jnp.int32)


def joint_actions(index: jax.Array, num_agents: int, num_actions: int) -> jax.Array:
    """int32[...] joint indices -> int32[..., A] per-agent actions (inverse of
    :func:`joint_index`)."""
    weights = num_actions ** jnp.arange(num_agents - 1, -1, -1)
    return ((index[..., None] // weights) % num_actions).astype(jnp.int32)


class JointCategorical(distrax.Distribution):
    """A categorical distribution over the joint actions of ``A`` agents with ``n`` actions
    each: batch shape ``[...]``, events int32[..., A].

    It is parameterised by the log-probabilities (or probabilities) of the ``n ** A`` joint
    actions, f32[..., n ** A], joint index ``sum_a x_a * n ** (A - 1 - a)`` (agent 0 most
    significant). :attr:`flat` is the same distribution over joint indices, which is what
    cross-entropies, KLs and teacher targets compare.
    """

    def __init__(self, num_agents: int, num_actions: int, logits: jax.Array | None = None,
                 probs: jax.Array | None = None):
        super().__init__()
        self.num_agents = num_agents
        self.num_actions = num_actions
        self.flat = distrax.Categorical(logits=logits, probs=probs)

    @property
    def event_shape(self) -> tuple[int, ...]:
        return (self.num_agents,)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.flat.batch_shape

    def encode(self, actions: jax.Array) -> jax.Array:
        """int32[..., A] per-agent actions -> int32[...] joint indices."""
        return joint_index(actions, self.num_actions)

    def decode(self, index: jax.Array) -> jax.Array:
        """int32[...] joint indices -> int32[..., A] per-agent actions."""
        return joint_actions(index, self.num_agents, self.num_actions)

    def _sample_n(self, key: jax.Array, n: int) -> jax.Array:
        return self.decode(self.flat.sample(seed=key, sample_shape=n))

    def log_prob(self, value: jax.Array) -> jax.Array:
        return self.flat.log_prob(self.encode(value))

    def entropy(self) -> jax.Array:
        return self.flat.entropy()

    def mode(self) -> jax.Array:
        return self.decode(self.flat.mode())

    def marginals(self) -> jax.Array:
        """f32[..., A, n]: each agent's marginal action probabilities."""
        probs = self.flat.probs.reshape(
            self.flat.probs.shape[:-1] + (self.num_actions,) * self.num_agents)
        lead = probs.ndim - self.num_agents
        return jnp.stack([
            probs.sum(tuple(lead + b for b in range(self.num_agents) if b != a))
            for a in range(self.num_agents)
        ], axis=-2)


def flat_distribution(pi: distrax.Distribution) -> distrax.Categorical:
    """``pi`` as a categorical over one flat index per row: itself for a per-agent
    :class:`distrax.Categorical`, :attr:`JointCategorical.flat` for a joint one. Teacher
    targets, cross-entropies and agreement compare these."""
    return pi.flat if isinstance(pi, JointCategorical) else pi


class _Trunk(nn.Module):
    """The encoder and recurrent core that every policy shares.

    ``features(obs)``: dict of ``[N, ...]`` -> f32[N, F]; ``core(x, carry, start)``: f32[N, F],
    carry, bool[N] -> (carry, f32[N, H]) with the carry zeroed where ``start`` first (the
    identity for ``core="none"``).
    """

    config: NetConfig

    def setup(self) -> None:
        cfg = self.config
        spec = ENCODERS[cfg.encoder]
        if spec is not None:
            _, relu_last, padding = spec
            self.conv = ConvEncoder(cfg.convs, cfg.feature_size, relu_last, padding, cfg.conv_impl,
                                    COMPUTE_DTYPES[cfg.compute_dtype])
        else:
            self.mlp = MLPEncoder(cfg.mlp_layers, COMPUTE_DTYPES[cfg.compute_dtype])
        if cfg.cell_embedding:
            self.cell_embed = CellEmbedding(cfg.cell_embedding)
        if cfg.feature_norm:
            self.feature_ln = nn.LayerNorm()
        if cfg.core == "gru":
            self.gru = nn.GRUCell(cfg.hidden_size)
        elif cfg.core == "lstm":
            self.lstm = nn.OptimizedLSTMCell(cfg.hidden_size)

    def features(self, obs: dict[str, jax.Array]) -> jax.Array:
        cfg = self.config
        parts = []
        if ENCODERS[cfg.encoder] is not None:
            image = obs[cfg.image_key]
            parts.append(self.conv(self.cell_embed(image) if cfg.cell_embedding else image))
        for key in cfg.polar_keys:
            parts.append(polar_embedding(obs[key].astype(jnp.float32)))
        for key in cfg.vector_keys:
            v = obs[key]
            v = v.astype(jnp.float32) / 255.0 if v.dtype == jnp.uint8 else v.astype(jnp.float32)
            parts.append(v.reshape((v.shape[0], -1)))
        x = jnp.concatenate(parts, axis=-1)
        if ENCODERS[cfg.encoder] is None:
            x = self.mlp(x)
        return self.feature_ln(x) if cfg.feature_norm else x

    def core(self, x: jax.Array, carry: Carry, start: jax.Array) -> tuple[Carry, jax.Array]:
        if self.config.core == "none":
            return carry, x
        cell = self.gru if self.config.core == "gru" else self.lstm
        return cell(reset_carry(carry, start), x)

    def initial_carry(self, batch: int) -> Carry:
        """Zero recurrent state for ``batch`` rows: f32[batch, H] (GRU), a pair of them
        ``(c, h)`` (LSTM), or f32[batch, 1] (no core: a placeholder)."""
        cfg = self.config
        if cfg.core == "none":
            return jnp.zeros((batch, 1), jnp.float32)
        zeros = jnp.zeros((batch, cfg.hidden_size), jnp.float32)
        return (zeros, zeros) if cfg.core == "lstm" else zeros

    def _actor_bias(self, repeats: int = 1):
        bias = self.config.action_bias or (0.0,) * self.config.num_actions
        return lambda *_: jnp.tile(jnp.asarray(bias, jnp.float32), repeats)


class ActorCritic(_Trunk):
    """A policy shared over agents: encoder -> recurrent core -> linear actor and critic, one
    row per (environment, agent).

    ``__call__(obs, carry, start)``:
        obs: dict of ``[N, ...]`` arrays (``N = B * A``: agents folded into the batch, which is
        what parameter sharing means); carry: pytree of ``[N, ...]`` (:meth:`initial_carry`);
        start: bool[N], True where ``obs`` is the first observation of an episode (the carry
        is zeroed there first).
    Returns ``(carry, pi: distrax.Categorical over num_actions with batch [N], value f32[N])``.

    ``__call__`` is ``recur(encode(obs), carry, start)``; the two halves are separate methods so
    that a loss over a stored sequence encodes all T * N observations in one batched call and
    scans only the cheap recurrent part (on CPU a conv inside a scan is several times slower).
    """

    joint = False

    def setup(self) -> None:
        super().setup()
        self.actor = nn.Dense(
            self.config.num_actions,
            kernel_init=nn.initializers.orthogonal(0.01),
            bias_init=self._actor_bias(),
        )
        self.critic = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))

    def encode(self, obs: dict[str, jax.Array]) -> jax.Array:
        """Observation dict ``[N, ...]`` -> features f32[N, F]."""
        return self.features(obs)

    def recur(
        self, x: jax.Array, carry: Carry, start: jax.Array
    ) -> tuple[Carry, distrax.Categorical, jax.Array]:
        """Features f32[N, F] -> (carry, pi, value), resetting the carry where ``start``."""
        carry, x = self.core(x, carry, start)
        logits = self.actor(x)
        value = self.critic(x)
        return carry, distrax.Categorical(logits=logits), value[:, 0]

    def __call__(
        self, obs: dict[str, jax.Array], carry: Carry, start: jax.Array
    ) -> tuple[Carry, distrax.Categorical, jax.Array]:
        return self.recur(self.encode(obs), carry, start)


class _Speaker(nn.Module):
    """One round of cordial-sync's communication over states f32[B, A, H]: each agent says a
    soft choice among ``symbols`` symbols (the softmax-weighted mean of their learned
    ``size``-d embeddings), hears the mean of the other agents' messages and updates its state
    by a residual MLP on (state, heard). Returns the new states (and the messages,
    f32[B, A, size], with ``return_messages``)."""

    symbols: int
    size: int

    @nn.compact
    def __call__(self, h: jax.Array, return_messages: bool = False):
        a = h.shape[1]
        probs = jax.nn.softmax(nn.Dense(self.symbols)(h))  # [B, A, S]
        table = self.param("symbols", nn.initializers.normal(1.0), (self.symbols, self.size))
        said = probs @ table  # [B, A, D]
        total = said.sum(axis=1, keepdims=True)
        heard = (total - said) / max(a - 1, 1)
        x = jnp.concatenate([h, heard], axis=-1)
        update = nn.Dense(h.shape[-1])(nn.relu(nn.Dense(h.shape[-1])(x)))
        h = h + update
        return (h, said) if return_messages else h


class JointActorCritic(_Trunk):
    """A policy over the joint actions of all ``A`` agents of an environment, one row per
    environment: the per-agent encoder and recurrent core (shared parameters, plus a one-hot
    agent id), communication (``comm``: one round with the mean of all agents' states, or
    cordial-sync's talk and reply rounds of :class:`_Speaker`), and an actor that is a mixture
    of ``K = mixture_components`` products of per-agent marginals (cordial-sync's SYNC: one
    component is picked with shared randomness, then each agent samples from its own
    marginal), with mixture weights from all agents' states (from their replies with
    ``"talk_reply"``). With ``K = 1`` it is a product of independent marginals. The critic is
    per agent.

    ``__call__(obs, carry, start)``:
        obs: dict of ``[B, A, ...]``; carry: pytree of ``[B, A, ...]``
        (``initial_carry(B * A)`` reshaped: see :meth:`initial_carry`); start: bool[B].
    Returns ``(carry, pi: JointCategorical with batch [B] and events int32[B, A],
    value f32[B, A])``. The joint support has ``num_actions ** A`` entries.
    """

    joint = True

    def setup(self) -> None:
        super().setup()
        cfg = self.config
        k = cfg.mixture_components
        width = cfg.hidden_size if cfg.core != "none" else None
        if cfg.comm == "mean":
            self.comm = nn.Dense(width or 64)
        else:
            self.talk = _Speaker(cfg.comm_symbols, cfg.comm_size)
            self.reply = _Speaker(cfg.comm_symbols, cfg.comm_size)
            self.mixture_mlp = MLPEncoder((64, 64))
        self.components = nn.Dense(
            k * cfg.num_actions, kernel_init=nn.initializers.orthogonal(cfg.component_init_scale),
            bias_init=self._actor_bias(k),
        )
        self.mixture = nn.Dense(k, kernel_init=nn.initializers.orthogonal(0.01))
        self.critic = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))

    def encode(self, obs: dict[str, jax.Array]) -> jax.Array:
        """Observation dict ``[B, A, ...]`` -> features f32[B, A, F + A] (the encoder's
        features of every agent, with its one-hot id)."""
        b, a = jax.tree.leaves(obs)[0].shape[:2]
        x = self.features(jax.tree.map(lambda v: v.reshape((b * a,) + v.shape[2:]), obs))
        x = x.reshape((b, a) + x.shape[1:])
        ids = jnp.broadcast_to(jnp.eye(a, dtype=x.dtype), (b, a, a))
        return jnp.concatenate([x, ids], axis=-1)

    def recur(
        self, x: jax.Array, carry: Carry, start: jax.Array
    ) -> tuple[Carry, JointCategorical, jax.Array]:
        """Features f32[B, A, F'] -> (carry, pi, value f32[B, A])."""
        b, a = x.shape[:2]
        n, k = self.config.num_actions, self.config.mixture_components
        rows = lambda t: t.reshape((b * a,) + t.shape[2:])  # noqa: E731
        carry, h = self.core(rows(x), jax.tree.map(rows, carry), jnp.repeat(start, a))
        carry = jax.tree.map(lambda c: c.reshape((b, a) + c.shape[1:]), carry)
        h = h.reshape((b, a) + h.shape[1:])
        if self.config.comm == "mean":
            heard = jnp.broadcast_to(h.mean(axis=1, keepdims=True), h.shape)
            z = nn.relu(self.comm(jnp.concatenate([h, heard], axis=-1)))  # [B, A, H]
            mixture_input = z.reshape(b, -1)
        else:
            z = self.talk(h)
            z, replies = self.reply(z, return_messages=True)
            mixture_input = self.mixture_mlp(replies.reshape(b, -1))
        comp = jax.nn.log_softmax(self.components(z).reshape(b, a, k, n))  # [B, A, K, n]
        log_w = jax.nn.log_softmax(self.mixture(mixture_input))  # [B, K]
        # log p(x) = logsumexp_k [log w_k + sum_a log p_ak(x_a)] over the n ** A joint actions.
        joint = log_w.reshape((b, k) + (1,) * a)
        for i in range(a):
            shape = [b, k] + [1] * a
            shape[2 + i] = n
            joint = joint + comp[:, i].reshape(shape)
        logits = jax.nn.logsumexp(joint, axis=1).reshape(b, n**a)
        value = self.critic(z)[..., 0]
        return carry, JointCategorical(a, n, logits=logits), value

    def __call__(
        self, obs: dict[str, jax.Array], carry: Carry, start: jax.Array
    ) -> tuple[Carry, JointCategorical, jax.Array]:
        return self.recur(self.encode(obs), carry, start)

    def initial_carry(self, batch: int, num_agents: int = 1) -> Carry:
        """Zero recurrent state for ``batch`` environments of ``num_agents`` agents: leaves
        ``[batch, num_agents, ...]``."""
        flat = super().initial_carry(batch * num_agents)
        return jax.tree.map(lambda c: c.reshape((batch, num_agents) + c.shape[1:]), flat)


Policy = ActorCritic | JointActorCritic


def make_policy(config: NetConfig) -> Policy:
    """The policy module a :class:`NetConfig` describes: :class:`JointActorCritic` when
    ``config.joint``, else :class:`ActorCritic`."""
    return JointActorCritic(config) if config.joint else ActorCritic(config)


def initial_carry(policy: Policy, num_envs: int, num_agents: int) -> Carry:
    """``policy``'s zero recurrent state for ``num_envs`` environments: leaves ``[num_envs,
    num_agents, ...]`` for a joint policy, ``[num_envs * num_agents, ...]`` otherwise."""
    if policy.joint:
        return policy.initial_carry(num_envs, num_agents)
    return policy.initial_carry(num_envs * num_agents)


def check_image_size(config: NetConfig, shape: Sequence[int]) -> None:
    """Raises ValueError naming the layer when an image of ``shape`` (``[H, W, C]``) is too
    small for the conv encoder of ``config`` (a VALID conv that would output nothing)."""
    spec = ENCODERS[config.encoder]
    if spec is None:
        return
    h, w = shape[0], shape[1]
    for i, (_, kernel, stride) in enumerate(config.convs):
        if spec[2] == "VALID":
            h, w = (h - kernel) // stride + 1, (w - kernel) // stride + 1
        else:
            h, w = -(-h // stride), -(-w // stride)
        if h < 1 or w < 1:
            raise ValueError(f"a {shape[0]}x{shape[1]} {config.image_key!r} image is too small "
                             f"for encoder {config.encoder!r}: conv {i + 1} of "
                             f"{len(config.convs)} (kernel {kernel}, stride {stride}) would "
                             "output no pixels")


def init_params(
    network: Policy, key: jax.Array, obs_spec: dict[str, jax.ShapeDtypeStruct]
) -> dict:
    """Initialise parameters from one environment's observation spec (leaves
    ``[num_agents, ...]``); an image too small for the encoder is a ValueError."""
    if network.config.image_key is not None and network.config.image_key in obs_spec:
        check_image_size(network.config, obs_spec[network.config.image_key].shape[1:])
    dummy = {k: jnp.zeros(v.shape, v.dtype) for k, v in obs_spec.items()}
    a = next(iter(dummy.values())).shape[0]
    if network.joint:
        dummy = jax.tree.map(lambda v: v[None], dummy)
    rows = 1 if network.joint else a
    return network.init(key, dummy, initial_carry(network, 1, a), jnp.ones((rows,), bool))
