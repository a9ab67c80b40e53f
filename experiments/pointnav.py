"""PointGoal navigation: the grid expert, DirectPix, GridToPix, GridToPix->DirectPix and the
shortest-path imitation baseline, evaluated on the 994 fixed val episodes.

    python experiments/pointnav.py                      # cpu-small, terminal rewards, main routines
    python experiments/pointnav.py --routine all --reward shaped
    python experiments/pointnav.py --routine gridtopix --teacher runs/.../expert

Writes under ``results/pointnav/<preset>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png``, ``table.md`` and ``summary.json``
(``{"device", "devices", "command", "routines": {routine: {"@10%": {"spl", "success"},
"@100%": ...}}}``). Checkpoints go to ``runs/pointnav/<preset>/<reward>/<routine>/seed<k>/`` (not
committed); an interrupted run resumes from there when started again with the same arguments.

The task (presets, routines, metrics, the paper's numbers) is declared in
:mod:`g2p_tasks.pointnav`; the command line is :func:`g2p_jax.experiment.main`'s.
"""

from __future__ import annotations

from g2p_jax.experiment import main as run_task
from g2p_tasks import TASKS

# The presets and configs, importable from here as before (experiments/bench.py reads them).
from g2p_tasks.pointnav import TRAIN_PRESETS, TrainPreset, net_config, train_config  # noqa: F401

SPEC = TASKS["pointnav"]


def main(argv: list[str] | None = None) -> dict:
    """Runs the command line ``argv`` (default: ``sys.argv[1:]``); returns the summary."""
    return run_task(SPEC, argv)


if __name__ == "__main__":
    main()
