"""Data parallelism over local devices with ``jax.sharding``.

A 1-D device mesh with axis ``"data"`` splits the environment batch: every leaf of the
:class:`g2p_jax.rollout.RunnerState` (env states, start flags, recurrent carries, all with the
environment or agent axis first) is sharded along its leading axis, and everything else of the
train state (params, optimiser state, key, counter) is replicated. The update functions are the
one-device code, jitted with these shardings: XLA's partitioner runs the rollout where each
shard of environments lives and turns the batch means of the losses into cross-device
reductions, so the gradients are averaged over all devices and the result is the one-device
result up to float reduction order.

Seeds trained together (:func:`g2p_jax.runner.run_seeds`) split the other way: the mesh
splits the stacked seed axis (:func:`shard_seeds`), each device training whole runs.

Several hosts: call ``jax.distributed.initialize()`` (see the README) before anything else;
``jax.devices()`` then lists every host's devices and :func:`make_mesh` spans them all.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA = "data"


def make_mesh(num_devices: int | None = None, devices: list | None = None) -> Mesh:
    """A 1-D mesh over the first ``num_devices`` of ``devices`` (default: all of
    ``jax.devices()``, every host's when running multi-host)."""
    devices = list(jax.devices() if devices is None else devices)
    n = len(devices) if num_devices is None else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"asked for {n} devices; {len(devices)} are available")
    return Mesh(np.array(devices[:n]), (DATA,))


def check_divisible(num_envs: int, mesh: Mesh) -> None:
    """Clear error when the environment batch does not split evenly over the mesh."""
    n = mesh.shape[DATA]
    if num_envs % n:
        raise ValueError(
            f"num_envs={num_envs} does not divide across {n} devices; use a multiple of {n}"
        )


def check_seeds_divisible(num_seeds: int, mesh: Mesh) -> None:
    """Clear error when seeds trained together do not split evenly over the mesh."""
    n = mesh.shape[DATA]
    if num_seeds % n:
        raise ValueError(f"{num_seeds} seeds do not split over {n} devices; train a multiple "
                         f"of {n} seeds together, or use fewer devices")


def shard_seeds(tree: Any, mesh: Mesh) -> Any:
    """Seed-stacked leaves (the seed axis first, e.g. :func:`g2p_jax.runner.run_seeds`'
    train states) split along that axis over the mesh: each device holds
    ``num_seeds / num_devices`` whole runs, and a ``jit(vmap(...))`` over them runs each
    device's seeds where they are, with no communication between devices."""
    return jax.device_put(tree, batch_sharded(mesh))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Leading axis split over ``"data"``, the rest replicated."""
    return NamedSharding(mesh, PartitionSpec(DATA))


def state_shardings(state: Any, mesh: Mesh) -> Any:
    """Shardings for a :class:`g2p_jax.routines.TrainState`: its ``runner`` split along the
    leading axis, every other leaf replicated."""
    rep, split = replicated(mesh), batch_sharded(mesh)
    rest = jax.tree.map(lambda _: rep, state.replace(runner=None))
    runner = jax.tree.map(lambda _: split, state.runner)
    return rest.replace(runner=runner)


def shard_state(state: Any, mesh: Mesh) -> Any:
    """``state`` placed on ``mesh`` per :func:`state_shardings`."""
    return jax.device_put(state, state_shardings(state, mesh))
