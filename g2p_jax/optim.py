"""The optimiser shared by RL and IL, and epochs of minibatch SGD over recurrent sequences."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax


def make_optimizer(lr: float, eps: float, max_grad_norm: float) -> optax.GradientTransformation:
    """Global-norm clipping then Adam; the learning rate is a hyper-parameter injected into the
    state, so the train step can set it per update (linear decay, or a new phase) without
    rebuilding the optimiser or its state."""
    return optax.chain(
        optax.clip_by_global_norm(max_grad_norm),
        optax.inject_hyperparams(optax.adam)(learning_rate=lr, eps=eps),
    )


def set_learning_rate(opt_state: Any, lr: jax.Array) -> Any:
    """Returns ``opt_state`` with the injected Adam learning rate set to ``lr``."""
    clip_state, adam_state = opt_state
    hyper = dict(adam_state.hyperparams)
    hyper["learning_rate"] = jnp.asarray(lr, hyper["learning_rate"].dtype)
    return (clip_state, adam_state._replace(hyperparams=hyper))


# loss(params, minibatch) -> (loss, aux dict of f32[] scalars)
LossFn = Callable[[Any, Any], tuple[jax.Array, dict[str, jax.Array]]]


def sgd_epochs(
    loss_fn: LossFn,
    tx: optax.GradientTransformation,
    params: Any,
    opt_state: Any,
    batch: Any,
    key: jax.Array,
    num_epochs: int,
    num_minibatches: int,
    groups: int = 1,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """``num_epochs`` passes of minibatch SGD over recurrent sequences.

    ``batch = (carry0, seqs)``: carry0 leaves are ``[n, ...]`` (each sequence's initial recurrent
    state), seqs leaves are time-major ``[T, n, ...]``. Minibatches split the n sequences, never
    time, so backpropagation through time sees whole rollouts. With ``groups`` > 1 the n
    sequences are cut into that many contiguous blocks, each shuffled on its own, and every
    minibatch takes an equal share of each block: when the blocks are what each device holds
    (``groups`` a multiple of the device count), building a minibatch moves no data between
    devices. Returns the new params, the new optimiser state and the mean over all minibatch
    steps of the loss's aux scalars (plus ``grad_norm``).
    """
    carry0, seqs = batch
    n = jax.tree.leaves(carry0)[0].shape[0]
    if n % (num_minibatches * groups):
        raise ValueError(f"{n} sequences do not split into {num_minibatches} minibatches x "
                         f"{groups} groups")
    size = n // num_minibatches
    block, share = n // groups, size // groups
    # [G, n/G, ...] and [T, G, n/G, ...]: the group axis is the one that devices split.
    carry0 = jax.tree.map(lambda x: x.reshape(groups, block, *x.shape[1:]), carry0)
    seqs = jax.tree.map(lambda x: x.reshape(x.shape[0], groups, block, *x.shape[2:]), seqs)

    def epoch(state, key):
        keys = jax.random.split(key, groups) if groups > 1 else key[None]
        perm = jax.vmap(lambda k: jax.random.permutation(k, block))(keys)  # [G, n/G]
        perm = perm.reshape(groups, num_minibatches, share).transpose(1, 0, 2)  # [M, G, n/GM]

        def minibatch(state, idx):
            params, opt_state = state
            take = jax.vmap(lambda x, i: x[i])  # gather inside each group
            mb = (
                jax.tree.map(lambda x: take(x, idx).reshape(size, *x.shape[2:]), carry0),
                jax.tree.map(
                    lambda x: jax.vmap(take, in_axes=(0, None))(x, idx).reshape(
                        x.shape[0], size, *x.shape[3:]
                    ),
                    seqs,
                ),
            )
            (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
            updates, opt_state = tx.update(grads, opt_state, params)
            aux = {**aux, "grad_norm": optax.tree.norm(grads)}
            return (optax.apply_updates(params, updates), opt_state), aux

        return jax.lax.scan(minibatch, state, perm)

    (params, opt_state), aux = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, num_epochs)
    )
    return params, opt_state, jax.tree.map(jnp.mean, aux)
