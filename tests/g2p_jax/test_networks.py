import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_jax.networks import ActorCritic, Conv2D, NetConfig, init_params


@pytest.mark.parametrize(
    "encoder, shape, dtype, hidden",
    [("simple_cnn", (64, 64, 3), jnp.uint8, 32), ("grid_cnn", (32, 32, 2), jnp.float32, 16),
     ("nature_cnn", (96, 72, 1), jnp.uint8, 8), ("nature_cnn_k4", (84, 84, 3), jnp.uint8, 8)],
)
def test_actor_critic_shapes(encoder, shape, dtype, hidden):
    cfg = NetConfig(encoder=encoder, num_actions=4, image_key="img", polar_keys=("goal",),
                    hidden_size=hidden, feature_size=32)
    net = ActorCritic(cfg)
    spec = {"img": jax.ShapeDtypeStruct((1,) + shape, dtype),
            "goal": jax.ShapeDtypeStruct((1, 2), jnp.float32)}
    params = init_params(net, jax.random.PRNGKey(0), spec)
    n = 5
    obs = {"img": jnp.zeros((n,) + shape, dtype), "goal": jnp.ones((n, 2))}
    carry, pi, value = net.apply(params, obs, net.initial_carry(n), jnp.zeros(n, bool))
    chex.assert_shape(carry, (n, hidden))
    chex.assert_shape(pi.logits, (n, 4))
    chex.assert_shape(value, (n,))


def test_start_flag_zeroes_the_carry():
    cfg = NetConfig(encoder="mlp", num_actions=3, vector_keys=("v",), hidden_size=8)
    net = ActorCritic(cfg)
    params = init_params(net, jax.random.PRNGKey(0), {"v": jax.ShapeDtypeStruct((1, 4),
                                                                                jnp.float32)})
    obs = {"v": jnp.ones((2, 4))}
    junk = jnp.full((2, 8), 3.0)
    out_reset = net.apply(params, obs, junk, jnp.array([True, True]))
    out_zero = net.apply(params, obs, jnp.zeros((2, 8)), jnp.array([False, False]))
    chex.assert_trees_all_close(out_reset[0], out_zero[0])
    out_keep = net.apply(params, obs, junk, jnp.array([False, False]))
    assert not jnp.allclose(out_keep[0], out_zero[0])


def test_bad_configs_raise():
    with pytest.raises(ValueError, match="unknown encoder"):
        NetConfig(encoder="resnet", num_actions=4)
    with pytest.raises(ValueError, match="needs an image_key"):
        NetConfig(encoder="simple_cnn", num_actions=4)


def test_config_round_trips_through_dict():
    cfg = NetConfig(encoder="mlp", num_actions=5, vector_keys=("a", "b"), mlp_layers=(8, 8))
    assert NetConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("padding", ["VALID", "SAME"])
@pytest.mark.parametrize("kernel, stride, size", [pytest.param(8, 4, 36, marks=pytest.mark.slow),
                                                  (3, 2, 16), (4, 2, 13)])
def test_patch_convolution_equals_lax_convolution(padding, kernel, stride, size):
    x = jax.random.normal(jax.random.PRNGKey(0), (3, size, size + 2, 5))
    lax_conv = Conv2D(7, kernel, stride, padding, impl="lax")
    params = lax_conv.init(jax.random.PRNGKey(1), x)
    want = lax_conv.apply(params, x)
    for impl in ("patches", "hybrid", "s2d", "s2d_pad"):
        conv = Conv2D(7, kernel, stride, padding, impl=impl)
        np.testing.assert_allclose(conv.apply(params, x), want, rtol=1e-4, atol=1e-4)
    # The hybrid's hand-made gradient equals lax's.
    def loss(impl):
        return lambda p: (Conv2D(7, kernel, stride, padding, impl=impl).apply(p, x) ** 2).sum()
    g_lax, g_hybrid = jax.grad(loss("lax"))(params), jax.grad(loss("hybrid"))(params)
    chex.assert_trees_all_close(g_hybrid, g_lax, rtol=1e-3, atol=1e-3)
    # ... and so is its input gradient (what the layers below a conv receive).
    def loss_x(impl):
        return lambda x: (Conv2D(7, kernel, stride, padding, impl=impl).apply(params, x) ** 2).sum()
    chex.assert_trees_all_close(jax.grad(loss_x("hybrid"))(x), jax.grad(loss_x("lax"))(x),
                                rtol=1e-3, atol=1e-3)
    for impl in ("s2d", "s2d_pad"):
        chex.assert_trees_all_close(jax.grad(loss(impl))(params), g_lax, rtol=1e-3, atol=1e-3)
        chex.assert_trees_all_close(jax.grad(loss_x(impl))(x), jax.grad(loss_x("lax"))(x),
                                    rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("kernel, stride, size", [(8, 4, 256), (8, 4, 37), (4, 2, 63),
                                                  (4, 2, 30)])
def test_space_to_depth_conv_folds_blocks_into_channels(kernel, stride, size):
    """Where the kernel is a multiple of the stride, the s2d form runs one stride-1 conv with
    stride**2 times the channels and kernel/stride taps (the HLO shows it), and the result is
    lax's to float32 rounding, also for sizes the stride does not divide."""
    x = jax.random.uniform(jax.random.PRNGKey(0), (2, size, size, 3))
    lax_conv = Conv2D(5, kernel, stride, impl="lax")
    params = lax_conv.init(jax.random.PRNGKey(1), x)
    got = Conv2D(5, kernel, stride, impl="s2d").apply(params, x)
    np.testing.assert_allclose(got, lax_conv.apply(params, x), rtol=1e-4, atol=1e-4)
    hlo = jax.jit(Conv2D(5, kernel, stride, impl="s2d").apply).lower(params, x).as_text()
    taps = kernel // stride
    assert f"tensor<{taps}x{taps}x{stride * stride * 3}x5xf32>" in hlo


@pytest.mark.parametrize("padding, size", [("SAME", 100), ("SAME", 25), ("VALID", 15)])
def test_padded_space_to_depth_conv_folds_a_k3_s2_conv(padding, size):
    """``s2d_pad`` runs the grid expert's k3 s2 conv (SAME, odd and even sizes; VALID too) as a
    2x2 stride-1 conv over 4x the channels, equal to lax's."""
    x = jax.random.uniform(jax.random.PRNGKey(0), (2, size, size, 3))
    lax_conv = Conv2D(5, 3, 2, padding, impl="lax")
    params = lax_conv.init(jax.random.PRNGKey(1), x)
    conv = Conv2D(5, 3, 2, padding, impl="s2d_pad")
    np.testing.assert_allclose(conv.apply(params, x), lax_conv.apply(params, x),
                               rtol=1e-4, atol=1e-4)
    assert "tensor<2x2x12x5xf32>" in jax.jit(conv.apply).lower(params, x).as_text()


@pytest.mark.parametrize("backend, kernel_shape, grid_kernel_shape",
                         [("cpu", "8x8x3x5", "3x3x3x5"), ("gpu", "2x2x48x5", "2x2x12x5")])
def test_auto_conv_is_hybrid_on_cpu_and_s2d_pad_elsewhere(monkeypatch, backend, kernel_shape,
                                                          grid_kernel_shape):
    """``auto`` picks by backend: the CPU's hybrid keeps the 8x8x3 kernel and the grid
    expert's 3x3 SAME one; elsewhere the s2d_pad form folds them to 2x2x48 (SimpleCNN's first
    layer) and 2x2x12 (the expert's k3 s2 SAME conv)."""
    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    convs = [((8, 4, "VALID", 64), kernel_shape, "2x2x48x5"),
             ((3, 2, "SAME", 100), grid_kernel_shape, "2x2x12x5")]
    for (kernel, stride, padding, size), shape, folded in convs:
        x = jax.random.uniform(jax.random.PRNGKey(0), (2, size, size, 3))
        params = Conv2D(5, kernel, stride, padding, impl="lax").init(jax.random.PRNGKey(1), x)
        hlo = jax.jit(Conv2D(5, kernel, stride, padding).apply).lower(params, x).as_text()
        assert f"tensor<{shape}xf32>" in hlo
        if backend == "cpu":  # no folded kernel there
            assert f"tensor<{folded}xf32>" not in hlo


def test_bfloat16_compute_shares_params_and_stays_close_to_float32():
    """The same params run in bfloat16: the params tree is identical (float32), the features
    and heads come out float32, and the outputs differ from float32 only by bf16 rounding."""
    shape = (84, 84, 3)
    base = NetConfig(encoder="nature_cnn_k4", num_actions=5, image_key="img", core="none",
                     feature_size=32, conv_impl="lax")
    half = NetConfig(**{**base.to_dict(), "compute_dtype": "bfloat16"})
    spec = {"img": jax.ShapeDtypeStruct((1,) + shape, jnp.uint8)}
    params = init_params(ActorCritic(base), jax.random.PRNGKey(0), spec)
    params_half = init_params(ActorCritic(half), jax.random.PRNGKey(0), spec)
    chex.assert_trees_all_equal_shapes_and_dtypes(params, params_half)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(params_half))
    img = jax.random.randint(jax.random.PRNGKey(1), (6,) + shape, 0, 256).astype(jnp.uint8)
    outs = [ActorCritic(c).apply(params, {"img": img}, jnp.zeros((6, 1)), jnp.zeros(6, bool))
            for c in (base, half)]
    (_, pi32, v32), (_, pi16, v16) = outs
    assert pi16.logits.dtype == jnp.float32 and v16.dtype == jnp.float32
    # bf16 keeps 8 significant bits: relative error a few 1e-3 per op; not bit-equal.
    np.testing.assert_allclose(v16, v32, rtol=0.05, atol=0.02)
    assert not np.array_equal(np.asarray(v16), np.asarray(v32))
    with pytest.raises(ValueError, match="compute_dtype"):
        NetConfig(encoder="mlp", num_actions=2, compute_dtype="float16")


def test_feature_norm_gives_each_row_zero_mean_and_unit_variance():
    base = NetConfig(encoder="simple_cnn", num_actions=4, image_key="img", polar_keys=("goal",),
                     hidden_size=8, feature_size=32)
    spec = {"img": jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.uint8),
            "goal": jax.ShapeDtypeStruct((1, 2), jnp.float32)}
    obs = {"img": jax.random.randint(jax.random.PRNGKey(1), (6, 64, 64, 3), 0, 256
                                     ).astype(jnp.uint8),
           "goal": jnp.ones((6, 2))}
    plain = ActorCritic(base)
    normed = ActorCritic(dataclasses.replace(base, feature_norm=True))
    p_plain = init_params(plain, jax.random.PRNGKey(0), spec)
    p_norm = init_params(normed, jax.random.PRNGKey(0), spec)
    # The same encoder parameters, plus the norm's scale and bias (ones and zeros at init).
    assert set(p_norm["params"]) == set(p_plain["params"]) | {"feature_ln"}
    x = np.asarray(plain.apply(p_plain, obs, method=plain.encode))
    y = np.asarray(normed.apply(p_norm, obs, method=normed.encode))
    expect = (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + 1e-6)
    np.testing.assert_allclose(y, expect, rtol=1e-4, atol=1e-4)
    assert NetConfig.from_dict(base.to_dict()).feature_norm is False  # older configs: off
