"""Score saved policies on their task's fixed episodes: a run directory under ``runs/`` or a
policy export (``<results folder>/<routine>.policy``), with sampled actions and with each
distribution's mode.

    python experiments/evaluate.py results/predator_prey/cpu-1m/n6/shaped/expert.policy
    python experiments/evaluate.py runs/pointnav/cpu-small/terminal/gridtopix/seed0 --split test
    python experiments/evaluate.py POLICY --reward sparse --actions mode --out scores.json

The task, preset, reward structure, options and world come from the policy's recorded config;
the command line is :func:`g2p_jax.score.main`'s.
"""

from __future__ import annotations

from g2p_jax.score import main as score
from g2p_tasks import TASKS


def main(argv: list[str] | None = None) -> list[dict]:
    """Runs the command line ``argv`` (default: ``sys.argv[1:]``); returns the scores."""
    return score(TASKS, argv)


if __name__ == "__main__":
    main()
