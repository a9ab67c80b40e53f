"""``unroll``'s chunked, rematerialised encoding: the same losses and gradients as encoding every
frame at once, with less memory held by the gradient."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import pytest

from g2p_jax.networks import ActorCritic, NetConfig, init_params
from g2p_jax.rollout import unroll

T, N = 4, 6  # 24 frames: divisible by 2, 3, 4, 6, 8, 12 and 24, not by 5


def _setup(chunks: int, size: int = 36):
    cfg = NetConfig(encoder="simple_cnn", num_actions=4, image_key="rgb", polar_keys=("goal",),
                    hidden_size=16, feature_size=32, conv_widths=(8, 8, 8), conv_impl="lax",
                    encode_chunks=chunks)
    net = ActorCritic(cfg)
    spec = {"rgb": jax.ShapeDtypeStruct((1, size, size, 3), jnp.uint8),
            "goal": jax.ShapeDtypeStruct((1, 2), jnp.float32)}
    params = init_params(net, jax.random.key(0), spec)
    k1, k2, k3 = jax.random.split(jax.random.key(1), 3)
    obs = {"rgb": jax.random.randint(k1, (T, N, size, size, 3), 0, 256).astype(jnp.uint8),
           "goal": jax.random.normal(k2, (T, N, 2))}
    start = jax.random.bernoulli(k3, 0.3, (T, N))
    return net, params, obs, start, net.initial_carry(N)


def _loss(net, params, obs, start, carry):
    pi, value = unroll(net, params, obs, start, carry)
    # Every output enters the loss, so every frame's features get a gradient.
    return (pi.logits * jnp.arange(4.0)).sum() + jnp.square(value).sum()


@pytest.mark.parametrize("chunks", [2, 3, 24])
def test_chunked_encoding_gives_the_same_outputs_and_gradients(chunks):
    net1, params, obs, start, carry = _setup(1)
    netk = ActorCritic(dataclasses.replace(net1.config, encode_chunks=chunks))
    pi1, v1 = unroll(net1, params, obs, start, carry)
    pik, vk = unroll(netk, params, obs, start, carry)
    chex.assert_trees_all_close((pik.logits, vk), (pi1.logits, v1), atol=1e-5, rtol=1e-5)
    g1 = jax.grad(lambda p: _loss(net1, p, obs, start, carry))(params)
    gk = jax.grad(lambda p: _loss(netk, p, obs, start, carry))(params)
    chex.assert_trees_all_close(gk, g1, atol=1e-4, rtol=1e-4)


def test_chunked_encoding_holds_less_memory_in_the_gradient():
    def temp_bytes(chunks):
        net, params, obs, start, carry = _setup(chunks, size=64)
        grad = jax.jit(jax.grad(lambda p: _loss(net, p, obs, start, carry)))
        return grad.lower(params).compile().memory_analysis().temp_size_in_bytes

    # 8 chunks keep an eighth of the conv activations alive; allow for what does not shrink
    # (the recurrent core's residuals, the features, the parameter gradients).
    assert temp_bytes(8) < 0.5 * temp_bytes(1)


def test_chunks_that_do_not_divide_the_frames_are_refused():
    net, params, obs, start, carry = _setup(5)
    with pytest.raises(ValueError, match="does not divide"):
        unroll(net, params, obs, start, carry)
    with pytest.raises(ValueError, match="encode_chunks"):
        NetConfig(encoder="mlp", num_actions=2, vector_keys=("v",), encode_chunks=0)
