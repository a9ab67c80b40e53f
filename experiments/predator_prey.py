"""Visual predator-prey (MPE simple_tag on MJX): the grid expert, GridToPix,
GridToPix->DirectPix and DirectPix, evaluated by the predators' episode reward on fixed
episodes.

    python experiments/predator_prey.py                       # cpu preset, n = 3, shaped reward
    python experiments/predator_prey.py --reward sparse
    python experiments/predator_prey.py --preset paper --n 6  # the paper's 3M steps, 84x84

Writes under ``results/predator_prey/<preset>/n<k>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png``, ``table.md`` and ``summary.json``
(``{"device", "devices", "command", "routines": {routine: {"@10%": {"reward",
"per-predator", "collisions"}, ...}}}``: ``reward`` is the team's episode reward under
``--reward``, summed over the predators, ``per-predator`` one predator's). Checkpoints go to
``runs/predator_prey/...`` (not committed); a run resumes from there.

The task is declared in :mod:`g2p_tasks.predator_prey`; the command line is
:func:`g2p_jax.experiment.main`'s.
"""

from __future__ import annotations

from g2p_jax.experiment import main as run_task
from g2p_tasks import TASKS

SPEC = TASKS["predator_prey"]


def main(argv: list[str] | None = None) -> dict:
    """Runs the command line ``argv`` (default: ``sys.argv[1:]``); returns the summary."""
    return run_task(SPEC, argv)


if __name__ == "__main__":
    main()
