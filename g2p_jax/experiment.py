"""The experiment main every task's script shares: :func:`main` reads a task's declaration
(:class:`g2p_jax.tasks.TaskSpec`) and gives its command line, runs its routines with
:func:`g2p_jax.runner.run` (loading or building each one's teacher), and records them in
``summary.json``, the metrics and config files, a table beside the paper's numbers and the
learning-curve plot.

    python experiments/<task>.py [--routine R] [--reward S] [--preset P] [task options] ...
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shlex
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
from jax.sharding import Mesh

from g2p_envs.core import Env, wrap_for_training
from g2p_jax.checkpoint import aside_path, export_policy, latest_step, load_policy
from g2p_jax.errors import EXIT_TIME_LIMIT, RunError
from g2p_jax.evaluate import (
    make_evaluate_actor,
    oracle_actor,
    random_actor,
    random_valid_actor,
    summarize,
)
from g2p_jax.networks import COMPUTE_DTYPES
from g2p_jax.overrides import override_all
from g2p_jax.parallel import make_mesh
from g2p_jax.rollout import Teacher, oracle_teacher, policy_teacher
from g2p_jax.routines import TrainConfig
from g2p_jax.runner import dumps, run, strict_json
from g2p_jax.tasks import HEADLINE_FRACS, TaskSpec


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options every experiment script shares: --steps, --seed, --teacher, --results,
    --runs, --fresh, --no-progress, --devices, --time-limit, --compute-dtype, --encode-chunks,
    --num-envs."""
    p.add_argument("--steps", type=int, default=None,
                   help="environment-step budget of every routine run (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--teacher", default=None,
                   help="run dir or checkpoint of the policy teacher (default: this preset's "
                   "run of the task's teacher routine)")
    p.add_argument("--results", default="results", help="root of the committed outputs")
    p.add_argument("--runs", default="runs", help="root of checkpoints (not committed)")
    p.add_argument("--fresh", action="store_true", help="discard checkpoints instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--devices", type=int, default=1,
                   help="split the environment batch over this many local devices (0: all)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop (checkpointed) before this many seconds have passed; the same "
                   "command resumes")
    p.add_argument("--compute-dtype", default="float32", choices=sorted(COMPUTE_DTYPES),
                   help="dtype of the learners' convs and linear layers (params stay float32)")
    p.add_argument("--encode-chunks", type=int, default=None, metavar="K",
                   help="the learners' losses encode their frames in K rematerialised chunks: "
                   "less memory, about one more encoder forward (default: the preset's)")
    p.add_argument("--num-envs", type=int, default=None, metavar="B",
                   help="environments per update (default: the preset's); fewer envs give more "
                   "updates per env step. Give other --results/--runs than the preset's runs")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                   help="override one field of every routine's TrainConfig, e.g. ppo.lr=3e-4, "
                   "ppo.num_epochs=4, il.lr=1e-3, net.hidden_size=256 (repeatable; a sweep: "
                   "give other --results/--runs than the preset's runs)")


def apply_run_arguments(cfg: TrainConfig, args: argparse.Namespace) -> TrainConfig:
    """``cfg`` with the options of :func:`add_run_arguments` that shape a run (the compute
    dtype, the encode chunks, the number of envs) applied. A checkpoint made with other values
    is then refused on resume, since the configs differ."""
    net = dataclasses.replace(cfg.net, compute_dtype=args.compute_dtype)
    if args.encode_chunks is not None:
        net = dataclasses.replace(net, encode_chunks=args.encode_chunks)
    cfg = dataclasses.replace(cfg, net=net)
    if args.num_envs is not None:
        cfg = dataclasses.replace(cfg, num_envs=args.num_envs)
    return override_all(cfg, args.overrides)


def check_run_arguments(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Clear errors (``p.error``) for bad values of :func:`add_run_arguments`' options."""
    if args.devices < 0:
        p.error("--devices must be >= 0")
    if args.steps is not None and args.steps <= 0:
        p.error("--steps must be positive")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error("--time-limit must be positive")
    if args.encode_chunks is not None and args.encode_chunks < 1:
        p.error("--encode-chunks must be >= 1")
    if args.num_envs is not None and args.num_envs < 1:
        p.error("--num-envs must be >= 1")
    if args.teacher is not None and not os.path.exists(args.teacher):
        p.error(f"--teacher {args.teacher} does not exist")


def device_name() -> str:
    """e.g. ``"cpu (2 cores, x86_64)"`` or ``"gpu NVIDIA H100 80GB HBM3"``."""
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    return f"{dev.platform} {dev.device_kind}"


def processor_name(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The host CPU's model and its widest vector extension, e.g. ``"AMD EPYC, avx2"``
    (``platform.processor()`` where ``cpuinfo`` cannot be read). Recorded beside the device
    because XLA's CPU code, and so a CPU run's float rounding, depends on the instruction
    set: the same run on two x86_64 hosts can differ from its first update on."""
    try:
        with open(cpuinfo) as f:
            lines = f.read().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    fields = {}
    for line in lines:
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    widest = next((ext for ext in ("avx512f", "avx2", "avx", "sse4_2") if ext in flags), None)
    model = fields.get("model name") or platform.processor() or platform.machine()
    return model if widest is None else f"{model}, {widest}"


def field_defaults(cfg: Any) -> dict[str, Any]:
    """The defaults of the fields of dataclass ``cfg``'s class, as JSON values (as a run
    records its world); fields without a default are left out."""
    out = {}
    for f in dataclasses.fields(cfg):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return json.loads(json.dumps(out))


def world_field_differences(spec: TaskSpec, settings: Mapping[str, Any],
                            recorded: Mapping[str, Any] | None
                            ) -> list[tuple[str, Any, Any]] | None:
    """``(field, recorded value, value in settings' world)`` for each world field where a
    run's ``recorded`` world differs from the one ``settings`` builds now; None when either
    world is unknown (a run that recorded none, a world that is not a config). A field the
    record lacks was added to the config after the run, so the run had its default."""
    here = spec.world(settings["preset"], settings.get("world_overrides", ()))
    if recorded is None or here is None:
        return None
    defaults = field_defaults(spec.world_config(settings["preset"]))
    out = []
    for field in sorted(set(recorded) | set(here)):
        theirs = recorded.get(field, defaults.get(field))
        if theirs != here.get(field):
            out.append((field, theirs, here.get(field)))
    return out


def check_teacher(spec: TaskSpec, settings: Mapping[str, Any], path: str) -> None:
    """Exits with one line naming the mismatch when the policy saved under ``path`` cannot
    teach ``spec``'s routines in ``settings``' world: another task, another view than the
    teacher routine's, another world preset, or another action space or policy kind (joint
    or per agent). Runs that predate a recorded field are not checked on it."""
    try:
        policy = load_policy(path)
    except Exception as err:  # noqa: BLE001 - any unreadable checkpoint is the same answer
        raise SystemExit(f"--teacher {path}: not a loadable policy ({type(err).__name__}: "
                         f"{str(err).splitlines()[0] if str(err) else ''})") from None
    info = policy.config
    want = spec.config(settings["preset"], spec.teacher_routine, reward=settings["reward"])
    problems = []
    if info.get("task", spec.name) != spec.name:
        problems.append(f"it was trained on task {info['task']!r}, not {spec.name!r}")
    if policy.view != want.view:
        problems.append(f"it reads the {policy.view!r} view; {spec.name}'s teachers read "
                        f"{want.view!r}")
    differences = world_field_differences(spec, settings, info.get("world"))
    if differences is not None:
        # Leaving out what only the pixel view reads: a grid teacher of the same world with
        # another camera still teaches.
        problems += [f"its world has {field}={theirs}, this run's ({settings['preset']}) has "
                     f"{ours}" for field, theirs, ours in differences
                     if field not in spec.pixel_fields]
    elif info.get("preset", settings["preset"]) != settings["preset"]:
        problems.append(f"it was trained on the {info['preset']!r} world, this run is "
                        f"{settings['preset']!r}")
    for option in spec.options:
        if info.get(option.name, settings[option.name]) != settings[option.name]:
            problems.append(f"it was trained with {option.name}={info[option.name]}, this run "
                            f"has {settings[option.name]}")
    if (policy.net.num_actions, policy.net.joint) != (want.net.num_actions, want.net.joint):
        problems.append(f"it has {policy.net.num_actions} actions (joint={policy.net.joint}); "
                        f"{spec.name} needs {want.net.num_actions} (joint={want.net.joint})")
    if problems:
        raise SystemExit(f"--teacher {path} cannot teach {spec.name}: " + "; ".join(problems))


def load_teacher(env: Env, path: str) -> Teacher:
    """The policy (e.g. a grid expert) saved under ``path`` (a run directory or its
    checkpoints) as a frozen :class:`Teacher` reading its own view of ``env``'s state."""
    policy = load_policy(path)
    return policy_teacher(env, policy.view, policy.network, policy.params)


def time_left(deadline: float | None) -> float | None:
    """Seconds from now to a ``time.perf_counter()`` deadline (negative once past it); None
    for no deadline."""
    return None if deadline is None else deadline - time.perf_counter()


def out_of_time(deadline: float | None, routine: str) -> bool:
    """Whether a ``--time-limit`` deadline has passed before ``routine`` starts (then says so:
    the same command resumes there)."""
    if deadline is None or time_left(deadline) > 0:
        return False
    print(f"--time-limit reached before {routine}; run again to resume", file=sys.stderr)
    return True


def mesh_for(devices: int) -> Mesh | None:
    """The ``--devices`` option as a mesh: None for 1 (the plain one-device path), all local
    devices for 0."""
    return None if devices == 1 else make_mesh(devices or None)


def run_folder(name: str, seed: int, steps: int | None) -> str:
    """A run's checkpoint folder below its task's runs path: ``<name>/seed<k>``, with
    ``-steps<N>`` for a budget other than the preset's (``steps`` None), so that seeds and
    budgets of one routine coexist."""
    return os.path.join(name, f"seed{seed}" + ("" if steps is None else f"-steps{steps}"))


def result_name(name: str, seed: int, steps: int | None) -> str:
    """The name a run is recorded under in its results folder (files ``<it>.metrics.jsonl``,
    ``<it>.config.json``; its ``summary.json`` entry): the routine's name for seed 0 on the
    preset's budget (the runs the tables show), else ``<name>.seed<k>[.steps<N>]``."""
    if seed == 0 and steps is None:
        return name
    return f"{name}.seed{seed}" + ("" if steps is None else f".steps{steps}")


def budget_arg(spec: TaskSpec, args: argparse.Namespace, name: str) -> int | None:
    """``--steps`` when it is not the preset's budget of routine ``name`` (else None)."""
    if args.steps is None or args.steps == spec.config(args.preset, name,
                                                       reward=args.reward).total_steps:
        return None
    return args.steps


def policy_export_dir(results_dir: str, result: str) -> str:
    """Where a finished teacher run recorded as ``result`` keeps its exported policy, beside
    its metrics in ``results_dir``: ``<result>.policy/`` (a checkpoint that loads as a
    teacher, without the train state)."""
    return os.path.join(results_dir, f"{result}.policy")


def teacher_dir(spec: TaskSpec, args: argparse.Namespace, runs_dir: str,
                results_dir: str | None = None) -> str:
    """Where the policy teacher of a run is read: ``--teacher``, else the run of the task's
    teacher routine with this run's seed and ``--steps`` below ``runs_dir``, or, when that run
    is not there (a fresh clone), the policy it exported into ``results_dir``
    (:func:`policy_export_dir`) if there is one."""
    if args.teacher:
        return args.teacher
    budget = budget_arg(spec, args, spec.teacher_routine)
    path = os.path.join(runs_dir, run_folder(spec.teacher_routine, args.seed, budget))
    if results_dir is not None and not os.path.exists(path):
        exported = policy_export_dir(results_dir,
                                     result_name(spec.teacher_routine, args.seed, budget))
        if os.path.isdir(exported):
            return exported
    return path


def prepare_run(spec: TaskSpec, name: str, runs_dir: str, args: argparse.Namespace,
                env: Env, joint: bool = False, results_dir: str | None = None
                ) -> tuple[str, Teacher | None, str | None]:
    """``(run_dir, teacher, teacher_path)`` of the run of ``spec``'s routine ``name``: the run
    directory (:func:`run_folder` below ``runs_dir``; removed under ``--fresh``, and nothing
    else is) and, for a routine that imitates, its teacher: the env's oracle (over joint
    actions when the student's policy is ``joint``), or the policy of :func:`teacher_dir`,
    with a clear exit when there is none yet (``results_dir``: where to look for an exported
    teacher, see :func:`teacher_dir`)."""
    routine = spec.routines[name]
    run_dir = os.path.join(runs_dir, run_folder(name, args.seed, budget_arg(spec, args, name)))
    if args.fresh and os.path.isdir(run_dir):
        shutil.rmtree(run_dir)
    if not routine.needs_teacher:
        return run_dir, None, None
    if routine.teacher == "oracle":
        return run_dir, oracle_teacher(env, joint=joint), None
    teacher_path = teacher_dir(spec, args, runs_dir, results_dir)
    if not os.path.exists(teacher_path):
        raise SystemExit(f"{name} needs a teacher: run --routine {spec.teacher_routine} "
                         "first or pass --teacher PATH")
    return run_dir, load_teacher(env, teacher_path), teacher_path


def read_summary(path: str) -> dict | None:
    """The summary at ``path``; None when there is none. A file that is not a summary (not
    JSON, or without its ``routines``) is moved aside to ``<path>.garbled-<time>`` with a
    one-line warning naming both paths, and reads as none: the runs it recorded keep their
    metrics files, and recording them again rebuilds their entries."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            summary = json.load(f)
        if not isinstance(summary, dict) or not isinstance(summary.get("routines"), dict):
            raise ValueError("no 'routines' mapping")
    except (ValueError, UnicodeDecodeError) as err:
        aside = aside_path(path, "garbled")
        os.replace(path, aside)
        print(f"warning: {path} is not a readable summary ({type(err).__name__}: "
              f"{str(err).splitlines()[0] if str(err) else ''}); moved it to {aside}",
              file=sys.stderr)
        return None
    return summary


def load_summary(results_dir: str, command: str) -> dict:
    """``results_dir/summary.json`` (or a fresh one, see :func:`read_summary`) stamped with
    this device and command."""
    summary = read_summary(os.path.join(results_dir, "summary.json")) or {"routines": {}}
    summary.update(device=device_name(), command=command, jax=jax.__version__)
    return summary


def _merge_from_disk(summary: dict, path: str, keep: str) -> None:
    """Take the other routines' entries from ``path`` as it is now: another process may have
    recorded a routine into the same results since this one read the summary."""
    on_disk = read_summary(path) or {"routines": {}}
    for name, entry in on_disk["routines"].items():
        if name != keep:
            summary["routines"][name] = entry


def write_json_atomic(path: str, obj: dict) -> None:
    """Write strict JSON through a temporary file and a rename, so a reader never sees half a
    file."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(dumps(obj, indent=2))
    os.replace(tmp, path)


def run_and_record(
    cfg: TrainConfig,
    env: Env,
    env_params: Any,
    summary: dict,
    results_dir: str,
    run_dir: str,
    command: str,
    metrics: Sequence[str] | Mapping[str, str],
    teacher: Teacher | None = None,
    teacher_path: str | None = None,
    run_info: dict | None = None,
    progress: bool = True,
    mesh: Mesh | None = None,
    table: Callable[[dict], str] | None = None,
    title: str = "",
    plot: dict | None = None,
    time_limit_s: float | None = None,
    name: str | None = None,
    progress_metrics: Sequence[str] = (),
    export: bool = False,
) -> dict | None:
    """Train ``cfg`` (resuming from ``run_dir``), then write into ``results_dir``, under the
    run's ``name`` (default: ``cfg.routine``; a task's routine name, e.g. PointNav's
    ``shortest_path_il`` for a ``gridtopix`` run with the oracle teacher):
    ``<name>.metrics.jsonl`` and ``.config.json``, the run's entry of ``summary.json``
    (``{"@10%": {metric: value}, "@100%": ..., "evals", "env_steps", "wall_seconds", "device",
    "devices", "command", "teacher"}``; ``metrics`` names the evaluation metrics to report, or
    maps report names to them), ``table.md`` (from ``table(summary)``) and
    ``learning_curves.png`` (``plot``: keyword arguments of
    :func:`g2p_jax.plots.plot_learning_curves`, which draws nothing without them).
    ``wall_seconds`` is the time of every chunk and evaluation, summed over all the calls that
    trained the run (compiles included). ``progress_metrics``: the evaluation metric keys the
    progress bar shows. ``export``: the run is a teacher (its task's teacher routine), whose
    policy a finished run also writes to ``<name>.policy/`` (:func:`policy_export_dir`).

    Returns the evaluations, or ``None`` when ``time_limit_s`` stopped the run before its end
    (then nothing is written but the metrics; the same call later resumes it)."""
    t_run = time.perf_counter()
    evals = run(cfg, env, env_params, run_dir, teacher=teacher,
                run_info={"teacher": teacher_path, **(run_info or {})}, progress=progress,
                mesh=mesh, time_limit_s=time_limit_s, progress_metrics=progress_metrics,
                name=name or cfg.routine)
    return record_run(cfg, evals, summary, results_dir, run_dir, command, metrics,
                      teacher_path=teacher_path, devices=1 if mesh is None else mesh.size,
                      table=table, title=title, plot=plot, name=name,
                      call_seconds=time.perf_counter() - t_run, export=export)


def record_run(
    cfg: TrainConfig,
    evals: dict,
    summary: dict,
    results_dir: str,
    run_dir: str,
    command: str,
    metrics: Sequence[str] | Mapping[str, str],
    teacher_path: str | None = None,
    devices: int = 1,
    table: Callable[[dict], str] | None = None,
    title: str = "",
    plot: dict | None = None,
    name: str | None = None,
    call_seconds: float | None = None,
    export: bool = False,
) -> dict | None:
    """The recording half of :func:`run_and_record`, for a run that :func:`g2p_jax.runner.run`
    (or :func:`g2p_jax.runner.run_seeds`) left in ``run_dir`` with evaluations ``evals``:
    copies its metrics and config into ``results_dir`` (an unfinished run only where
    ``summary`` records no finished run of that name) and, when it has finished, writes its
    ``summary.json`` entry, the table and the plot (the arguments are
    :func:`run_and_record`'s). A finished run that replaces a recorded one of the same name
    with other evaluations (a teacher trained again for its policy export, on another
    processor) sets its students aside (:func:`set_aside_students`). Returns ``evals``, or
    None for an unfinished run."""
    routine = name or cfg.routine
    names = dict(metrics) if isinstance(metrics, Mapping) else {m: m for m in metrics}
    finished = latest_step(os.path.join(run_dir, "checkpoints")) == cfg.num_chunks
    # An unfinished retrain of a recorded run (a teacher trained again for its policy export)
    # leaves the recorded run's files alone until it finishes.
    if finished or routine not in summary["routines"]:
        for file in ("metrics.jsonl", "config.json"):
            shutil.copy(os.path.join(run_dir, file),
                        os.path.join(results_dir, f"{routine}.{file}"))
    if not finished:
        print(f"{routine}: stopped early; not recorded in summary.json", file=sys.stderr)
        return None
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        seconds = sum(json.loads(line)["seconds"] for line in f if line.strip())
    earlier = summary["routines"].get(routine)
    summary["routines"][routine] = {
        **{label: {metric: ev[key] for metric, key in names.items()}
           for label, ev in evals.items() if label in HEADLINE_FRACS},
        "evals": evals,
        "env_steps": cfg.num_updates * cfg.steps_per_update,
        "wall_seconds": seconds,
        "last_call_seconds": call_seconds,
        "device": device_name(),
        "processor": processor_name(),
        "devices": devices,
        "command": command,
        "teacher": teacher_path,
        "seed": cfg.seed,
    }
    if export:  # a teacher that a clone without this run's checkpoints can still learn from
        out = policy_export_dir(results_dir, routine)
        if os.path.isdir(out):
            shutil.rmtree(out)
        export_policy(run_dir, out)
    _merge_from_disk(summary, os.path.join(results_dir, "summary.json"), keep=routine)
    if earlier is not None and earlier.get("evals") != strict_json(evals):
        set_aside_students(summary, results_dir, routine, run_dir,
                           f"its teacher {routine} was trained again and evaluates otherwise "
                           f"(@100%: {_brief(earlier.get('@100%'))} before, "
                           f"{_brief(summary['routines'][routine].get('@100%'))} now; "
                           f"processor then {earlier.get('processor', 'not recorded')}, now "
                           f"{processor_name()})")
    write_json_atomic(os.path.join(results_dir, "summary.json"), summary)
    if table is not None:
        with open(os.path.join(results_dir, "table.md"), "w") as f:
            f.write(table(summary))
    final = evals.get("@100%", {})
    shown = " ".join(f"{metric} {_number(final.get(key))}" for metric, key in names.items())
    print(f"{routine}: val {shown} ({seconds:.0f}s)", file=sys.stderr)
    if plot is None:
        return evals
    try:
        from g2p_jax.plots import plot_learning_curves
    except ImportError as err:  # e.g. a bare GPU image without matplotlib
        print(f"no learning-curve plot: {err}", file=sys.stderr)
    else:
        plot_learning_curves(results_dir, os.path.join(results_dir, "learning_curves.png"),
                             title=title, **plot)
    return evals


def teaches(teacher_path: str | None, results_dir: str, routine: str, run_dir: str) -> bool:
    """Whether a summary entry's ``teacher`` path names the run ``run_dir`` recorded as
    ``routine`` in ``results_dir``, or the policy it exported there (paths compared by their
    last folders, so a run recorded from another checkout or runs root still matches)."""
    if not teacher_path:
        return False
    parts = os.path.normpath(teacher_path).split(os.sep)
    run_parts = os.path.normpath(run_dir).split(os.sep)
    export_parts = os.path.normpath(policy_export_dir(results_dir, routine)).split(os.sep)
    return parts[-3:] == run_parts[-3:] or parts[-2:] == export_parts[-2:]


def set_aside_students(summary: dict, results_dir: str, routine: str, run_dir: str,
                       reason: str) -> list[str]:
    """Moves the entries of ``summary`` whose teacher is ``routine``'s run (:func:`teaches`)
    from ``summary["routines"]`` to ``summary["stale"]``, each with ``reason``, and their
    metrics and config files into ``results_dir/stale/``: a student of a teacher that was
    trained again with other numbers no longer belongs beside it in a table (a CPU run's
    rounding, and so its trajectory, depends on the processor's instruction set), and a
    reproduction trains it again. Returns the names set aside."""
    names = [name for name, entry in summary["routines"].items()
             if name != routine and teaches(entry.get("teacher"), results_dir, routine, run_dir)]
    for name in names:
        summary.setdefault("stale", {})[name] = {**summary["routines"].pop(name),
                                                 "stale": reason}
        os.makedirs(os.path.join(results_dir, "stale"), exist_ok=True)
        for file in ("metrics.jsonl", "config.json"):
            path = os.path.join(results_dir, f"{name}.{file}")
            if os.path.exists(path):
                os.replace(path, os.path.join(results_dir, "stale", f"{name}.{file}"))
        print(f"{name}: set aside into {os.path.join(results_dir, 'stale')}: {reason}",
              file=sys.stderr)
    return names


def _brief(point: Mapping[str, float] | None) -> str:
    return ", ".join(f"{k} {_number(v)}" for k, v in (point or {}).items()) or "-"


def _number(value: Any) -> str:
    return "-" if value is None else f"{value:.3f}"


def evaluate_references(spec: TaskSpec, env: Env, env_params: Any) -> dict[str, dict]:
    """``{kind: {"label", metric name: value}}``: each of ``spec``'s reference policies
    (:attr:`TaskSpec.references`) scored on the fixed episodes of its evaluation split, on
    ``env`` as trained (its reward structure), with key 0. A results folder's summary keeps
    them once scored (they depend on its settings alone); delete its ``references`` entry to
    score them again. Metrics of a policy's distribution (FurnMove's invalid mass) are None:
    these actors have none."""
    out = {}
    for kind, label in spec.references.items():
        actor = {"oracle": oracle_actor, "random": random_actor,
                 "random_valid": random_valid_actor}[kind](env)
        evaluate = jax.jit(make_evaluate_actor(env, actor, spec.eval_split))
        ev = summarize(evaluate(env_params, jax.random.PRNGKey(0)))
        out[kind] = {"label": label, **{m.name: ev.get(m.key) for m in spec.metrics}}
    return out


def plot_options(spec: TaskSpec) -> dict:
    """Keyword arguments of :func:`g2p_jax.plots.plot_learning_curves` for ``spec``'s plotted
    metrics (their keys, y-limits, labels) and its routines' colours."""
    plotted = [m for m in spec.metrics if m.plot]
    return {"metrics": tuple(m.key for m in plotted), "ylims": tuple(m.ylim for m in plotted),
            "labels": tuple(m.heading for m in plotted),
            "colours": {name: r.colour for name, r in spec.routines.items() if r.colour}}


def run_info_of(spec: TaskSpec, settings: Mapping[str, Any]) -> dict:
    """What a run of ``spec`` in ``settings`` records beside its config: the task, the
    settings and the world config (which :func:`check_teacher` compares)."""
    info = {"task": spec.name, **settings}
    world = spec.world(settings["preset"], settings.get("world_overrides", ()))
    if world is not None:
        info["world"] = world
    return info


def devices_caption(row_devices: Sequence[str], default: str) -> tuple[str, bool]:
    """What a table's caption says of the device of its rows (``row_devices``, one string per
    row: a device or several joined), and whether the rows need a device column: one device
    is named in the caption (``default`` when there are no rows); rows trained on different
    devices (a teacher on a CPU, its students on a GPU) get a column instead."""
    distinct = set(row_devices)
    if len(distinct) > 1:
        return "device per row", True
    return next(iter(distinct), default), False


def summary_table(spec: TaskSpec, summary: dict, settings: Mapping[str, Any]) -> str:
    """Markdown of a summary: the spec's caption, then one row per recorded routine (in the
    spec's order) with each headline metric at its evaluations (scaled and formatted as the
    metric says), the env steps, the wall time and the paper's numbers for these settings.
    The caption names the device; where the rows were trained on different devices (a teacher
    trained on a CPU, its students on a GPU) a device column names each row's instead."""
    shown = [summary["routines"][name] for name in spec.routines if name in summary["routines"]]
    device, per_row = devices_caption([entry.get("device", summary["device"]) for entry in shown],
                                      summary["device"])
    header = ["routine", *(f"{m.heading} {' / '.join(m.at)}" for m in spec.metrics),
              "env steps", "wall time", *(["device"] if per_row else []),
              *paper_headings(spec)]
    caption = spec.caption.format(**settings, device=device)
    if settings.get("world_overrides"):
        caption += f" World overrides: {', '.join(settings['world_overrides'])}."
    lines = [caption, "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name in spec.routines:
        entry = summary["routines"].get(name)
        if entry is None:
            continue
        cells = [name]
        cells += [" / ".join(m.format(entry.get(label, {}).get(m.name)) for label in m.at)
                  for m in spec.metrics]
        cells += [f"{entry['env_steps'] / 1e6:.2f}M", f"{entry['wall_seconds'] / 60:.1f} min"]
        cells += [entry.get("device", summary["device"])] if per_row else []
        cells += paper_cells(spec, settings, name)
        lines.append("| " + " | ".join(cells) + " |")
    lines += reference_rows(spec, summary, len(header) - 1 - len(spec.metrics))
    return "\n".join(lines) + "\n"


def _paper_metrics(spec: TaskSpec) -> list:
    """The headline metrics the paper gives a number for (each gets a column)."""
    paper = spec.paper
    return [] if paper is None else [
        m for m in spec.metrics if any(m.name in v for v in paper.values.values())]


def paper_headings(spec: TaskSpec) -> list[str]:
    """The headings of a table's paper columns, ``"<label>: <metric heading>"``."""
    return [f"{spec.paper.label}: {m.heading}" for m in _paper_metrics(spec)]


def paper_cells(spec: TaskSpec, settings: Mapping[str, Any], routine: str) -> list[str]:
    """The paper's numbers for ``routine`` in ``settings``, one cell per paper column."""
    if spec.paper is None:
        return []
    numbers = spec.paper.values.get((settings[spec.paper.by], routine), {})
    return [" / ".join(m.format(v, scaled=True) for v in numbers[m.name])
            if numbers.get(m.name) else "-" for m in _paper_metrics(spec)]


def reference_rows(spec: TaskSpec, summary: dict, blanks: int, seeds_column: bool = False
                   ) -> list[str]:
    """Table rows of the reference policies in ``summary`` (see :func:`evaluate_references`):
    each metric at its last evaluation slot (they do not train), then ``blanks`` empty cells."""
    rows = []
    for ref in summary.get("references", {}).values():
        cells = [f"{ref['label']} (reference)", *(["-"] if seeds_column else [])]
        cells += [" / ".join(["-"] * (len(m.at) - 1) + [m.format(ref.get(m.name))])
                  for m in spec.metrics]
        rows.append("| " + " | ".join(cells + ["-"] * blanks) + " |")
    return rows


# A budget that whole chunks of updates change by more than this share is refused.
BUDGET_TOLERANCE = 0.05


def _writable(path: str, flag: str) -> str | None:
    """None when folder ``path`` can be made and written (tried in its nearest existing
    ancestor, so nothing is left behind), else why not."""
    existing = os.path.abspath(path)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    try:
        if not os.path.isdir(existing):
            raise NotADirectoryError(f"{existing} is a file")
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".write-check-"):
            pass
    except OSError as err:
        return f"{flag} {path}: cannot write there ({err})"
    return None


def check_plan(spec: TaskSpec, args: argparse.Namespace, configs: Mapping[str, TrainConfig],
               results_dir: str, runs_dir: str) -> list[str]:
    """Everything about a command that can be checked before the env is built, in one place;
    exits with one line for the first problem: the device count, the split of every run's
    environments over devices and minibatches, a budget that whole chunks would change by
    more than :data:`BUDGET_TOLERANCE` (when ``--steps`` set it), and
    folders that cannot be written. Returns notes to print: budgets that round a little."""
    available = jax.local_device_count()
    devices = args.devices or available
    if devices > available:
        raise SystemExit(f"--devices {args.devices}: only {available} local "
                         f"{jax.devices()[0].platform} device{'s' * (available > 1)} here")
    notes = []
    for name, cfg in configs.items():
        b = cfg.num_envs
        if b % devices:
            raise SystemExit(f"{name}: {b} environments do not split over {devices} devices; "
                             f"give --num-envs a multiple of {devices}")
        for kind, _ in cfg.phases:
            hyper = cfg.ppo if kind == "rl" else cfg.il
            parts = hyper.num_minibatches * cfg.shuffle_groups
            if b % (parts * devices):
                raise SystemExit(
                    f"{name}: {b} environments do not split into {hyper.num_minibatches} "
                    f"{kind} minibatches x {cfg.shuffle_groups} groups x {devices} devices; "
                    f"give --num-envs a multiple of {parts * devices}")
        actual = cfg.num_updates * cfg.steps_per_update
        if actual == cfg.total_steps:
            continue
        change = abs(actual - cfg.total_steps) / cfg.total_steps
        what = (f"{name}: a budget of {cfg.total_steps:,} steps is {cfg.num_chunks} chunks x "
                f"{cfg.updates_per_chunk} updates x {cfg.num_envs} envs x {cfg.rollout_len} "
                f"steps = {actual:,} steps")
        if args.steps is not None and change > BUDGET_TOLERANCE:
            unit = cfg.num_chunks * cfg.steps_per_update
            raise SystemExit(f"{what}, {change:.0%} off; ask for a multiple of {unit:,} "
                             "(or change --num-envs)")
        notes.append(what)
    for path, flag in ((results_dir, "--results"), (runs_dir, "--runs")):
        problem = _writable(path, flag)
        if problem:
            raise SystemExit(problem)
    return notes


def parse_args(spec: TaskSpec, argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of ``spec``'s script: ``--routine`` (a routine, a group or ``all``),
    ``--reward``, the task's own options, ``--preset``, ``--world`` and
    :func:`add_run_arguments`' options; bad values exit with a usage message."""
    p = argparse.ArgumentParser(prog=os.path.basename(spec.script), description=spec.description)
    groups = "".join(f"'{g}' ({', '.join(m)}), " for g, m in spec.groups.items())
    p.add_argument("--routine", default=spec.default_routine, choices=spec.routine_choices,
                   help=f"one routine, or {groups}or 'all' (every routine, in order)")
    p.add_argument("--reward", default=spec.default_reward, choices=sorted(spec.reward_structures))
    for option in spec.options:
        p.add_argument(f"--{option.name}", type=option.type, default=option.default,
                       help=option.help)
    p.add_argument("--preset", default=spec.default_preset, choices=sorted(spec.learner_presets))
    p.add_argument("--world", action="append", default=[], metavar="FIELD=VALUE",
                   dest="world_overrides",
                   help="override one field of the preset's world config, e.g. max_rooms=2 "
                   "(repeatable); the runs go to a folder named after the overrides")
    add_run_arguments(p)
    args = p.parse_args(argv)
    check_run_arguments(p, args)
    try:
        spec.world_config(args.preset, args.world_overrides)
    except ValueError as err:
        p.error(str(err))
    for option in spec.options:
        message = None if option.check is None else option.check(getattr(args, option.name))
        if message:
            p.error(message)
    return args


def main(spec: TaskSpec, argv: list[str] | None = None) -> dict:
    """Runs ``spec``'s command line (``argv``; default ``sys.argv[1:]``): each routine of
    ``--routine`` in turn, resuming from its checkpoints under ``<runs>/<where>/<routine>/
    seed<k>[-steps<N>]/`` and recorded below ``<results>/<where>/`` (:func:`run_and_record`:
    metrics, config, ``summary.json``, ``table.md``, ``learning_curves.png``; under
    :func:`result_name`), where ``<where>`` is ``<task>/<preset>[/<options>][/world-<overrides>]/
    <reward>`` (:meth:`TaskSpec.path`). Every config is built, every needed teacher checked
    and the plan validated (:func:`check_plan`) before the env is. Returns the summary (``{"device",
    "devices", "command", "jax", "routines": {name: entry}}``).

    Exits (``SystemExit``) with one line on a problem (status 1; :class:`RunError` errors such as
    a non-finite loss included), and with status :data:`g2p_jax.errors.EXIT_TIME_LIMIT` (75)
    when ``--time-limit`` stopped it cleanly: the same command then resumes."""
    try:
        return _main(spec, argv)
    except RunError as err:
        raise SystemExit(f"error: {err}") from None


def _main(spec: TaskSpec, argv: list[str] | None) -> dict:
    args = parse_args(spec, argv)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python", spec.script] + [shlex.quote(a) for a in given])
    settings = spec.settings(args.preset, args.reward,
                             {o.name: getattr(args, o.name) for o in spec.options},
                             world=args.world_overrides)
    where = spec.path(settings)
    results_dir, runs_dir = os.path.join(args.results, where), os.path.join(args.runs, where)
    title = spec.title.format(**settings)
    names = spec.expand(args.routine)
    try:
        configs = {name: apply_run_arguments(spec.config(args.preset, name, args.steps,
                                                         args.seed, args.reward), args)
                   for name in names}
    except ValueError as err:
        raise SystemExit(str(err)) from None
    for i, name in enumerate(names):
        trained_here = spec.teacher_routine in names[:i]
        if not spec.routines[name].needs_policy_teacher or (trained_here and not args.teacher):
            continue
        teacher_path = teacher_dir(spec, args, runs_dir, results_dir)
        if not os.path.exists(teacher_path):
            raise SystemExit(f"{name} needs a teacher: run --routine {spec.teacher_routine} "
                             "first or pass --teacher PATH")
        check_teacher(spec, settings, teacher_path)
    for note in check_plan(spec, args, configs, results_dir, runs_dir):
        print(f"note: {note}", file=sys.stderr)
    os.makedirs(results_dir, exist_ok=True)
    summary = load_summary(results_dir, command)

    t0 = time.perf_counter()
    deadline = None if args.time_limit is None else t0 + args.time_limit
    task = spec.build_env(settings)
    env = wrap_for_training(task, spec.reward_structures[args.reward])
    print(f"built {title} in {time.perf_counter() - t0:.1f}s on {device_name()}",
          file=sys.stderr)
    if spec.references and set(summary.get("references", {})) != set(spec.references):
        summary["references"] = evaluate_references(spec, env, task.default_params)
    mesh = mesh_for(args.devices)
    summary["devices"] = 1 if mesh is None else mesh.size
    plot = plot_options(spec)
    run_info = run_info_of(spec, settings)
    for name in names:
        if out_of_time(deadline, name):
            raise SystemExit(EXIT_TIME_LIMIT)
        run_dir, teacher, teacher_path = prepare_run(spec, name, runs_dir, args, env,
                                                     joint=configs[name].net.joint,
                                                     results_dir=results_dir)
        done = run_and_record(configs[name], env, task.default_params, summary, results_dir,
                              run_dir, command, metrics={m.name: m.key for m in spec.metrics},
                              teacher=teacher, teacher_path=teacher_path, run_info=run_info,
                              progress=not args.no_progress, mesh=mesh,
                              table=lambda s: summary_table(spec, s, settings), title=title,
                              plot=plot, time_limit_s=time_left(deadline),
                              name=result_name(name, args.seed, budget_arg(spec, args, name)),
                              progress_metrics=plot["metrics"],
                              export=name == spec.teacher_routine)
        if done is None:  # out of time: the same command resumes here
            raise SystemExit(EXIT_TIME_LIMIT)
    return summary
