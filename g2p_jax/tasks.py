"""Tasks as declarations: a :class:`TaskSpec` says everything the shared experiment main
(:func:`g2p_jax.experiment.main`), its tables, plots and progress bars need to know about one
task, so that the library itself never names a task or a metric.

A spec holds the env factory and its world presets, the learners' presets per view, the reward
structures, the task's routines (each a library routine of :data:`g2p_jax.routines.ROUTINES`
with the view its learner reads and the kind of teacher it imitates), the headline metrics, the
paper's numbers and the evaluation split. The specs of the project's tasks live in the
``g2p_tasks`` package (``tasks/``), whose ``TASKS`` is the registry: a spec needs both an env
package and this library, and the env packages must not depend on the library.

Everything here is checked when a spec is built (:meth:`TaskSpec.__post_init__`), before any
compute; :func:`check_task` goes further (it builds the env and every routine's config and traces
one evaluation abstractly) and is what the tests run for every registered spec.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax

from g2p_envs.core import Env, RewardStructure, wrap_for_training
from g2p_jax.networks import NetConfig
from g2p_jax.overrides import override_all
from g2p_jax.routines import NEEDS_TEACHER, ROUTINES, TEACHERS, TrainConfig, Trainer
from g2p_jax.runner import make_run_evaluate

# The evaluations recorded as a run's headline numbers in summary.json (and shown in tables).
HEADLINE_FRACS = ("@10%", "@100%")
# The kinds of reference policy a task's tables can show (TaskSpec.references).
# "random": uniform per-agent actions; "random_valid": uniform over the coordinated joint
# actions (tasks with coordination types); "oracle": the env's privileged oracle_action.
REFERENCE_KINDS = ("random", "random_valid", "oracle")
# Names of the shared command-line options and settings a task option must not take.
RESERVED = ("routine", "reward", "preset", "steps", "seed", "teacher", "results", "runs",
            "fresh", "no_progress", "devices", "time_limit", "compute_dtype", "encode_chunks",
            "num_envs", "device")


@dataclasses.dataclass(frozen=True)
class Metric:
    """A headline metric of a task.

    Attributes:
        name: its report name (the key in summary.json's ``@10%``/``@100%`` entries).
        key: the evaluation metric it reads (a key of the evaluation's metrics; training
            records carry it as ``train_<key>``).
        label: heading in tables and plots (default: ``name``).
        higher_is_better: which way is better.
        scale: tables show ``scale * value`` (e.g. 100 for percentages).
        fmt: format spec of a table value, e.g. ``".1f"``.
        at: the headline evaluations the table shows (a subset of :data:`HEADLINE_FRACS`).
        ylim: the plot's y-axis limits in unscaled units; None: free (e.g. rewards).
        plot: whether it gets a panel in the learning-curve plot and the progress bar.
    """

    name: str
    key: str
    label: str | None = None
    higher_is_better: bool = True
    scale: float = 1.0
    fmt: str = ".1f"
    at: tuple[str, ...] = HEADLINE_FRACS
    ylim: tuple[float, float] | None = None
    plot: bool = True

    def __post_init__(self) -> None:
        if not self.at or not set(self.at) <= set(HEADLINE_FRACS):
            raise ValueError(f"metric {self.name!r}: at={self.at} must be among "
                             f"{HEADLINE_FRACS}")
        format(1.0, self.fmt)  # a bad format spec fails here, not after a run

    @property
    def heading(self) -> str:
        return self.label or self.name

    def format(self, value: float | str | None, scaled: bool = False) -> str:
        """One table value: ``"-"`` for a missing one, text as it is, numbers times
        :attr:`scale` (unless already ``scaled``, like the paper's) in :attr:`fmt`."""
        if value is None:
            return "-"
        if isinstance(value, str):
            return value
        return format(value if scaled else self.scale * value, self.fmt)


@dataclasses.dataclass(frozen=True)
class RoutineSpec:
    """One of a task's routines: a library routine, the view its learner reads and, for the
    routines that imitate (:data:`g2p_jax.routines.NEEDS_TEACHER`), the teacher kind:
    ``"policy"`` (the task's teacher routine's run, or ``--teacher``) or ``"oracle"`` (the
    env's ``oracle_action``). ``colour``: its plot colour (default: the library routine's)."""

    routine: str
    view: str
    teacher: str = "policy"
    colour: str | None = None

    def __post_init__(self) -> None:
        if self.routine not in ROUTINES:
            raise ValueError(f"unknown library routine {self.routine!r}; choose from {ROUTINES}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"unknown teacher kind {self.teacher!r}; choose from {TEACHERS}")
        if self.teacher != "policy" and not self.needs_teacher:
            raise ValueError(f"routine {self.routine!r} imitates no teacher")

    @property
    def needs_teacher(self) -> bool:
        return self.routine in NEEDS_TEACHER

    @property
    def needs_policy_teacher(self) -> bool:
        return self.needs_teacher and self.teacher == "policy"


# The paper's four routines with the views their learners read, in table order: what a task's
# ``routines`` start from (``{**PAPER_ROUTINES, "extra": RoutineSpec(...)}`` adds a baseline).
PAPER_ROUTINES: dict[str, RoutineSpec] = {
    "expert": RoutineSpec("expert", "grid"),
    "gridtopix": RoutineSpec("gridtopix", "pixels"),
    "gridtopix_then_directpix": RoutineSpec("gridtopix_then_directpix", "pixels"),
    "directpix": RoutineSpec("directpix", "pixels"),
}


@dataclasses.dataclass(frozen=True)
class TaskOption:
    """A task's own command-line option (``--<name>``), e.g. predator-prey's number of
    predators. ``path``: the results/runs subfolder it makes, a format of the value (e.g.
    ``"n{}"``), or None for none. ``check``: returns an error message for a bad value."""

    name: str
    type: Callable[[str], Any]
    default: Any
    help: str
    path: str | None = None
    check: Callable[[Any], str | None] | None = None


@dataclasses.dataclass(frozen=True)
class PaperNumbers:
    """The paper's numbers for a task's table.

    ``values[(setting, routine)][metric name]`` holds the paper's values at that metric's
    ``at`` evaluations (fewer where the paper gives fewer), in the units the table shows
    (already scaled) or as text; ``by`` names the setting that selects them (``"reward"``,
    ``"preset"`` or a task option). Each metric with a value gets a column ``"<label>: <metric
    heading>"``."""

    values: Mapping[tuple[Any, str], Mapping[str, tuple[float | str, ...]]]
    by: str = "reward"
    label: str = "paper"


def sort_world_overrides(world: Sequence[str]) -> list[str]:
    """``FIELD=VALUE`` world overrides in the order that names their folder: by field."""
    return sorted(world, key=lambda a: a.partition("=")[0])


def world_folder(overrides: Sequence[str]) -> str:
    """The folder part that names sorted world ``overrides``: ``world-<a=1>,<b=2>``."""
    return "world-" + ",".join(overrides)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task, declared.

    Attributes:
        name: results go to ``<results>/<name>/...``, checkpoints to ``<runs>/<name>/...``;
            the script is ``experiments/<name>.py``.
        description: one line for the command's help.
        make_env: ``(world config, task options) -> bare env``.
        world_presets: per ``--preset``, the world config ``make_env`` builds.
        learner_presets: per ``--preset`` (the same names), the learners' sizes, of a type the
            task's ``train_config`` and ``net_config`` read.
        reward_learners: per preset, per reward structure, a learner preset (of the same
            type) that replaces ``learner_presets[preset]`` for the runs with that reward, for
            a structure that needs other learner settings than the preset's (e.g.
            ``{"cpu": {"terminal": ...}}``); every other reward uses the preset's.
        net_config: ``(view, learner preset) -> NetConfig`` of a learner on that view.
        train_config: ``(routine name, learner preset, steps or None, seed) -> TrainConfig``;
            its routine, view and teacher must be the routine's (checked by :meth:`config`).
        reward_structures: ``--reward`` name -> structure.
        routines: the task's routines by name, in table (and ``all``) order.
        metrics: the headline metrics, in table order.
        title: plot title and log line, a format of the settings (``{preset}``, ``{reward}``
            and the task options).
        caption: the table's first line, a format of the settings and ``{device}``.
        default_preset, default_reward: the command's defaults.
        groups: routine groups ``--routine`` takes besides the routines and ``all`` (every
            routine, in order).
        default_routine: ``--routine``'s default (a routine or a group).
        teacher_routine: the routine whose run teaches the ``"policy"``-teacher routines.
        options: the task's own command-line options.
        paper: the paper's numbers, or None.
        eval_split: the split of the fixed evaluation episodes runs are scored on.
        pixel_fields: fields of the world config that only the pixel view reads (camera,
            image size): a teacher on another view trained with other values of them still
            teaches; every other field must match (:func:`g2p_jax.experiment.check_teacher`).
        scales: per reproduction scale (``experiments/reproduce.py --scale``, e.g. ``"cpu"``,
            ``"paper"``), the task's variants at it: each a preset and task options, e.g.
            ``{"preset": "cpu", "n": 6}``. Reproduced are the routines of the group
            ``"paper"`` (default: every routine) under every reward structure.
        references: policies without learning scored on the same episodes as reference rows
            of the tables, by kind (``"random"``: uniform actions; ``"random_valid"``: uniform
            over the coordinated joint actions; ``"oracle"``: the env's ``oracle_action``)
            with their row labels, e.g. ``{"oracle": "scripted chaser"}``.
    """

    name: str
    description: str
    make_env: Callable[[Any, Mapping[str, Any]], Env]
    world_presets: Mapping[str, Any]
    learner_presets: Mapping[str, Any]
    net_config: Callable[[str, Any], NetConfig]
    train_config: Callable[[str, Any, int | None, int], TrainConfig]
    reward_structures: Mapping[str, RewardStructure]
    routines: Mapping[str, RoutineSpec]
    metrics: tuple[Metric, ...]
    title: str
    caption: str
    default_preset: str
    default_reward: str
    groups: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    default_routine: str = "main"
    teacher_routine: str = "expert"
    options: tuple[TaskOption, ...] = ()
    paper: PaperNumbers | None = None
    eval_split: str = "val"
    pixel_fields: tuple[str, ...] = ()
    scales: Mapping[str, tuple[Mapping[str, Any], ...]] = dataclasses.field(default_factory=dict)
    references: Mapping[str, str] = dataclasses.field(default_factory=dict)
    reward_learners: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        def fail(msg: str) -> None:
            raise ValueError(f"task {self.name!r}: {msg}")

        if not self.routines:
            fail("no routines")
        if set(self.world_presets) != set(self.learner_presets):
            fail(f"world presets {sorted(self.world_presets)} and learner presets "
                 f"{sorted(self.learner_presets)} differ")
        if self.default_preset not in self.learner_presets:
            fail(f"default preset {self.default_preset!r} is not a preset")
        if self.default_reward not in self.reward_structures:
            fail(f"default reward {self.default_reward!r} is not a reward structure")
        teacher = self.routines.get(self.teacher_routine)
        if teacher is None or teacher.needs_teacher:
            fail(f"teacher routine {self.teacher_routine!r} must be a routine that needs no "
                 "teacher")
        names = list(self.routines)
        for name, routine in self.routines.items():
            # "all" runs the routines in order: a student after the run that teaches it.
            if routine.needs_policy_teacher and names.index(name) < names.index(
                    self.teacher_routine):
                fail(f"routine {name!r} comes before its teacher {self.teacher_routine!r}")
        for group, members in self.groups.items():
            if group == "all" or group in self.routines:
                fail(f"group name {group!r} is taken")
            unknown = set(members) - set(self.routines)
            if not members or unknown:
                fail(f"group {group!r} has unknown routines {sorted(unknown)}")
        if self.default_routine not in self.routine_choices:
            fail(f"default routine {self.default_routine!r} is neither a routine nor a group")
        metric_names = [m.name for m in self.metrics]
        if not self.metrics or len(set(metric_names)) != len(metric_names):
            fail(f"metric names {metric_names} must be given and unique")
        for preset, world in self.world_presets.items():
            unknown = [f for f in self.pixel_fields if not hasattr(world, f)]
            if unknown:
                fail(f"pixel fields {unknown} are not fields of preset {preset!r}'s world")
        option_names = [o.name for o in self.options]
        if set(option_names) & set(RESERVED) or len(set(option_names)) != len(option_names):
            fail(f"option names {option_names} clash with each other or with {RESERVED}")
        for text in (self.title, self.caption):
            try:
                text.format(**self.settings(self.default_preset, self.default_reward),
                            device="cpu")
            except (KeyError, IndexError) as err:
                fail(f"{text!r} names an unknown setting {err}")
        for preset, by_reward in self.reward_learners.items():
            unknown = set(by_reward) - set(self.reward_structures)
            if preset not in self.learner_presets or unknown:
                fail(f"reward learners of {preset!r}: need a preset of "
                     f"{sorted(self.learner_presets)} and reward structures of "
                     f"{sorted(self.reward_structures)}, got {sorted(by_reward)}")
        if not set(self.references) <= set(REFERENCE_KINDS):
            fail(f"references {sorted(self.references)} must be among {REFERENCE_KINDS}")
        for scale, variants in self.scales.items():
            for variant in variants:
                unknown = set(variant) - {"preset", *option_names}
                if variant.get("preset") not in self.learner_presets or unknown:
                    fail(f"scale {scale!r}: variant {dict(variant)} needs a preset of "
                         f"{sorted(self.learner_presets)} and no keys but task options "
                         f"{option_names}")
        if self.paper is not None:
            if self.paper.by not in ("preset", "reward", *option_names):
                fail(f"paper numbers by {self.paper.by!r}: not a setting")
            for (_, routine), values in self.paper.values.items():
                if routine not in self.routines or not set(values) <= set(metric_names):
                    fail(f"paper numbers for {routine!r} name an unknown routine or metric")

    # ------------------------------------------------------------------------------------
    @property
    def script(self) -> str:
        return f"experiments/{self.name}.py"

    @property
    def table_routines(self) -> tuple[str, ...]:
        """The routines of the paper's tables: the group ``"paper"``, else every routine, in
        the spec's order (a teacher before its students)."""
        members = set(self.groups.get("paper", self.routines))
        return tuple(name for name in self.routines if name in members)

    def variants(self, scale: str) -> list[dict[str, Any]]:
        """The settings (preset and every task option, no reward) of ``scale``'s variants."""
        return [{k: v for k, v in self.settings(v["preset"], "", v).items() if k != "reward"}
                for v in self.scales.get(scale, ())]

    @property
    def routine_choices(self) -> tuple[str, ...]:
        """What ``--routine`` takes: every routine, every group and ``all``."""
        return (*self.routines, *self.groups, "all")

    def expand(self, routine: str) -> tuple[str, ...]:
        """The routines that ``--routine routine`` runs, in order."""
        if routine == "all":
            return tuple(self.routines)
        if routine in self.groups:
            return tuple(self.groups[routine])
        if routine in self.routines:
            return (routine,)
        raise ValueError(f"task {self.name!r} has no routine or group {routine!r}; choose "
                         f"from {self.routine_choices}")

    def settings(self, preset: str, reward: str, options: Mapping[str, Any] | None = None,
                 world: Sequence[str] = ()) -> dict[str, Any]:
        """What names one results folder: the preset, the reward, every task option (missing
        options take their defaults) and, when given, ``world``: ``FIELD=VALUE`` overrides of
        the preset's world config (``"world_overrides"``, sorted by field)."""
        given = dict(options or {})
        out = {"preset": preset, "reward": reward,
               **{o.name: given.get(o.name, o.default) for o in self.options}}
        if world:
            out["world_overrides"] = sort_world_overrides(world)
        return out

    def path(self, settings: Mapping[str, Any]) -> str:
        """The results/runs folder of ``settings`` below the roots, e.g. ``pointnav/test/
        terminal``, ``predator_prey/test/n3/shaped`` or, with world overrides,
        ``pointnav/test/world-max_rooms=1,min_rooms=1/terminal``."""
        parts = [self.name, str(settings["preset"])]
        parts += [o.path.format(settings[o.name]) for o in self.options if o.path]
        if settings.get("world_overrides"):
            parts.append(world_folder(settings["world_overrides"]))
        return "/".join([*parts, str(settings["reward"])])

    def world_config(self, preset: str, overrides: Sequence[str] = ()) -> Any:
        """Preset ``preset``'s world config with the ``FIELD=VALUE`` ``overrides`` applied
        (:func:`g2p_jax.overrides.override`; a ValueError names a bad one)."""
        world = self.world_presets[preset]
        if overrides and not dataclasses.is_dataclass(world):
            raise ValueError(f"--world: task {self.name!r}'s world config "
                             f"({type(world).__name__}) has no fields to set")
        return override_all(world, overrides, flag="--world")

    def world(self, preset: str, overrides: Sequence[str] = ()) -> dict[str, Any] | None:
        """Preset ``preset``'s world config (with ``overrides``) as JSON values (as a run
        records it); None when the config is not a dataclass (then teachers are checked by
        the preset's name)."""
        world = self.world_config(preset, overrides)
        if not dataclasses.is_dataclass(world):
            return None
        return json.loads(json.dumps(dataclasses.asdict(world)))

    def build_env(self, settings: Mapping[str, Any]) -> Env:
        """The bare env of ``settings`` (not yet wrapped for training)."""
        options = {o.name: settings[o.name] for o in self.options}
        world = self.world_config(settings["preset"], settings.get("world_overrides", ()))
        return self.make_env(world, options)

    def learner(self, preset: str, reward: str | None = None) -> Any:
        """The learner preset of runs on ``preset`` with reward structure ``reward``: its
        entry in :attr:`reward_learners`, else ``learner_presets[preset]`` (also for None)."""
        return self.reward_learners.get(preset, {}).get(reward, self.learner_presets[preset])

    def config(self, preset: str, routine: str, steps: int | None = None,
               seed: int = 0, reward: str | None = None) -> TrainConfig:
        """The :class:`TrainConfig` of routine ``routine`` (a name of :attr:`routines`) on
        preset ``preset`` with reward structure ``reward`` (:meth:`learner`; None: the
        preset's learner); ``steps`` (None: the preset's budget) overrides the budget."""
        spec = self.routines[routine]
        cfg = self.train_config(routine, self.learner(preset, reward), steps, seed)
        got = (cfg.routine, cfg.view, cfg.teacher)
        if got != (spec.routine, spec.view, spec.teacher):
            raise ValueError(f"task {self.name!r}: train_config({routine!r}) gives (routine, "
                             f"view, teacher) {got}, the routine declares "
                             f"{(spec.routine, spec.view, spec.teacher)}")
        return dataclasses.replace(cfg, eval_split=self.eval_split)


def eval_metric_keys(spec: TaskSpec, env: Env, preset: str, routine: str | None = None
                     ) -> set[str]:
    """The keys of the evaluation metrics of ``routine`` (default: the teacher routine) on
    ``env`` (the bare env of ``preset``) with the default reward, from an abstract trace of
    the evaluation that :func:`g2p_jax.runner.run` runs (no episode is simulated)."""
    env = wrap_for_training(env, spec.reward_structures[spec.default_reward])
    cfg = spec.config(preset, routine or spec.teacher_routine)
    if cfg.routine in NEEDS_TEACHER:
        raise ValueError(f"{routine!r} needs a teacher; give a routine that needs none")
    trainer = Trainer(cfg, env)
    env_params = env.default_params
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(trainer.init, key, env_params)
    out = jax.eval_shape(make_run_evaluate(trainer), state.params, env_params, key)
    return set(out)


def check_task(spec: TaskSpec, preset: str) -> None:
    """Raises ValueError naming the first problem of ``spec`` on ``preset`` beyond what its
    constructor checks: every routine's config builds and matches its declaration, every
    routine's view is one of the env's views, every headline metric is an evaluation metric.
    Costs an env build and abstract traces, no training."""
    settings = spec.settings(preset, spec.default_reward)
    env = spec.build_env(settings)
    for name, routine in spec.routines.items():
        for reward in (None, *spec.reward_learners.get(preset, {})):
            spec.config(preset, name, reward=reward)
        if routine.view not in env.view_names:
            raise ValueError(f"task {spec.name!r}: routine {name!r} reads view "
                             f"{routine.view!r}; the env has {env.view_names}")
    keys = eval_metric_keys(spec, env, preset)
    missing = [m.key for m in spec.metrics if m.key not in keys]
    if missing:
        raise ValueError(f"task {spec.name!r}: metrics {missing} are not evaluation metrics "
                         f"({sorted(keys)})")
