"""Football 3 vs 1 with keeper (GRF's academy scenario on MJX through brax): the grid expert,
GridToPix, GridToPix->DirectPix and DirectPix, evaluated by the game score on fixed episodes.

    python experiments/football.py                        # cpu preset, terminal reward
    python experiments/football.py --reward shaped        # plus the checkpoint reward
    python experiments/football.py --preset paper         # the paper's 8M steps, 96 x 72

Writes under ``results/football/<preset>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png``, ``table.md`` and ``summary.json``
(``{"device", "devices", "command", "routines": {routine: {"@10%": {"score", "lost", "out"},
...}}}``). Checkpoints go to ``runs/football/...`` (not committed); a run resumes from there.

The task is declared in :mod:`g2p_tasks.football`; the command line is
:func:`g2p_jax.experiment.main`'s.
"""

from __future__ import annotations

from g2p_jax.experiment import main as run_task
from g2p_tasks import TASKS

SPEC = TASKS["football"]


def main(argv: list[str] | None = None) -> dict:
    """Runs the command line ``argv`` (default: ``sys.argv[1:]``); returns the summary."""
    return run_task(SPEC, argv)


if __name__ == "__main__":
    main()
