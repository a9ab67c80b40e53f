"""g2p_envs.mjx_util.vmap_in_blocks: on a CPU, a vmap over more worlds than a block runs as a
map over blocks with the plain vmap's numbers, for pytrees in and out and unbatched arguments."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from g2p_envs.mjx_util import vmap_in_blocks

# The same numbers up to the order of a reduction's sum (XLA vectorises blocks differently).
same = functools.partial(np.testing.assert_allclose, rtol=1e-6)


def fn(x, params):
    return {"a": x * params["w"] + params["b"], "s": jnp.sum(x ** 2)}


def test_blocks_give_the_plain_vmaps_numbers():
    size = [16]
    blocked = vmap_in_blocks(fn, lambda: size[0])
    x = jax.random.normal(jax.random.PRNGKey(0), (40, 3))  # three blocks, the last padded
    params = {"w": jnp.arange(3.0), "b": jnp.ones(())}  # not batched
    got = jax.jit(jax.vmap(blocked, in_axes=(0, None)))(x, params)
    want = jax.jit(jax.vmap(fn, in_axes=(0, None)))(x, params)
    jax.tree.map(same, got, want)
    assert "length=3" in str(jax.make_jaxpr(jax.vmap(blocked, in_axes=(0, None)))(x, params))
    # Up to a block's worth of worlds (and unvmapped calls): no map.
    size[0] = 64
    assert "length=" not in str(jax.make_jaxpr(jax.vmap(blocked, in_axes=(0, None)))(x, params))
    jax.tree.map(same, blocked(x[0], params), fn(x[0], params))
    # A batched params pytree works too.
    many = {"w": jnp.ones((40, 3)), "b": jnp.zeros((40,))}
    size[0] = 16
    got = jax.vmap(blocked)(x, many)
    jax.tree.map(same, got, jax.vmap(fn)(x, many))
