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
import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from g2p_jax.networks import Carry, NetConfig, Policy, initial_carry, make_policy


def _manager(directory: str, max_to_keep: int | None = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(
        os.path.abspath(directory), options=options, item_names=("state", "policy", "config")
    )


def save(directory: str, step: int, state: Any, params: Any, config: dict) -> None:
    """Write checkpoint ``step`` (blocking, so a crash right after loses nothing)."""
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


def _checkpoints_dir(path: str) -> str:
    """A run directory's ``checkpoints/`` folder, or ``path`` itself when it is one."""
    inner = os.path.join(path, "checkpoints")
    return inner if os.path.isdir(inner) else path


def _restore_policy(path: str, step: int | None) -> tuple[int, dict]:
    """``(step, {"policy": params, "config": dict})`` of checkpoint ``step`` (default: the
    latest) of a run directory or its ``checkpoints/``; the train state is not read."""
    directory = _checkpoints_dir(path)
    with _manager(directory) as manager:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {directory}")
        restored = manager.restore(step, args=ocp.args.Composite(
            policy=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()))
    return step, restored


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
    """A frozen policy: network config, params and the view it reads.

    ``apply(obs, carry, start) -> (carry, pi, value)`` with the rows of the policy's kind (one
    per agent, ``obs`` leaves ``[N, ...]``; or one per environment for a joint policy,
    ``[B, A, ...]``); ``pi`` is a distrax distribution over actions.
    """

    net: NetConfig
    params: Any
    view: str
    config: dict

    @property
    def network(self) -> Policy:
        return make_policy(self.net)

    def apply(self, obs: dict, carry: Carry, start: jax.Array):
        return self.network.apply(self.params, obs, carry, start)

    def initial_carry(self, num_envs: int, num_agents: int = 1) -> Carry:
        """Zero recurrent state for ``num_envs`` environments of ``num_agents`` agents."""
        return initial_carry(self.network, num_envs, num_agents)


def load_policy(path: str, step: int | None = None) -> LoadedPolicy:
    """Load the learner of a run directory (or of its ``checkpoints/`` folder) as a frozen
    :class:`Policy`; the latest checkpoint unless ``step`` is given."""
    _, restored = _restore_policy(path, step)
    config = restored["config"]
    params = jax.tree.map(np.asarray, restored["policy"])
    net = NetConfig.from_dict(config["net"])
    return LoadedPolicy(net=net, params=params, view=config["view"], config=config)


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
