"""Orbax checkpoints of training runs, and frozen policies loaded from them.

A run directory's ``checkpoints/<step>/`` holds three items:
- ``state``: the whole :class:`g2p_jax.routines.TrainState` (params, optimiser state, the
  environments' states and recurrent carries, the PRNG key, the update counter), from which the
  run resumes exactly;
- ``policy``: the learner's params alone, so a policy loads without knowing the train state;
- ``config``: JSON with the run's config (network config, view, routine, ...) and progress.

:func:`export_policy` copies one checkpoint's ``policy`` and ``config`` alone (the train
state, with its own copy of the params, Adam's two moments and the env states, is left behind:
about a quarter of the size), which is all a teacher or an evaluation needs:
``python -m g2p_jax.checkpoint RUN_DIR OUT_DIR``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from g2p_jax.errors import CheckpointError, RunError
from g2p_jax.networks import Carry, NetConfig, Policy, initial_carry, make_policy
from g2p_jax.rollout import Rows

T = TypeVar("T")


def _manager(directory: str, max_to_keep: int | None = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(
        os.path.abspath(directory), options=options, item_names=("state", "policy", "config")
    )


# Beside each step's items: the size and SHA-256 of every file of the step, written once the
# step is complete, so a truncated or altered file is found before anything is restored (a
# flipped byte in an array chunk could otherwise restore as wrong numbers without an error).
MANIFEST = "g2p_manifest.json"


def _step_files(step_dir: str) -> list[str]:
    files = []
    for root, _, names in os.walk(step_dir):
        files += [os.path.relpath(os.path.join(root, n), step_dir) for n in names]
    return sorted(f for f in files if f != MANIFEST)


def _sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_manifest(step_dir: str) -> None:
    entries = {f: [os.path.getsize(os.path.join(step_dir, f)), _sha256(os.path.join(step_dir, f))]
               for f in _step_files(step_dir)}
    tmp = os.path.join(step_dir, MANIFEST + ".tmp")
    with open(tmp, "w") as f:
        json.dump(entries, f)
    os.replace(tmp, os.path.join(step_dir, MANIFEST))


def verify(directory: str, step: int) -> None:
    """Raises ``ValueError`` naming the first file of checkpoint ``step`` that is missing, of
    another size or of other content than its manifest says. Checkpoints written before
    manifests existed pass unchecked."""
    step_dir = os.path.join(directory, str(step))
    path = os.path.join(step_dir, MANIFEST)
    if not os.path.exists(path):
        return
    with open(path) as f:
        entries = json.load(f)
    for name, (size, digest) in entries.items():
        file = os.path.join(step_dir, name)
        if not os.path.exists(file):
            raise ValueError(f"{name} is missing")
        if os.path.getsize(file) != size:
            raise ValueError(f"{name} has {os.path.getsize(file)} bytes, not {size}")
        if _sha256(file) != digest:
            raise ValueError(f"{name} does not match its checksum")


def save(directory: str, step: int, state: Any, params: Any, config: dict) -> None:
    """Write checkpoint ``step`` and its manifest (blocking, so a crash right after loses
    nothing; a crash before the manifest leaves a step that is verified as orbax's)."""
    with _manager(directory) as manager:
        manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                policy=ocp.args.StandardSave(params),
                config=ocp.args.JsonSave(config),
            ),
        )
        manager.wait_until_finished()
    _write_manifest(os.path.join(os.path.abspath(directory), str(step)))


def all_steps(directory: str) -> list[int]:
    """The checkpoint steps under ``directory``, newest first (none when it does not exist)."""
    if not os.path.isdir(directory):
        return []
    with _manager(directory) as manager:
        return sorted(manager.all_steps(), reverse=True)


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:200] if text else ''}"


def newest_readable(directory: str, read: Callable[[int], T], what: str = "checkpoint"
                    ) -> tuple[int, T, list[int]] | None:
    """``(step, read(step), broken steps)`` for the newest step under ``directory`` that
    verifies against its manifest and that ``read`` reads without error, warning (one line
    each) for every newer step that does not; None when there are no steps. ``read``'s
    own refusals of a readable step (e.g. a config mismatch) are :class:`RunError` errors, which
    propagate. Raises :class:`CheckpointError` naming the folder when no step is readable."""
    steps = all_steps(directory)
    if not steps:
        return None
    broken = []
    for step in steps:
        try:
            verify(directory, step)
            value = read(step)
        except RunError:  # read's own verdict on a readable step, e.g. another config
            raise
        except Exception as err:  # noqa: BLE001 - any failure to read is the same answer
            broken.append(step)
            print(f"warning: {what} step {step} under {directory} cannot be read "
                  f"({_first_line(err)}); trying an older step", file=sys.stderr)
            continue
        return step, value, broken
    raise CheckpointError(f"no {what} under {directory} can be read (steps "
                          f"{', '.join(map(str, steps))}); delete {os.path.dirname(directory)} "
                          "(or pass --fresh) to start that run over")


def aside_path(path: str, tag: str) -> str:
    """A new name beside ``path`` to move it to: ``<path>.<tag>-<time>``, with a count
    appended when that exists already."""
    base = f"{path}.{tag}-{time.strftime('%Y%m%d-%H%M%S')}"
    candidate, n = base, 1
    while os.path.exists(candidate):
        candidate, n = f"{base}-{n}", n + 1
    return candidate


def set_aside(directory: str, steps: Sequence[int]) -> str | None:
    """Moves broken ``steps`` out of ``directory`` into ``<directory>.broken/`` (kept for a
    look, and out of the way of the run's next saves); returns that folder."""
    if not steps:
        return None
    aside = directory.rstrip("/") + ".broken"
    os.makedirs(aside, exist_ok=True)
    for step in steps:
        shutil.move(os.path.join(directory, str(step)),
                    aside_path(os.path.join(aside, str(step)), "at"))
    return aside


def _checkpoints_dir(path: str) -> str:
    """A run directory's ``checkpoints/`` folder, or ``path`` itself when it is one."""
    inner = os.path.join(path, "checkpoints")
    return inner if os.path.isdir(inner) else path


def _on_this_device(item_dir: str) -> Any:
    """The saved item's tree of arrays as shape-dtype structs on this process's first device.
    Restoring with the saved shardings fails on another topology (a policy saved on CPU
    devices and read on a GPU, or on another device count), and a teacher's or an
    evaluation's params are small enough to sit whole on one device."""
    # An item folder has no step-level metadata file, which orbax reports as a warning.
    absl_logger = logging.getLogger("absl")
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        with ocp.StandardCheckpointer() as checkpointer:
            metadata = checkpointer.metadata(item_dir)
    finally:
        absl_logger.setLevel(level)
    tree = getattr(metadata, "item_metadata", metadata)
    tree = getattr(tree, "tree", tree)
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=device), tree)


def _restore_policy(path: str, step: int | None) -> tuple[int, dict]:
    """``(step, {"policy": params, "config": dict})`` of checkpoint ``step`` (default: the
    newest readable one, see :func:`newest_readable`) of a run directory or its
    ``checkpoints/``; the train state is not read."""
    directory = _checkpoints_dir(path)

    def read(step: int) -> dict:
        target = _on_this_device(os.path.join(os.path.abspath(directory), str(step), "policy"))
        with _manager(directory) as manager:
            return manager.restore(step, args=ocp.args.Composite(
                policy=ocp.args.StandardRestore(target), config=ocp.args.JsonRestore()))

    if step is not None:
        verify(directory, step)
        return step, read(step)
    found = newest_readable(directory, read, "policy checkpoint")
    if found is None:
        raise FileNotFoundError(f"no checkpoint under {directory}")
    return found[0], found[1]


def export_policy(path: str, out: str, step: int | None = None) -> int:
    """Write checkpoint ``step`` (default: the latest) of the run at ``path`` (a run directory
    or its ``checkpoints/``) to ``out/checkpoints/<step>/`` with its ``policy`` and ``config``
    items only, so :func:`load_policy` (and a routine's ``--teacher``) reads ``out`` as it
    reads the run. A run cannot resume from it: the train state is left out. Returns the step.
    """
    step, restored = _restore_policy(path, step)
    with _manager(os.path.join(out, "checkpoints"), max_to_keep=None) as manager:
        manager.save(step, args=ocp.args.Composite(
            policy=ocp.args.StandardSave(restored["policy"]),
            config=ocp.args.JsonSave(restored["config"])))
        manager.wait_until_finished()
    return step


def latest_step(directory: str) -> int | None:
    if not os.path.isdir(directory):
        return None
    with _manager(directory) as manager:
        return manager.latest_step()


def read_config(directory: str, step: int | None = None) -> dict:
    """The ``config`` item of checkpoint ``step`` (default: the latest), without its arrays, so
    a caller can refuse a run of another config before restoring a state it cannot hold."""
    with _manager(directory) as manager:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {directory}")
        restored = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    return restored["config"]


def restore(directory: str, target: Any, step: int | None = None) -> tuple[Any, dict, int]:
    """Restore the train state into the structure (and shardings) of ``target``.

    Returns ``(state, config, step)``; raises ``FileNotFoundError`` when there is none.
    """
    with _manager(directory) as manager:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        restored = manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract), config=ocp.args.JsonRestore()
            ),
        )
    return restored["state"], restored["config"], step


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A frozen policy: network config, params, the view it reads and the checkpoint step it
    was read from (the number of chunks its run had trained; None when built by hand).

    ``apply(obs, carry, start) -> (carry, pi, value)`` with the rows of the policy's kind (one
    per agent, ``obs`` leaves ``[N, ...]``; or one per environment for a joint policy,
    ``[B, A, ...]``); ``pi`` is a distrax distribution over actions.
    """

    net: NetConfig
    params: Any
    view: str
    config: dict
    step: int | None = None

    @property
    def network(self) -> Policy:
        return make_policy(self.net)

    def apply(self, obs: dict, carry: Carry, start: jax.Array):
        return self.network.apply(self.params, obs, carry, start)

    def initial_carry(self, num_envs: int, num_agents: int = 1) -> Carry:
        """Zero recurrent state for ``num_envs`` environments of ``num_agents`` agents."""
        return initial_carry(self.network, num_envs, num_agents)

    def act(self, obs: dict, carry: Carry, start: jax.Array, key: jax.Array,
            deterministic: bool = False) -> tuple[jax.Array, Carry]:
        """Actions for B environments, as the env takes them: ``obs`` is the env's view
        (leaves ``[B, A, ...]``, the view this policy reads: :attr:`view`; e.g.
        :func:`g2p_jax.rollout.env_view` of B states), ``carry`` from
        :meth:`initial_carry` ``(B, A)`` or the last call, ``start`` bool[B] (True where an
        episode begins: the carry is reset there), ``key`` a PRNG key for sampling (the mode
        when ``deterministic``). Returns ``(actions int32[B, A], carry)``::

            policy = load_policy("runs/pointnav/cpu-small/terminal/expert/seed0")
            carry = policy.initial_carry(num_envs, env.num_agents)
            actions, carry = policy.act(env_view(env, policy.view, states, params), carry,
                                        start, key)
        """
        rows = Rows(jax.tree.leaves(obs)[0].shape[1], self.net.joint)
        carry, pi, _ = self.apply(rows.obs(obs), carry, rows.start(start))
        action = pi.mode() if deterministic else pi.sample(seed=key)
        return rows.env_action(action).astype(jnp.int32), carry


def load_policy(path: str, step: int | None = None) -> LoadedPolicy:
    """Load the learner of a run directory (or of its ``checkpoints/`` folder) as a frozen
    :class:`Policy`; the latest checkpoint unless ``step`` is given."""
    step, restored = _restore_policy(path, step)
    config = restored["config"]
    params = jax.tree.map(np.asarray, restored["policy"])
    net = NetConfig.from_dict(config["net"])
    return LoadedPolicy(net=net, params=params, view=config["view"], config=config, step=step)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Copy a run's policy and config (no train state) "
                                "to a small checkpoint that loads as a teacher or policy.")
    p.add_argument("run", help="run directory or its checkpoints/ folder")
    p.add_argument("out", help="directory to write (out/checkpoints/<step>/)")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    args = p.parse_args(argv)
    step = export_policy(args.run, args.out, args.step)
    print(f"exported step {step} of {args.run} to {args.out}")


if __name__ == "__main__":
    main()
