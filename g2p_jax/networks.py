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

    ``__call__`` is ``recur(encode(obs), carry, start)``; the two halves are separate methods so
    that a loss over a stored sequence encodes all T * N observations in one batched call and
    scans only the cheap recurrent part (on CPU a conv inside a scan is several times slower).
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
        if cfg.core != "none":
            self.gru = nn.GRUCell(cfg.hidden_size)
        bias = cfg.action_bias or (0.0,) * cfg.num_actions
        self.actor = nn.Dense(
            cfg.num_actions,
            kernel_init=nn.initializers.orthogonal(0.01),
            bias_init=lambda *_: jnp.asarray(bias, jnp.float32),
        )
        self.critic = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))

    def encode(self, obs: dict[str, jax.Array]) -> jax.Array:
        """Observation dict ``[N, ...]`` -> features f32[N, F]."""
        cfg = self.config
        parts = []
        if ENCODERS[cfg.encoder] is not None:
            parts.append(self.conv(obs[cfg.image_key]))
        for key in cfg.polar_keys:
            parts.append(polar_embedding(obs[key].astype(jnp.float32)))
        for key in cfg.vector_keys:
            v = obs[key]
            v = v.astype(jnp.float32) / 255.0 if v.dtype == jnp.uint8 else v.astype(jnp.float32)
            parts.append(v.reshape((v.shape[0], -1)))
        x = jnp.concatenate(parts, axis=-1)
        if ENCODERS[cfg.encoder] is None:
            x = self.mlp(x)
        return x

    def recur(
        self, x: jax.Array, carry: jax.Array, start: jax.Array
    ) -> tuple[jax.Array, distrax.Categorical, jax.Array]:
        """Features f32[N, F] -> (carry, pi, value), resetting the carry where ``start``."""
        if self.config.core != "none":
            carry = jnp.where(start[:, None], jnp.zeros_like(carry), carry)
            carry, x = self.gru(carry, x)
        logits = self.actor(x)
        value = self.critic(x)
        return carry, distrax.Categorical(logits=logits), value[:, 0]

    def __call__(
        self, obs: dict[str, jax.Array], carry: jax.Array, start: jax.Array
    ) -> tuple[jax.Array, distrax.Categorical, jax.Array]:
        return self.recur(self.encode(obs), carry, start)

    def initial_carry(self, batch: int) -> jax.Array:
        """Zero recurrent state f32[batch, hidden_size] (width 1 when not recurrent)."""
        width = self.config.hidden_size if self.config.core != "none" else 1
        return jnp.zeros((batch, width), jnp.float32)


def init_params(
    network: ActorCritic, key: jax.Array, obs_spec: dict[str, jax.ShapeDtypeStruct]
) -> dict:
    """Initialise parameters from an observation spec with leaves ``[num_agents, ...]``."""
    dummy = {k: jnp.zeros(v.shape, v.dtype) for k, v in obs_spec.items()}
    n = next(iter(dummy.values())).shape[0]
    carry = network.initial_carry(n)
    return network.init(key, dummy, carry, jnp.ones((n,), bool))
