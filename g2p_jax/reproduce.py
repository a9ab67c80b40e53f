"""The paper's tables from one command: every registered task's variants at a scale
(:attr:`g2p_jax.tasks.TaskSpec.scales`), every routine of its tables under every reward
structure, with several seeds trained together (:func:`g2p_jax.runner.run_seeds`), then
``results/TABLES.md``: mean and 95% confidence interval over seeds beside the paper's numbers.

    python experiments/reproduce.py --scale cpu [--seeds 3] [--tasks ...] [--time-limit S]

The plan (every run, what is finished, the time left estimated from earlier runs) is printed
and checked before any compute: a run folder whose stored config is not the plan's is refused,
naming the field. Runs resume from their checkpoints; finished ones are skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
from jax.sharding import Mesh

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.errors import EXIT_TIME_LIMIT, RunError
from g2p_jax.experiment import (
    add_run_arguments,
    apply_run_arguments,
    check_plan,
    check_teacher,
    device_name,
    devices_caption,
    evaluate_references,
    load_summary,
    mesh_for,
    paper_cells,
    paper_headings,
    plot_options,
    policy_export_dir,
    prepare_run,
    read_summary,
    record_run,
    reference_rows,
    result_name,
    run_folder,
    run_info_of,
    summary_table,
    teacher_dir,
    time_left,
    write_json_atomic,
)
from g2p_jax.parallel import DATA, make_mesh
from g2p_jax.routines import TrainConfig
from g2p_jax.runner import (
    config_differences,
    normalized_config,
    read_evals,
    read_jsonl,
    run_seeds,
)
from g2p_jax.stats import difference_ci, mean_ci
from g2p_jax.tasks import TaskSpec


@dataclasses.dataclass(frozen=True)
class Cell:
    """One routine of one table: a task, its settings (preset, reward, options), the routine
    and the seeds it runs with."""

    spec: TaskSpec
    settings: Mapping[str, Any]
    routine: str
    seeds: tuple[int, ...]

    @property
    def path(self) -> str:
        return self.spec.path(self.settings)

    def config(self, seed: int) -> TrainConfig:
        args = _run_args(self.settings, seed)
        return apply_run_arguments(self.spec.config(self.settings["preset"], self.routine,
                                                    None, seed, self.settings["reward"]),
                                   args)

    def run_dir(self, runs: str, seed: int) -> str:
        return os.path.join(runs, self.path, run_folder(self.routine, seed, None))

    def name(self, seed: int) -> str:
        return result_name(self.routine, seed, None)


def _teacher_dir(cell: Cell, runs: str, results: str, seed: int) -> str:
    """Where the teacher that ``cell``'s run of ``seed`` learns from is read (its run folder,
    or the policy it exported into the results, as :func:`teacher_dir` finds it)."""
    return teacher_dir(cell.spec, _run_args(cell.settings, seed), os.path.join(runs, cell.path),
                       os.path.join(results, cell.path))


def _run_args(settings: Mapping[str, Any], seed: int, devices: int = 1) -> argparse.Namespace:
    """The experiment options of a reproduction run: the scripts' defaults, with the
    settings' preset and reward, this seed and ``devices`` splitting its environment batch."""
    parser = argparse.ArgumentParser()
    add_run_arguments(parser)
    return parser.parse_args(["--seed", str(seed), "--devices", str(devices)],
                             argparse.Namespace(preset=settings["preset"],
                                                reward=settings["reward"]))


def group_mesh(group: Sequence[int], mesh: Mesh | None) -> Mesh | None:
    """The mesh that seeds ``group``, trained together, split over: the largest number of
    ``mesh``'s devices that divides the group (None: one device), so a group left uneven by a
    resume still trains."""
    if mesh is None or len(group) < 2:
        return None
    n = math.gcd(len(group), mesh.shape[DATA])
    if n == 1:
        return None
    return mesh if n == mesh.shape[DATA] else make_mesh(n, devices=list(mesh.devices.flat))


def make_plan(tasks: Mapping[str, TaskSpec], scale: str, seeds: Sequence[int],
              only: Sequence[str] | None = None, rewards: Sequence[str] | None = None,
              routines: Sequence[str] | None = None) -> list[Cell]:
    """The cells of ``scale``: for every task (of ``only``, default all that declare the
    scale), variant and reward structure (of ``rewards``, default all), the task's table
    routines (of ``routines``, default all), teachers first."""
    names = list(only) if only else [n for n, s in tasks.items() if scale in s.scales]
    cells = []
    for name in names:
        spec = tasks[name]
        if scale not in spec.scales:
            raise ValueError(f"task {name!r} has no {scale!r} scale (it has "
                             f"{sorted(spec.scales) or 'none'})")
        for variant in spec.variants(scale):
            for reward in spec.reward_structures:
                if rewards and reward not in rewards:
                    continue
                settings = {**variant, "reward": reward}
                cells += [Cell(spec, settings, routine, tuple(seeds))
                          for routine in spec.table_routines
                          if not routines or routine in routines]
    return cells


@dataclasses.dataclass
class SeedStatus:
    """Where one seed's run of a cell stands: ``chunk`` of ``chunks`` done, whether its
    summary entry is written, and the seconds its finished chunks took."""

    chunk: int
    chunks: int
    recorded: bool
    seconds: float

    @property
    def finished(self) -> bool:
        return self.chunk == self.chunks


def training_differences(stored: dict, wanted: dict) -> list[str]:
    """:func:`~g2p_jax.runner.config_differences` of two normalised configs, less
    ``eval_fracs`` where the stored run was evaluated at every point ``wanted`` asks for (and
    at more): an evaluation draws its own key (the seed + 1, folded with the chunk) and leaves
    the training as it is, so such a run is the plan's run with extra evaluations."""
    if set(wanted.get("eval_fracs") or ()) <= set(stored.get("eval_fracs") or ()):
        stored = {**stored, "eval_fracs": wanted.get("eval_fracs")}
    return config_differences(stored, wanted)


def _finished_in_results(cell: Cell, seed: int, results: str, cfg: TrainConfig
                         ) -> float | None:
    """The seconds of ``cell``'s run of ``seed`` when the results hold it finished with the
    plan's config ``cfg`` (its metrics reach the last chunk, its recorded config is ``cfg``,
    evaluated at the plan's points or more: :func:`training_differences`)
    and, for a teacher, with its exported policy, so that a clone without the run's
    checkpoints need not train it again; None otherwise."""
    where, name = os.path.join(results, cell.path), cell.name(seed)
    try:
        with open(os.path.join(where, f"{name}.config.json")) as f:
            stored = normalized_config(TrainConfig.from_dict(json.load(f)["train"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if training_differences(stored, normalized_config(cfg)):
        return None
    if (cell.routine == cell.spec.teacher_routine
            and not os.path.isdir(policy_export_dir(where, name))):
        return None  # its students would have nothing to learn from
    records = read_jsonl(os.path.join(where, f"{name}.metrics.jsonl"))
    if not any(r["kind"] == "train" and r["chunk"] == cfg.num_chunks - 1 for r in records):
        return None
    return sum(r["seconds"] for r in records)


def seed_status(cell: Cell, seed: int, results: str, runs: str) -> SeedStatus:
    """The status of ``cell``'s run of ``seed``; raises :class:`RunError` naming the first
    differing field when its run folder holds a run of another config. Without a run folder,
    a run that the results hold finished (:func:`_finished_in_results`) is finished."""
    cfg = cell.config(seed)
    ckpt = os.path.join(cell.run_dir(runs, seed), "checkpoints")
    summary = read_summary(os.path.join(results, cell.path, "summary.json")) or {"routines": {}}
    entry = summary["routines"].get(cell.name(seed))
    step = checkpoint.latest_step(ckpt) or 0
    if step:
        stored = normalized_config(
            TrainConfig.from_dict(checkpoint.read_config(ckpt, step)["train"]))
        differ = config_differences(stored, normalized_config(cfg))
        if differ:
            raise RunError(f"{cell.run_dir(runs, seed)} holds a run of another config than the "
                           f"plan's ({'; '.join(differ[:3])}); move it away or give other "
                           "--runs")
    elif entry is not None:
        seconds = _finished_in_results(cell, seed, results, cfg)
        if seconds is not None:
            return SeedStatus(cfg.num_chunks, cfg.num_chunks, True, seconds)
    run_metrics = os.path.join(cell.run_dir(runs, seed), "metrics.jsonl")
    records = read_jsonl(run_metrics)
    seconds = sum(r["seconds"] for r in records if r["chunk"] < step)
    # Recorded: its summary entry exists and the results hold this run's metrics (not those
    # of an earlier run under the same name).
    copy = os.path.join(results, cell.path, f"{cell.name(seed)}.metrics.jsonl")
    recorded = (entry is not None and step == cfg.num_chunks and os.path.exists(copy)
                and read_jsonl(copy) == records)
    return SeedStatus(step, cfg.num_chunks, recorded, seconds)


def estimate_seconds(cell: Cell, status: Mapping[int, SeedStatus], results: str
                     ) -> float | None:
    """Seconds the unfinished seeds of ``cell`` still need, one after another, from the time
    per chunk of a finished run of the same routine and settings (a seed's own, or any seed's
    recorded metrics; else one under another reward structure); None when no run to go by
    exists."""
    per_chunk = None
    for s in status.values():
        if s.finished and s.chunks:
            per_chunk = s.seconds / s.chunks
            break
    # The same routine and settings first, then the same routine under the other rewards.
    folders = [cell.path] + [cell.spec.path({**cell.settings, "reward": r})
                             for r in cell.spec.reward_structures
                             if r != cell.settings["reward"]]
    for folder in folders if per_chunk is None else ():
        for seed in range(10):
            path = os.path.join(results, folder, f"{cell.name(seed)}.metrics.jsonl")
            records = read_jsonl(path)
            chunks = {r["chunk"] for r in records if r["kind"] == "train"}
            if chunks and len(chunks) == cell.config(0).num_chunks:
                per_chunk = sum(r["seconds"] for r in records) / len(chunks)
                break
        if per_chunk is not None:
            break
    if per_chunk is None:
        return None
    return sum((s.chunks - s.chunk) * per_chunk for s in status.values())


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def plan_lines(cells: Sequence[Cell], statuses: Sequence[Mapping[int, SeedStatus]],
               estimates: Sequence[float | None]) -> list[str]:
    """The plan as printed: one line per cell (its seeds' progress and time left), then the
    totals."""
    lines = []
    for cell, status, est in zip(cells, statuses, estimates, strict=True):
        done = [s for s in status.values() if s.finished]
        state = ("done" if len(done) == len(status) else
                 ", ".join(f"seed {k} {s.chunk}/{s.chunks}" for k, s in status.items()))
        lines.append(f"  {cell.path}/{cell.routine}: {state}"
                     + ("" if len(done) == len(status) else f" (about {_duration(est)} left)"))
    runs = sum(len(s) for s in statuses)
    finished = sum(s.finished for status in statuses for s in status.values())
    known = [e for e in estimates if e is not None]
    unknown = sum(1 for e, st in zip(estimates, statuses, strict=True)
                  if e is None and not all(s.finished for s in st.values()))
    if not known and unknown:
        total = f"time left unknown ({unknown} cells with no earlier run to estimate from)"
    else:
        total = f"about {_duration(sum(known))} left"
        if unknown:
            total += f", and {unknown} cells with no earlier run to estimate from"
    lines.append(f"{runs} runs, {finished} finished; {total} (seeds one after another, from "
                 "earlier runs' times)")
    return lines


def seed_groups(status: Mapping[int, SeedStatus], together: bool = True) -> list[list[int]]:
    """The unfinished seeds in groups that resume together: seeds within one chunk of each
    other (the runner keeps the two newest checkpoints); one group per seed unless
    ``together``."""
    pending = sorted((s.chunk, k) for k, s in status.items() if not s.finished)
    if not together:
        return [[k] for _, k in pending]
    groups: list[list[int]] = []
    low = None
    for chunk, seed in pending:
        if groups and low is not None and chunk - low <= 1 and (low > 0 or chunk == 0):
            groups[-1].append(seed)
        else:
            groups.append([seed])
            low = chunk
    return groups


def run_cell(cell: Cell, results: str, runs: str, env: Any, task: Any,
             status: Mapping[int, SeedStatus], progress: bool, deadline: float | None,
             command: str, together: bool = True, mesh: Mesh | None = None) -> bool:
    """Trains the unfinished seeds of ``cell`` (seeds that can resume together at once, when
    ``together``) and records every finished seed not yet in its summary; False when the
    deadline stopped it. ``mesh``: the devices that split the seeds trained together
    (:func:`group_mesh`), or each run's environment batch when one seed trains at a time."""
    spec, settings = cell.spec, cell.settings
    results_dir = os.path.join(results, cell.path)
    runs_dir = os.path.join(runs, cell.path)
    os.makedirs(results_dir, exist_ok=True)
    metrics = {m.name: m.key for m in spec.metrics}
    plot, title = plot_options(spec), spec.title.format(**settings)
    info = run_info_of(spec, settings)
    teacher = cell.routine == spec.teacher_routine  # its policy is exported beside its metrics
    summary_path = os.path.join(results_dir, "summary.json")
    stored = read_summary(summary_path) or {"routines": {}}
    if spec.references and set(stored.get("references", {})) != set(spec.references):
        stored = load_summary(results_dir, command)  # stamped with this device and command
        stored["references"] = evaluate_references(spec, env, task.default_params)
        write_json_atomic(summary_path, stored)
    for group in seed_groups(status, together):
        configs = [cell.config(k) for k in group]
        prepared = [prepare_run(spec, cell.routine, runs_dir, _run_args(settings, k), env,
                                joint=configs[0].net.joint, results_dir=results_dir)
                    for k in group]
        evals = run_seeds(configs, env, task.default_params, [p[0] for p in prepared],
                          mesh=group_mesh(group, mesh) if together else mesh,
                          teachers=[p[1] for p in prepared],
                          run_infos=[{"teacher": p[2], **info} for p in prepared],
                          progress=progress, time_limit_s=time_left(deadline),
                          progress_metrics=plot["metrics"], name=cell.routine)
        for seed, cfg, (run_dir, _, teacher_path), ev in zip(group, configs, prepared, evals,
                                                             strict=True):
            done = record_run(cfg, ev, load_summary(results_dir, command), results_dir,
                              run_dir, command, metrics, teacher_path=teacher_path,
                              table=lambda s: summary_table(spec, s, settings), title=title,
                              plot=plot, name=cell.name(seed), export=teacher)
            if done is None:
                return False
    for seed, s in status.items():  # finished earlier but never recorded (e.g. a crash)
        if s.finished and not s.recorded:
            cfg = cell.config(seed)
            run_dir = cell.run_dir(runs, seed)
            ev = read_evals(os.path.join(run_dir, "metrics.jsonl"))
            with open(os.path.join(run_dir, "config.json")) as f:
                teacher_path = json.load(f).get("teacher")
            record_run(cfg, ev, load_summary(results_dir, command), results_dir, run_dir,
                       command, metrics, teacher_path=teacher_path,
                       table=lambda s: summary_table(spec, s, settings), title=title,
                       plot=plot, name=cell.name(seed), export=teacher)
    return True


def reproduce(tasks: Mapping[str, TaskSpec], scale: str, seeds: Sequence[int], results: str,
              runs: str, only: Sequence[str] | None = None, rewards: Sequence[str] | None = None,
              time_limit: float | None = None, progress: bool = True, dry_run: bool = False,
              command: str = "", together: bool | None = None, devices: int = 1,
              routines: Sequence[str] | None = None) -> int:
    """Plans, checks, runs and tabulates ``scale`` (see the module docstring); returns the exit
    status: 0 when every run has finished, :data:`EXIT_TIME_LIMIT` when ``time_limit`` stopped
    it (the same command resumes).

    ``together``: train a routine's seeds at once (:func:`g2p_jax.runner.run_seeds`); default:
    on accelerators, not on CPUs, where one seed after another is faster (the records marked
    ``seeds_together`` in
    ``results/predator_prey/before-reward-scale/cpu-1m/n3/sparse/expert.metrics.jsonl``
    against the single-seed runs). ``devices`` (0: all local ones): the seeds trained together
    are split over them, or, one seed at a time, each run's environment batch. ``routines``:
    only these of each table (a student whose teacher's cell is left out needs that teacher
    trained already, checked before anything runs)."""
    if together is None:
        together = jax.default_backend() != "cpu"
    try:
        mesh = mesh_for(devices)
    except ValueError as err:
        raise RunError(f"--devices {devices}: {err}") from None
    spread = "" if mesh is None else f" over {mesh.shape[DATA]} devices"
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + time_limit
    cells = make_plan(tasks, scale, seeds, only, rewards, routines)
    statuses = [{k: seed_status(c, k, results, runs) for k in c.seeds} for c in cells]
    estimates = [estimate_seconds(c, s, results) for c, s in zip(cells, statuses, strict=True)]
    print(f"plan: scale {scale}, seeds {list(seeds)} "
          f"({'together' if together else 'one after another'}{spread}), on {device_name()}",
          file=sys.stderr)
    for line in plan_lines(cells, statuses, estimates):
        print(line, file=sys.stderr)
    for cell in cells:  # sizes, devices and folders, before anything is built
        args = _run_args(cell.settings, cell.seeds[0], 1 if together else devices)
        configs = {cell.routine: cell.config(cell.seeds[0])}
        check_plan(cell.spec, args, configs, os.path.join(results, cell.path),
                   os.path.join(runs, cell.path))
    planned = {(c.path, c.routine) for c in cells}
    for cell, status in zip(cells, statuses, strict=True):  # teachers no cell will train
        if (cell.spec.routines[cell.routine].needs_policy_teacher
                and (cell.path, cell.spec.teacher_routine) not in planned):
            for k, s in status.items():
                if not s.finished:
                    check_teacher(cell.spec, cell.settings, _teacher_dir(cell, runs, results, k))
    if dry_run:
        return 0
    total = sum(len(c.seeds) for c in cells)
    envs: dict[tuple[str, str], Any] = {}
    finished = sum(s.finished for status in statuses for s in status.values())
    for cell, status in zip(cells, statuses, strict=True):  # a cell's runs are its own
        pending = [k for k, s in status.items() if not s.finished]
        if pending:
            print(f"[{finished}/{total} runs done, {_duration(time.perf_counter() - t0)} "
                  f"so far] {cell.path}/{cell.routine}: seeds {pending}", file=sys.stderr)
        if pending and time_left(deadline) is not None and time_left(deadline) <= 0:
            print("--time-limit reached; run again to resume", file=sys.stderr)
            return EXIT_TIME_LIMIT
        stored = read_summary(os.path.join(results, cell.path, "summary.json")) or {}
        if (not pending and all(s.recorded for s in status.values())
                and set(stored.get("references", {})) == set(cell.spec.references)):
            continue  # nothing to train, record or score: no env to build
        if cell.spec.routines[cell.routine].needs_policy_teacher:
            for k in pending:
                check_teacher(cell.spec, cell.settings, _teacher_dir(cell, runs, results, k))
        key = (cell.spec.name, json.dumps({k: v for k, v in cell.settings.items()
                                           if k != "reward"}, sort_keys=True))
        if key not in envs:
            envs = {key: cell.spec.build_env(cell.settings)}  # one world in memory at a time
        task = envs[key]
        env = wrap_for_training(task, cell.spec.reward_structures[cell.settings["reward"]])
        if not run_cell(cell, results, runs, env, task, status, progress, deadline, command,
                        together, mesh):
            return EXIT_TIME_LIMIT
        finished += len(pending)
    write_tables(tasks, results, os.path.join(results, "TABLES.md"))
    print(f"wrote {os.path.join(results, 'TABLES.md')}", file=sys.stderr)
    return 0


# The paper's headline finding each table is checked against: the GridToPix student ahead of
# DirectPix on the task's first metric at the end of the budget.
FINDING = ("gridtopix", "directpix")


def _seed_entries(summary: dict, routine: str, spec: TaskSpec | None = None
                  ) -> dict[int, dict]:
    """``{seed: summary entry}`` of ``routine``'s preset-budget runs in ``summary``; with
    ``spec``, only entries that report every headline metric of it (an entry without one was
    recorded by an earlier version of the task, under other metrics)."""
    out = {}
    for name, entry in summary["routines"].items():
        if spec is not None and not all(m.name in entry.get("@100%", {}) for m in spec.metrics):
            continue
        if name == routine:
            out[entry.get("seed", 0)] = entry
        elif name.startswith(routine + ".seed") and name[len(routine) + 5:].isdigit():
            out[int(name[len(routine) + 5:])] = entry
    return dict(sorted(out.items()))


def _cell_text(metric: Any, values: Sequence[float]) -> str:
    mean, half = mean_ci([metric.scale * v for v in values])
    text = format(mean, metric.fmt)
    return text if half is None else f"{text} ± {format(half, metric.fmt)}"


def finding_line(spec: TaskSpec, summary: dict) -> str | None:
    """Whether the paper's finding (:data:`FINDING`) holds in one results folder: the
    difference of the first metric at 100% with its 95% Welch interval; None when either
    routine has no finished run."""
    ours, theirs = FINDING
    metric = spec.metrics[0]
    a = [e["@100%"][metric.name] for e in _seed_entries(summary, ours, spec).values()
         if e.get("@100%", {}).get(metric.name) is not None]
    b = [e["@100%"][metric.name] for e in _seed_entries(summary, theirs, spec).values()
         if e.get("@100%", {}).get(metric.name) is not None]
    if not a or not b:
        return None
    diff, half = difference_ci([metric.scale * v for v in a], [metric.scale * v for v in b])
    sign = 1 if metric.higher_is_better else -1
    what = (f"{ours} - {theirs}, {metric.heading} @100%: {diff:+{metric.fmt}}"
            + ("" if half is None else f" ± {format(half, metric.fmt)} (95% CI)")
            + f", {len(a)} and {len(b)} seeds")
    if half is None:
        verdict = "one seed of either: no interval"
    elif sign * (diff - half) > 0:
        verdict = f"{ours} is ahead, as in the paper"
    elif sign * (diff + half) < 0:
        verdict = f"{ours} is behind, unlike the paper"
    else:
        verdict = "the interval spans 0: not resolved with these seeds"
    return f"Finding: {what}: {verdict}."


def seeds_table(spec: TaskSpec, summary: dict, settings: Mapping[str, Any]) -> str | None:
    """Markdown of one results folder's table routines over seeds: each headline metric's
    mean ± 95% t-interval at its evaluations, the seeds, env steps, mean wall time per seed,
    the devices (in the caption, or a column where the rows differ: see
    :func:`g2p_jax.experiment.devices_caption`), the host processors of each row's CPU runs where
    they differ, and the paper's numbers; None when no routine has a finished run."""
    rows, devices, processors = [], [], []
    for name in spec.table_routines:
        entries = _seed_entries(summary, name, spec)
        if not entries:
            continue
        cells = [name, ", ".join(str(k) for k in entries)]
        for m in spec.metrics:
            parts = []
            for label in m.at:
                values = [e[label][m.name] for e in entries.values()
                          if e.get(label, {}).get(m.name) is not None]
                parts.append(_cell_text(m, values) if values else "-")
            cells.append(" / ".join(parts))
        steps = {e["env_steps"] for e in entries.values()}
        wall = sum(e["wall_seconds"] for e in entries.values()) / len(entries)
        cells += [" / ".join(f"{s / 1e6:.2f}M" for s in sorted(steps)), f"{wall / 60:.1f} min"]
        devices.append(", ".join(sorted({e["device"] for e in entries.values()})))
        # Only a CPU run's trajectory follows its host's instruction set.
        cpu = [e for e in entries.values() if e["device"].startswith("cpu")]
        if cpu:
            processors.append((name, sorted({e.get("processor") or "not recorded"
                                             for e in cpu})))
        rows.append(cells)
    if not rows:
        return None
    device, per_row = devices_caption(devices, "")
    header = ["routine", "seeds", *(f"{m.heading} {' / '.join(m.at)}" for m in spec.metrics),
              "env steps", "wall time per seed", *(["device"] if per_row else []),
              *paper_headings(spec)]
    rows = ["| " + " | ".join(cells + ([dev] if per_row else [])
                              + paper_cells(spec, settings, cells[0])) + " |"
            for cells, dev in zip(rows, devices, strict=True)]
    rows += reference_rows(spec, summary, len(header) - 2 - len(spec.metrics), seeds_column=True)
    lines = [spec.caption.format(**settings, device=device),
             "Mean ± half-width of the 95% t-interval over seeds.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header), *rows]
    if len({p for _, row in processors for p in row}) > 1:
        lines += ["", "Host processors (a CPU run's rounding, and so its trajectory, depends on "
                  "the instruction set): " + "; ".join(f"{name}: {' and '.join(row)}"
                                                       for name, row in processors) + "."]
    finding = finding_line(spec, summary)
    if finding:
        lines += ["", finding]
    return "\n".join(lines) + "\n"


def write_tables(tasks: Mapping[str, TaskSpec], results: str, out_path: str,
                 scales: Sequence[str] | None = None) -> str:
    """``out_path`` (``results/TABLES.md``): per scale (default: every scale of the tasks,
    ``cpu`` and ``paper`` first), task, variant and reward structure with finished runs,
    :func:`seeds_table` and a learning-curve figure with 95% bands (``seeds_curves.png`` in
    the results folder, linked). Returns the text written."""
    from g2p_jax.plots import plot_seed_bands

    out = ["# Tables", "",
           "Written by `python experiments/reproduce.py --scale SCALE` from the runs recorded in "
           "each results folder (by it or by the task's script: each folder's `summary.json` "
           "names every run's command, device and time). Values are x100 where the paper's "
           "are percentages.",
           ""]
    root = os.path.dirname(os.path.abspath(out_path))
    if scales is None:
        declared = {s for spec in tasks.values() for s in spec.scales}
        scales = [s for s in ("cpu", "paper") if s in declared] + sorted(
            declared - {"cpu", "paper"})
    for scale in scales:
        section = []
        for spec in tasks.values():
            for variant in spec.variants(scale):
                for reward in spec.reward_structures:
                    settings = {**variant, "reward": reward}
                    folder = os.path.join(results, spec.path(settings))
                    summary = read_summary(os.path.join(folder, "summary.json"))
                    table = None if summary is None else seeds_table(spec, summary, settings)
                    if table is None:
                        continue
                    plot = plot_options(spec)
                    runs = {name: [result_name(name, k, None)
                                   for k in _seed_entries(summary, name, spec)]
                            for name in spec.table_routines}
                    png = plot_seed_bands(folder, runs, os.path.join(folder, "seeds_curves.png"),
                                          plot["metrics"], title=spec.title.format(**settings),
                                          ylims=plot["ylims"], labels=plot["labels"],
                                          colours=plot["colours"])
                    rel = os.path.relpath(png, root)
                    section += [f"### {spec.title.format(**settings)}", "", table,
                                f"Curves: [{rel}]({rel}); runs: "
                                f"[{os.path.relpath(folder, root)}/]"
                                f"({os.path.relpath(folder, root)}/).", ""]
        if section:
            out += [f"## Scale `{scale}`", "", *section]
    text = "\n".join(out).rstrip() + "\n"
    with open(out_path, "w") as f:
        f.write(text)
    return text
