"""The paper's tables, reproduced: every registered task at a scale, every routine of its
tables under every reward structure, 3 seeds trained together, then ``results/TABLES.md``.

    python experiments/reproduce.py --scale cpu                 # 2 CPU cores; resumes
    python experiments/reproduce.py --scale cpu --tasks predator_prey --dry-run
    python experiments/reproduce.py --scale paper --time-limit 540

Prints the plan first (each run, what has finished, the time left estimated from earlier
runs) and checks it: a run folder holding another config than the plan's is refused with the
field named. Killing it loses at most the chunk in progress; the same command resumes.
Exit status 75 when ``--time-limit`` stopped it. See :mod:`g2p_jax.reproduce`.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys

from g2p_jax.errors import RunError
from g2p_jax.reproduce import reproduce, write_tables
from g2p_tasks import TASKS


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    scales = sorted({s for spec in TASKS.values() for s in spec.scales})
    p = argparse.ArgumentParser(prog="reproduce.py", description=__doc__.splitlines()[0])
    p.add_argument("--scale", required=True, choices=scales)
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 of every run")
    p.add_argument("--tasks", nargs="+", default=None, choices=sorted(TASKS),
                   help="default: every task with the scale")
    p.add_argument("--rewards", nargs="+", default=None,
                   help="reward structures (default: each task's all)")
    p.add_argument("--routines", nargs="+", default=None,
                   help="only these routines of each table (default: all), e.g. the experts "
                   "first; a student's teacher must then be trained already")
    p.add_argument("--results", default="results")
    p.add_argument("--runs", default="runs")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop (checkpointed) before this many seconds; the same command resumes")
    p.add_argument("--together", default="auto", choices=("auto", "yes", "no"),
                   help="train a routine's seeds at once (auto: on accelerators, not on CPUs, "
                   "where one after another is faster)")
    p.add_argument("--devices", type=int, default=1,
                   help="local devices (0: all) that split the seeds trained together, or each "
                   "run's environment batch when seeds train one after another")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--dry-run", action="store_true", help="print and check the plan only")
    p.add_argument("--tables-only", action="store_true",
                   help="rewrite results/TABLES.md from the recorded runs; train nothing")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    if args.devices < 0:
        p.error("--devices must be >= 0")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error("--time-limit must be positive")
    known = {r for name in (args.tasks or TASKS) for r in TASKS[name].reward_structures}
    for reward in args.rewards or ():
        if reward not in known:
            p.error(f"--rewards {reward}: not a reward structure of the tasks "
                    f"({', '.join(sorted(known))})")
    table = {r for name in (args.tasks or TASKS) for r in TASKS[name].table_routines}
    for routine in args.routines or ():
        if routine not in table:
            p.error(f"--routines {routine}: not a table routine of the tasks "
                    f"({', '.join(sorted(table))})")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.tables_only:
        write_tables(TASKS, args.results, os.path.join(args.results, "TABLES.md"))
        return 0
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python", "experiments/reproduce.py", *map(shlex.quote, given)])
    try:
        return reproduce(TASKS, args.scale, range(args.seeds), args.results, args.runs,
                         only=args.tasks, rewards=args.rewards, time_limit=args.time_limit,
                         progress=not args.no_progress, dry_run=args.dry_run, command=command,
                         together={"auto": None, "yes": True, "no": False}[args.together],
                         devices=args.devices, routines=args.routines)
    except RunError as err:
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    sys.exit(main())
