"""MJX helpers shared by the physics tasks (predator-prey, football).

:func:`import_mjx` imports ``mujoco.mjx`` quietly. :func:`vmap_in_blocks`: vmapping MJX steps on a
CPU in blocks of worlds, one block after another.

On XLA's CPU backend one vmapped MJX step of more than a few hundred worlds inside a scan (a
rollout) deadlocks in most runs: every thread idle, no progress (predator-prey at n = 6, 2048
worlds, 25 steps; tests/envs/test_predator_prey.py runs it under a timeout). The same worlds
stepped in blocks of 64, one block after another, return. :func:`vmap_in_blocks` gives a step
function that vmaps that way on CPUs, and plainly elsewhere, with the same per-world results
(up to the rounding of reductions that XLA vectorises differently).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def import_mjx():
    """``mujoco.mjx``, without the "Failed to import warp" lines it prints for its optional
    Warp backend (not used here) on every import where Warp is not installed."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx
    for line in printed.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line)
    return mjx


def vmap_in_blocks(fn: Callable[..., Any], block_size: int | Callable[[], int]
                   ) -> Callable[..., Any]:
    """``fn`` (pytrees in, a pytree out) with a vmap rule: on accelerators, and for batches of
    at most ``block_size`` worlds, the plain ``vmap(fn)``; on a CPU, ``lax.map`` over blocks of
    ``block_size`` vmapped calls, the batch padded with copies of its first world to whole
    blocks. ``block_size`` may be a zero-argument callable, read when the vmap is traced (so a
    test can change it on an instance). Unvmapped calls are ``fn`` itself."""
    wrapped = jax.custom_batching.custom_vmap(fn)

    @wrapped.def_vmap
    def rule(axis_size: int, in_batched: list, *args: Any):
        args = [jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + a.shape),
                             arg, batched) for arg, batched in zip(args, in_batched, strict=True)]
        k = block_size() if callable(block_size) else block_size
        plain = jax.vmap(fn)
        if jax.default_backend() != "cpu" or axis_size <= k:
            out = plain(*args)
            return out, jax.tree.map(lambda _: True, out)
        blocks = -(-axis_size // k)
        pad = blocks * k - axis_size

        def to_blocks(a: jax.Array) -> jax.Array:
            if pad:
                a = jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad,) + a.shape[1:])])
            return a.reshape((blocks, k) + a.shape[1:])

        out = jax.lax.map(lambda xs: plain(*xs), jax.tree.map(to_blocks, args))
        out = jax.tree.map(lambda o: o.reshape((blocks * k,) + o.shape[2:])[:axis_size], out)
        return out, jax.tree.map(lambda _: True, out)

    return wrapped
