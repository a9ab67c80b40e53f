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
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """``num_epochs`` passes of minibatch SGD over recurrent sequences.

    ``batch = (carry0, seqs)``: carry0 leaves are ``[n, ...]`` (each sequence's initial recurrent
    state), seqs leaves are time-major ``[T, n, ...]``. Minibatches split the n sequences, never
    time, so backpropagation through time sees whole rollouts. Returns the new params, the new
    optimiser state and the mean over all minibatch steps of the loss's aux scalars (plus
    ``grad_norm``).
    """
    carry0, seqs = batch
    n = jax.tree.leaves(carry0)[0].shape[0]
    if n % num_minibatches:
        raise ValueError(f"{n} sequences do not split into {num_minibatches} minibatches")
    size = n // num_minibatches

    def epoch(state, key):
        perm = jax.random.permutation(key, n).reshape(num_minibatches, size)

        def minibatch(state, idx):
            params, opt_state = state
            mb = (
                jax.tree.map(lambda x: x[idx], carry0),
                jax.tree.map(lambda x: x[:, idx], seqs),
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
