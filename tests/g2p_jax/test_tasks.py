"""g2p_jax.tasks and the shared experiment main: every registered task spec is well-formed, a
toy spec runs through :func:`g2p_jax.experiment.main` (teacher routine, policy and oracle
teachers, files named by the spec's routine names), and bad specs or arguments fail clearly
before anything is computed."""

import dataclasses
import json
import os
import shutil

import jax
import numpy as np
import pytest
from toy_env import Toy
from toy_task import TOY_ROUTINES, toy_spec, toy_train_config

from g2p_jax import experiment
from g2p_jax.checkpoint import load_policy
from g2p_jax.tasks import Metric, PaperNumbers, RoutineSpec, TaskOption, check_task
from g2p_tasks import TASKS


def test_a_toy_spec_runs_every_routine_through_the_shared_main(tmp_path):
    spec, built = toy_spec()
    results, runs = tmp_path / "results", tmp_path / "runs"
    summary = experiment.main(spec, ["--routine", "all", "--results", str(results),
                                     "--runs", str(runs), "--no-progress"])
    out = results / "toy" / "test" / "len8" / "terminal"
    assert built == [{"length": 8}]  # one env, with the option's default
    on_disk = json.loads((out / "summary.json").read_text())
    assert list(on_disk["routines"]) == list(summary["routines"]) == list(TOY_ROUTINES)
    assert on_disk["devices"] == 1 and on_disk["command"].startswith("python experiments/toy.py")
    for name, entry in on_disk["routines"].items():
        assert (out / f"{name}.metrics.jsonl").exists() and (out / f"{name}.config.json").exists()
        for label in ("@10%", "@100%"):
            assert entry[label] == {"right": entry["evals"][label]["success"],
                                    "right_at_end": entry["evals"][label]["success"]}
        assert entry["processor"] == experiment.processor_name()
    # The policy teacher is the teacher routine's run; the oracle needs none.
    assert on_disk["routines"]["student"]["teacher"] == str(
        runs / "toy/test/len8/terminal/grid_rl/seed0")
    assert on_disk["routines"]["oracle_il"]["teacher"] is None
    saved = json.loads((out / "oracle_il.config.json").read_text())
    assert (saved["train"]["routine"], saved["train"]["teacher"]) == ("gridtopix", "oracle")
    assert saved["length"] == 8 and saved["preset"] == "test"  # the settings are recorded
    assert os.path.isdir(runs / "toy/test/len8/terminal/oracle_il/seed0/checkpoints")
    # The table: the spec's caption, its metrics scaled and formatted, the paper's numbers.
    table = (out / "table.md").read_text().splitlines()
    assert table[0].startswith("Toy, test, cpu")
    assert table[2] == ("| routine | Right @10% / @100% | right_at_end @100% | env steps | "
                        "wall time | paper: Right |")
    rows = {line.split(" | ")[0][2:]: line for line in table[4:]}
    assert list(rows) == list(TOY_ROUTINES)
    student = on_disk["routines"]["student"]
    assert rows["student"].startswith(
        f"| student | {100 * student['@10%']['right']:.1f} / {100 * student['@100%']['right']:.1f}"
        f" | {student['@100%']['right_at_end']:.3f} | 0.00M |")
    assert rows["student"].endswith("| 12.5 / n/a |") and rows["grid_rl"].endswith("| - |")
    assert (out / "learning_curves.png").stat().st_size > 10_000


def test_a_finished_teacher_exports_its_policy_and_a_clone_without_its_run_learns_from_it(
        tmp_path):
    spec, _ = toy_spec()
    results, runs = tmp_path / "results", tmp_path / "runs"
    common = ["--results", str(results), "--runs", str(runs), "--no-progress"]
    out, run = results / "toy/test/len8/terminal", runs / "toy/test/len8/terminal/grid_rl/seed0"
    experiment.main(spec, ["--routine", "grid_rl", *common])
    exported, trained = load_policy(str(out / "grid_rl.policy")), load_policy(str(run))
    assert exported.config == trained.config
    assert jax.tree.all(jax.tree.map(np.array_equal, exported.params, trained.params))
    assert sorted(os.listdir(out / "grid_rl.policy/checkpoints")) == [str(spec.config(
        "test", "grid_rl").num_chunks)]  # the last checkpoint alone, without the train state
    # Without the teacher's run the export teaches, and the summary names it.
    shutil.rmtree(runs)
    summary = experiment.main(spec, ["--routine", "student", *common])
    assert summary["routines"]["student"]["teacher"] == str(out / "grid_rl.policy")
    assert not (out / "student.policy").exists()
    # A run of the teacher's routine that finishes again replaces the export.
    before = os.path.getmtime(out / "grid_rl.policy")
    experiment.main(spec, ["--routine", "grid_rl", "--fresh", *common])
    assert os.path.getmtime(out / "grid_rl.policy") > before


def test_bad_arguments_fail_before_the_env_is_built(tmp_path):
    spec, built = toy_spec()
    common = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs")]
    # A student without its teacher's run (nor --teacher, nor the teacher earlier in the list).
    with pytest.raises(SystemExit, match="student needs a teacher: run --routine grid_rl"):
        experiment.main(spec, ["--routine", "student", *common])
    for bad in (["--routine", "expert"], ["--length", "0"], ["--preset", "paper"],
                ["--steps", "0"], ["--world", "num_actions=3"]):  # its world is a plain dict
        with pytest.raises(SystemExit) as err:
            experiment.main(spec, [*bad, *common])
        assert err.value.code == 2, bad  # argparse's usage error
    assert built == [] and not (tmp_path / "results").exists()


@dataclasses.dataclass(frozen=True)
class ToyWorld:
    num_actions: int = 4
    shade: float = 0.0  # read by nothing: a world field that a run can set


def test_world_overrides_name_the_folder_reach_the_env_and_guard_the_teacher(tmp_path):
    worlds = []

    def make_env(world, options):
        worlds.append(world)
        return Toy(num_actions=world.num_actions, length=options["length"])

    spec, _ = toy_spec(world_presets={"test": ToyWorld()}, make_env=make_env)
    results, runs = tmp_path / "results", tmp_path / "runs"
    common = ["--results", str(results), "--runs", str(runs), "--no-progress"]
    for bad in (["--world", "shade"], ["--world", "nope=1"], ["--world", "shade=dark"]):
        with pytest.raises(SystemExit) as err:
            experiment.main(spec, [*bad, *common])
        assert err.value.code == 2, bad  # usage errors, before anything is built
    assert worlds == [] and not results.exists()

    experiment.main(spec, ["--routine", "grid_rl", "--world", "shade=0.5", *common])
    assert worlds == [ToyWorld(shade=0.5)]
    out = results / "toy/test/len8/world-shade=0.5/terminal"
    saved = json.loads((out / "grid_rl.config.json").read_text())
    assert saved["world"] == {"num_actions": 4, "shade": 0.5}
    assert saved["world_overrides"] == ["shade=0.5"]
    assert (out / "table.md").read_text().splitlines()[0].endswith("World overrides: shade=0.5.")
    # A student of the preset's own world refuses that teacher, before building its env; one
    # of the same world finds it in its own folder.
    teacher = runs / "toy/test/len8/world-shade=0.5/terminal/grid_rl/seed0"
    with pytest.raises(SystemExit, match=r"its world has shade=0.5, this run's \(test\) has 0.0"):
        experiment.main(spec, ["--routine", "student", "--teacher", str(teacher), *common])
    assert len(worlds) == 1
    summary = experiment.main(spec, ["--routine", "student", "--world", "shade=0.5", *common])
    assert summary["routines"]["student"]["teacher"] == str(teacher)
    assert worlds[-1] == ToyWorld(shade=0.5)


@dataclasses.dataclass(frozen=True)
class ToyWorldLater(ToyWorld):
    gloss: float = 0.0  # a field added after the teacher ran


def test_a_teacher_recorded_before_a_world_field_existed_had_its_default(tmp_path):
    def make_env(world, options):
        return Toy(num_actions=world.num_actions, length=options["length"])

    common = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs"),
              "--no-progress"]
    before, _ = toy_spec(world_presets={"test": ToyWorld()}, make_env=make_env)
    experiment.main(before, ["--routine", "grid_rl", *common])
    after, _ = toy_spec(world_presets={"test": ToyWorldLater()}, make_env=make_env)
    teacher = str(tmp_path / "runs/toy/test/len8/terminal/grid_rl/seed0")
    with pytest.raises(SystemExit, match=r"its world has gloss=0.0, this run's \(test\) has 0.5"):
        experiment.main(after, ["--routine", "student", "--world", "gloss=0.5", "--teacher",
                                teacher, *common])
    summary = experiment.main(after, ["--routine", "student", *common])
    assert summary["routines"]["student"]["teacher"] == teacher


def test_world_overrides_are_typed_sorted_and_name_the_path():
    spec = TASKS["pointnav"]
    settings = spec.settings("test", "terminal", world=["min_geodesic_ratio=0", "max_rooms=1"])
    assert settings["world_overrides"] == ["max_rooms=1", "min_geodesic_ratio=0"]
    assert spec.path(settings) == "pointnav/test/world-max_rooms=1,min_geodesic_ratio=0/terminal"
    world = spec.world_config("test", settings["world_overrides"])
    assert (world.max_rooms, world.min_geodesic_ratio) == (1, 0.0)
    assert isinstance(world.min_geodesic_ratio, float)
    assert spec.world("test", ["max_rooms=1"])["max_rooms"] == 1
    assert spec.world("test")["max_rooms"] == 2  # the preset's own
    assert "world_overrides" not in spec.settings("test", "terminal")
    with pytest.raises(ValueError, match="--world nope: PointNavConfig has no field 'nope'"):
        spec.world_config("test", ["nope=1"])


@pytest.mark.parametrize("change, message", [
    (dict(teacher_routine="student"), "must be a routine that needs no teacher"),
    (dict(groups={"main": ("grid_rl", "nope")}), "unknown routines"),
    (dict(groups={"all": ("grid_rl",)}), "group name 'all' is taken"),
    (dict(routines={"student": TOY_ROUTINES["student"], "grid_rl": TOY_ROUTINES["grid_rl"]}),
     "comes before its teacher"),
    (dict(default_preset="paper"), "default preset"),
    (dict(learner_presets={"test": 640, "other": 640}), "differ"),
    (dict(title="Toy {colour}"), "unknown setting"),
    (dict(reward_learners={"paper": {"terminal": 640}}), "reward learners of 'paper'"),
    (dict(reward_learners={"test": {"shaped": 640}}), "reward learners of 'test'"),
    (dict(options=(TaskOption("seed", int, 0, "clash"),)), "clash"),
    (dict(metrics=(Metric("right", "success"), Metric("right", "success"))), "unique"),
    (dict(paper=PaperNumbers(by="length", values={(8, "student"): {"wrong": (1.0,)}})),
     "unknown routine or metric"),
    (dict(paper=PaperNumbers(by="colour", values={})), "not a setting"),
])
def test_a_malformed_spec_is_refused_when_declared(change, message):
    with pytest.raises(ValueError, match=message):
        toy_spec(**change)


def test_malformed_routines_and_metrics_are_refused():
    with pytest.raises(ValueError, match="unknown library routine"):
        RoutineSpec("shortest_path_il", "pixels")
    with pytest.raises(ValueError, match="imitates no teacher"):
        RoutineSpec("expert", "grid", teacher="oracle")
    with pytest.raises(ValueError, match="unknown teacher kind"):
        RoutineSpec("gridtopix", "pixels", teacher="human")
    with pytest.raises(ValueError, match="must be among"):
        Metric("spl", "spl", at=("@50%",))
    with pytest.raises(ValueError):
        Metric("spl", "spl", fmt=".1q")


def test_a_reward_structure_with_its_own_learner_gets_it_in_every_run(tmp_path):
    # The toy's learner preset is its budget: 640 steps, 1280 for terminal runs.
    spec, _ = toy_spec(reward_learners={"test": {"terminal": 1280}})
    assert spec.learner("test") == 640 and spec.learner("test", "terminal") == 1280
    assert spec.config("test", "grid_rl").total_steps == 640
    assert spec.config("test", "grid_rl", reward="terminal").total_steps == 1280
    common = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs"),
              "--no-progress"]
    summary = experiment.main(spec, ["--routine", "grid_rl", *common])
    assert summary["routines"]["grid_rl"]["env_steps"] == 1280
    # The run folder is the preset's (no budget in its name): 1280 is this reward's budget.
    assert (tmp_path / "runs/toy/test/len8/terminal/grid_rl/seed0").is_dir()
    check_task(spec, "test")


def test_a_train_config_that_contradicts_its_routine_is_refused():
    def wrong_view(routine, preset, steps, seed):
        return dataclasses.replace(toy_train_config(routine, preset, steps, seed), view="grid")

    spec, _ = toy_spec(train_config=wrong_view)
    assert spec.config("test", "grid_rl").view == "grid"
    with pytest.raises(ValueError, match="train_config\\('student'\\)"):
        spec.config("test", "student")


def test_check_task_names_a_metric_the_evaluation_lacks():
    spec, _ = toy_spec(metrics=(Metric("spl", "spl"),), paper=None)
    with pytest.raises(ValueError, match=r"metrics \['spl'\] are not evaluation metrics"):
        check_task(spec, "test")
    check_task(toy_spec()[0], "test")


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_registered_task_is_well_formed(name):
    spec = TASKS[name]
    assert spec.name == name and os.path.exists(spec.script)
    # Every preset's configs build and agree with the routines' declarations (no env built).
    for preset in spec.learner_presets:
        for routine in spec.routines:
            cfg = spec.config(preset, routine)
            want = spec.net_config(cfg.view, spec.learner_presets[preset])
            if routine == "marginal_expert":  # FurnMove's baseline: SYNC with one component
                want = dataclasses.replace(want, mixture_components=1)
            assert cfg.net == want
    # The test preset's env has every routine's view and every headline metric (abstractly).
    check_task(spec, "test")


def test_pointnav_declares_the_shortest_path_baseline_as_an_oracle_teacher():
    spec = TASKS["pointnav"]
    cfg = spec.config("test", "shortest_path_il")
    assert (cfg.routine, cfg.teacher, cfg.view) == ("gridtopix", "oracle", "pixels")
    assert spec.expand("all") == ("expert", "gridtopix", "gridtopix_then_directpix",
                                  "directpix", "shortest_path_il")
    assert spec.expand("main") == ("expert", "gridtopix", "directpix")


def test_the_pointnav_table_is_the_papers_layout():
    spec = TASKS["pointnav"]
    entry = {"@10%": {"spl": 0.1234, "success": 0.5}, "@100%": {"spl": 0.25, "success": 1.0},
             "env_steps": 2_500_000, "wall_seconds": 90.0}
    summary = {"device": "cpu", "routines": {"gridtopix": entry, "shortest_path_il": entry}}
    table = experiment.summary_table(spec, summary, spec.settings("test", "shaped"))
    assert table == (
        "PointNav, test preset, shaped reward, cpu; ours on our procedural val scenes, the "
        "paper's on Gibson val (x100).\n\n"
        "| routine | SPL @10% / @100% | Success @10% / @100% | env steps | wall time | "
        "paper: SPL | paper: Success |\n"
        "|---|---|---|---|---|---|---|\n"
        "| gridtopix | 12.3 / 25.0 | 50.0 / 100.0 | 2.50M | 1.5 min | 57.6 / 69.0 | "
        "77.5 / 86.4 |\n"
        "| shortest_path_il | 12.3 / 25.0 | 50.0 / 100.0 | 2.50M | 1.5 min | 30.1 / 68.7 | "
        "35.5 / 76.7 |\n")


def test_a_table_whose_rows_come_from_two_devices_names_each_rows_device():
    spec = TASKS["pointnav"]
    entry = {"@10%": {"spl": 0.1, "success": 0.5}, "@100%": {"spl": 0.2, "success": 1.0},
             "env_steps": 1_000_000, "wall_seconds": 60.0}
    summary = {"device": "gpu NVIDIA H200", "routines": {
        "expert": {**entry, "device": "cpu (2 cores, x86_64)"},
        "gridtopix": {**entry, "device": "gpu NVIDIA H200"}}}
    lines = experiment.summary_table(spec, summary, spec.settings("test", "shaped")).splitlines()
    assert lines[0].startswith("PointNav, test preset, shaped reward, device per row;")
    assert lines[2] == ("| routine | SPL @10% / @100% | Success @10% / @100% | env steps | "
                        "wall time | device | paper: SPL | paper: Success |")
    assert lines[4].split(" | ")[5] == "cpu (2 cores, x86_64)"
    assert lines[5].split(" | ")[5] == "gpu NVIDIA H200"
    # One device: the caption names it (the row's, not the summary's last writer's).
    summary["routines"]["gridtopix"]["device"] = "cpu (2 cores, x86_64)"
    lines = experiment.summary_table(spec, summary, spec.settings("test", "shaped")).splitlines()
    assert lines[0].startswith("PointNav, test preset, shaped reward, cpu (2 cores, x86_64);")
    assert "device" not in lines[2]


def test_predator_prey_paths_and_headline_metrics():
    spec = TASKS["predator_prey"]
    assert spec.path(spec.settings("cpu", "shaped", {"n": 6})) == "predator_prey/cpu/n6/shaped"
    assert {m.name: m.key for m in spec.metrics} == {
        "reward": "team_return", "per-predator": "return", "collisions": "collisions"}


def test_predator_prey_cpu_students_are_recurrent_and_the_papers_feed_forward():
    spec = TASKS["predator_prey"]
    for preset in ("cpu", "cpu-1m"):
        for routine in ("gridtopix", "gridtopix_then_directpix", "directpix"):
            cfg = spec.config(preset, routine)
            assert (cfg.net.core, cfg.net.hidden_size) == ("gru", 128), (preset, routine)
            assert (cfg.il.num_epochs, cfg.il.num_minibatches) == (4, 4)
        assert spec.config(preset, "expert").net.core == "none"  # the grid MLP
    assert spec.config("paper", "gridtopix").net.core == "none"


def test_set_overrides_nested_config_fields_with_typed_values():
    from g2p_jax.overrides import override

    cfg = TASKS["furnmove"].config("test", "expert")
    got = override(override(override(cfg, "ppo.lr=3e-4"), "ppo.normalize_advantage=true"),
                   "net.hidden_size=64")
    assert (got.ppo.lr, got.ppo.normalize_advantage, got.net.hidden_size) == (3e-4, True, 64)
    assert got.ppo.num_epochs == cfg.ppo.num_epochs and got.view == cfg.view
    # A tuple field takes comma-separated elements of its elements' type, of any length.
    fracs = override(cfg, "eval_fracs=0.25, 1")
    assert fracs.eval_fracs == (0.25, 1.0) and type(fracs.eval_fracs[1]) is float
    assert override(cfg, "net.conv_widths=4,8,8,16").net.conv_widths == (4, 8, 8, 16)
    for bad, message in (("ppo.lrr=1", "PPOConfig has no field 'lrr'"),
                         ("ppo.lr=abc", "'abc' is not a float"),
                         ("num_envs=1.5", "'1.5' is not a int"),
                         ("ppo", "expected FIELD=VALUE"),
                         ("eval_fracs=0.1,x", "'x' is not a float"),
                         ("net.conv_widths=8,1.5", "'1.5' is not a int"),
                         ("ppo.normalize_advantage=yes", "is not a bool")):
        with pytest.raises(ValueError, match=message):
            override(cfg, bad)
