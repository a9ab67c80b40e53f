"""The project's tasks, declared: ``TASKS[name]`` is the :class:`g2p_jax.tasks.TaskSpec` that
``experiments/<name>.py`` (through :func:`g2p_jax.experiment.main`), the tables and the plots
read.

Why a package of its own (``tasks/``, imported as ``g2p_tasks``): a spec names an env package's
worlds and the learning library's configs, so it depends on both, while ``g2p_envs`` depends on
JAX alone and ``g2p_jax`` must not name a task. Adding a task is one env package under
``envs/``, one spec module here (registered below) and one short script under
``experiments/``.
"""

from __future__ import annotations

from g2p_jax.tasks import TaskSpec
from g2p_tasks.football import SPEC as FOOTBALL
from g2p_tasks.furnmove import SPEC as FURNMOVE
from g2p_tasks.pointnav import SPEC as POINTNAV
from g2p_tasks.predator_prey import SPEC as PREDATOR_PREY

TASKS: dict[str, TaskSpec] = {
    spec.name: spec for spec in (POINTNAV, FURNMOVE, FOOTBALL, PREDATOR_PREY)}

__all__ = ["TASKS"]
