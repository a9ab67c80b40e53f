"""FurnMove: two agents carry a TV onto a dresser. The SYNC grid expert, a marginal grid expert,
GridToPix, GridToPix->DirectPix, DirectPix and ``lookahead_il`` (the grid net imitating the
env's privileged lookahead), evaluated on the fixed val episodes.

    python experiments/furnmove.py                        # cpu preset, terminal, main routines
    python experiments/furnmove.py --routine all --reward shaped
    python experiments/furnmove.py --reward terminal_no_failed_action

Writes under ``results/furnmove/<preset>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png``, ``table.md`` and ``summary.json``
(``{"device", "devices", "command", "routines": {routine: {"@10%": {"md_spl", "success"},
"@100%": {... "ep_length", "invalid_mass", "final_distance", "tvd"}}}}``). Checkpoints go to
``runs/furnmove/...`` (not committed); a run resumes from there.

The task is declared in :mod:`g2p_tasks.furnmove`; the command line is
:func:`g2p_jax.experiment.main`'s.
"""

from __future__ import annotations

from g2p_jax.experiment import main as run_task
from g2p_tasks import TASKS

SPEC = TASKS["furnmove"]


def main(argv: list[str] | None = None) -> dict:
    """Runs the command line ``argv`` (default: ``sys.argv[1:]``); returns the summary."""
    return run_task(SPEC, argv)


if __name__ == "__main__":
    main()
