"""The reproduction (g2p_jax.reproduce): the plan of a scale, seeds trained together and
recorded like single runs, resuming without retraining, configs that differ refused before
any compute, and TABLES.md's means and 95% intervals checked against an independent oracle
(scipy's t-distribution)."""

import json
import os
import shutil

import pytest
import scipy.stats
from toy_task import toy_spec

from g2p_jax import experiment
from g2p_jax.errors import EXIT_TIME_LIMIT, RunError
from g2p_jax.parallel import make_mesh
from g2p_jax.reproduce import (
    SeedStatus,
    finding_line,
    group_mesh,
    make_plan,
    plan_lines,
    reproduce,
    seed_groups,
    seed_status,
    seeds_table,
)
from g2p_jax.stats import difference_ci, mean_ci, t95
from g2p_tasks import TASKS

SCALE = {"test": ({"preset": "test", "length": 8}, {"preset": "test", "length": 4})}


def _spec(scales=SCALE, **changes):
    spec, _ = toy_spec(scales=scales, groups={"main": ("grid_rl",),
                                              "paper": ("grid_rl", "student")}, **changes)
    return spec


def test_t_quantiles_and_intervals_match_scipy():
    assert [round(t95(dof), 3) for dof in (1, 2, 4, 30)] == [12.706, 4.303, 2.776, 2.042]
    values = [0.2, 0.5, 0.3]
    mean, half = mean_ci(values)
    low, high = scipy.stats.t.interval(0.95, 2, loc=sum(values) / 3,
                                       scale=scipy.stats.sem(values))
    assert mean == pytest.approx(sum(values) / 3) and half == pytest.approx((high - low) / 2,
                                                                            rel=1e-3)
    assert mean_ci([0.7]) == (0.7, None)
    a, b = [0.8, 0.9, 0.85], [0.1, 0.3, 0.2]
    diff, half = difference_ci(a, b)
    ci = scipy.stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert diff == pytest.approx((ci.low + ci.high) / 2)
    assert half == pytest.approx((ci.high - ci.low) / 2, rel=1e-6)


def test_the_plan_covers_every_variant_reward_and_table_routine():
    cells = make_plan({"toy": _spec()}, "test", (0, 1, 2))
    assert [(c.path, c.routine, c.seeds) for c in cells] == [
        ("toy/test/len8/terminal", "grid_rl", (0, 1, 2)),
        ("toy/test/len8/terminal", "student", (0, 1, 2)),
        ("toy/test/len4/terminal", "grid_rl", (0, 1, 2)),
        ("toy/test/len4/terminal", "student", (0, 1, 2))]
    with pytest.raises(ValueError, match="task 'toy' has no 'paper' scale"):
        make_plan({"toy": _spec()}, "paper", (0,), only=["toy"])
    # Every registered task declares the cpu and paper scales, over the paper's routines.
    for spec in TASKS.values():
        assert set(spec.scales) == {"cpu", "paper"}
        assert spec.table_routines[0] == spec.teacher_routine
        assert {"gridtopix", "directpix"} <= set(spec.table_routines)
    assert [v["n"] for v in TASKS["predator_prey"].variants("cpu")] == [3, 6]


def test_a_reward_with_its_own_learner_gives_its_cells_that_learner():
    # The toy's learner preset is its budget (640 steps); terminal runs take 1280.
    spec = _spec(reward_learners={"test": {"terminal": 1280}})
    cells = make_plan({"toy": spec}, "test", (0,), routines=["grid_rl"])
    assert [c.config(0).total_steps for c in cells] == [1280, 1280]
    assert [c.config(0).total_steps for c in make_plan({"toy": _spec()}, "test", (0,),
                                                       routines=["grid_rl"])] == [640, 640]


def test_the_plan_says_when_the_time_left_is_unknown():
    from types import SimpleNamespace

    cells = [SimpleNamespace(path=f"toy/{r}", routine="student") for r in ("a", "b")]
    done, todo = SeedStatus(10, 10, True, 600.0), SeedStatus(4, 10, False, 240.0)
    statuses = [{0: done, 1: todo}, {0: SeedStatus(0, 10, False, 0.0)}]
    lines = plan_lines(cells, statuses, [360.0, None])
    assert lines == ["  toy/a/student: seed 0 10/10, seed 1 4/10 (about 6 min left)",
                     "  toy/b/student: seed 0 0/10 (about ? left)",
                     "3 runs, 1 finished; about 6 min left, and 1 cells with no earlier run to "
                     "estimate from (seeds one after another, from earlier runs' times)"]
    # No cell with an estimate: the total does not read as no time at all.
    assert plan_lines(cells[1:], statuses[1:], [None])[-1] == (
        "1 runs, 0 finished; time left unknown (1 cells with no earlier run to estimate from) "
        "(seeds one after another, from earlier runs' times)")


def test_seeds_group_when_they_can_resume_together():
    def st(chunk):
        return SeedStatus(chunk, 10, False, 0.0)

    assert seed_groups({0: st(0), 1: st(0), 2: st(0)}) == [[0, 1, 2]]
    assert seed_groups({0: st(4), 1: st(5), 2: st(4)}) == [[0, 2, 1]]
    assert seed_groups({0: st(0), 1: st(1), 2: st(7)}) == [[0], [1], [2]]
    assert seed_groups({0: SeedStatus(10, 10, True, 1.0), 1: st(3)}) == [[1]]
    assert seed_groups({0: st(0), 1: st(0), 2: st(3)}, together=False) == [[0], [1], [2]]


def test_reproduce_trains_seeds_together_resumes_and_tabulates(tmp_path, capsys):
    spec = _spec({"test": SCALE["test"][:1]}, references={"oracle": "always right"})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    kw = dict(only=None, progress=False, command="reproduce test")
    # Out of time before the first run: nothing trained, the status that asks to run again.
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, time_limit=1e-6,
                     **kw) == EXIT_TIME_LIMIT
    assert not os.path.exists(os.path.join(runs, "toy/test/len8/terminal/grid_rl/seed0"))
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, together=True, **kw) == 0
    out = os.path.join(results, "toy/test/len8/terminal")
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert sorted(summary["routines"]) == ["grid_rl", "grid_rl.seed1", "student", "student.seed1"]
    assert summary["routines"]["student.seed1"]["teacher"] == os.path.join(
        runs, "toy/test/len8/terminal/grid_rl/seed1")  # each seed learns from its own expert
    with open(os.path.join(out, "student.seed1.metrics.jsonl")) as f:
        records = [json.loads(line) for line in f]
    assert all(r["seeds_together"] == 2 for r in records if r["kind"] == "train")
    # The table: mean ± t-interval over the two seeds, recomputed here from the summary.
    right = [summary["routines"][n]["@100%"]["right"] for n in ("student", "student.seed1")]
    mean, half = mean_ci([100 * v for v in right])
    tables = open(os.path.join(results, "TABLES.md")).read()
    assert "## Scale `test`" in tables and "### Toy test, length 8" in tables
    row = next(line for line in tables.splitlines() if line.startswith("| student | 0, 1 |"))
    assert f"/ {mean:.1f} ± {half:.1f} |" in row
    # The reference row: the toy's oracle acts right in every episode.
    assert "| always right (reference) | - | - / 100.0 | 1.000 |" in tables
    assert os.path.getsize(os.path.join(out, "seeds_curves.png")) > 10_000
    # Again: everything is finished, nothing is trained.
    capsys.readouterr()
    mtime = os.path.getmtime(os.path.join(out, "student.metrics.jsonl"))
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, **kw) == 0
    assert "4 runs, 4 finished" in capsys.readouterr().err
    assert os.path.getmtime(os.path.join(out, "student.metrics.jsonl")) == mtime
    # A clone of the results without the runs: finished from what the results hold...
    shutil.rmtree(runs)
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, **kw) == 0
    assert "4 runs, 4 finished" in capsys.readouterr().err
    assert os.path.getmtime(os.path.join(out, "student.metrics.jsonl")) == mtime
    assert not os.path.exists(runs)
    # ...but a teacher without its exported policy trains again (its students need one), to
    # the same numbers, and its students, already recorded, do not.
    shutil.rmtree(os.path.join(out, "grid_rl.seed1.policy"))
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, **kw) == 0
    assert "4 runs, 3 finished" in capsys.readouterr().err
    assert os.path.isdir(os.path.join(out, "grid_rl.seed1.policy"))
    assert sorted(os.listdir(os.path.join(runs, "toy/test/len8/terminal"))) == ["grid_rl"]
    again = json.load(open(os.path.join(out, "summary.json")))["routines"]
    assert again["grid_rl.seed1"]["evals"] == summary["routines"]["grid_rl.seed1"]["evals"]
    assert os.path.getmtime(os.path.join(out, "student.metrics.jsonl")) == mtime


def test_a_run_of_another_config_is_refused_before_any_compute(tmp_path):
    spec = _spec({"test": SCALE["test"][:1]})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    experiment.main(spec, ["--routine", "grid_rl", "--seed", "1", "--results", results,
                           "--runs", runs, "--no-progress", "--set", "ppo.lr=0.01"])
    with pytest.raises(RunError, match=r"grid_rl/seed1 holds a run of another config than the "
                       r"plan's \(ppo.lr: 0.01 -> 0.00025"):
        reproduce({"toy": spec}, "test", (0, 1), results, runs, progress=False)
    assert not os.path.exists(os.path.join(runs, "toy/test/len8/terminal/grid_rl/seed0"))


def test_a_recorded_run_with_more_evaluation_points_is_the_plans_and_trained_alike(tmp_path):
    spec = _spec({"test": SCALE["test"][:1]})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    base = ["--routine", "grid_rl", "--results", results, "--runs", runs, "--no-progress"]
    # Seed 0: the plan's points (0.1 and 1.0) and two more; seed 1: without the plan's 0.1.
    experiment.main(spec, base + ["--seed", "0", "--set", "eval_fracs=0.1,0.5,0.8,1.0"])
    experiment.main(spec, base + ["--seed", "1", "--set", "eval_fracs=0.5,1.0"])
    shutil.rmtree(runs)  # a clone: what the results hold
    cell = make_plan({"toy": spec}, "test", (0, 1), routines=["grid_rl"])[0]
    assert seed_status(cell, 0, results, runs).finished
    assert not seed_status(cell, 1, results, runs).finished
    # The plan's own run of seed 0 trains to the same records and scores the same at the
    # points both evaluated: the extra evaluations changed nothing in the training.
    plain = str(tmp_path / "plain")
    experiment.main(spec, ["--routine", "grid_rl", "--seed", "0", "--results", plain,
                           "--runs", str(tmp_path / "plain-runs"), "--no-progress"])

    def records(root):
        path = os.path.join(root, "toy/test/len8/terminal/grid_rl.metrics.jsonl")
        with open(path) as f:
            rows = [json.loads(line) for line in f]
        timing = ("seconds", "steps_per_second")
        return ([{k: v for k, v in r.items() if k not in timing} for r in rows
                 if r["kind"] == "train"],
                {r["frac"]: {k: v for k, v in r.items() if k not in timing} for r in rows
                 if r["kind"] == "eval"})

    (train_extra, evals_extra), (train_plain, evals_plain) = records(results), records(plain)
    assert train_extra == train_plain
    assert sorted(evals_extra) == [0.1, 0.5, 0.8, 1.0] and sorted(evals_plain) == [0.1, 1.0]
    assert all(evals_extra[f] == evals_plain[f] for f in (0.1, 1.0))


def test_routines_select_cells_and_a_missing_teacher_is_refused_first(tmp_path):
    spec = _spec({"test": SCALE["test"][:1]})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    cells = make_plan({"toy": spec}, "test", (0, 1), routines=["student"])
    assert [(c.path, c.routine) for c in cells] == [("toy/test/len8/terminal", "student")]
    kw = dict(progress=False, command="reproduce test")
    # The students alone, before their teachers ran: refused, nothing trained.
    with pytest.raises(SystemExit, match=r"grid_rl/seed0: not a loadable policy"):
        reproduce({"toy": spec}, "test", (0, 1), results, runs, routines=["student"], **kw)
    assert not os.path.exists(runs)
    # The teachers first, then the students from them.
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, routines=["grid_rl"],
                     **kw) == 0
    summary = json.load(open(os.path.join(results, "toy/test/len8/terminal/summary.json")))
    assert sorted(summary["routines"]) == ["grid_rl", "grid_rl.seed1"]
    # The teachers' checkpoints gone (a fresh clone): the students learn from the policies the
    # teachers exported beside their metrics.
    shutil.rmtree(os.path.join(runs, "toy/test/len8/terminal/grid_rl"))
    assert reproduce({"toy": spec}, "test", (0, 1), results, runs, routines=["student"],
                     **kw) == 0
    summary = json.load(open(os.path.join(results, "toy/test/len8/terminal/summary.json")))
    assert sorted(summary["routines"]) == ["grid_rl", "grid_rl.seed1", "student",
                                           "student.seed1"]
    out = os.path.join(results, "toy/test/len8/terminal")
    assert summary["routines"]["student"]["teacher"] == os.path.join(out, "grid_rl.policy")
    assert summary["routines"]["student.seed1"]["teacher"] == os.path.join(
        out, "grid_rl.seed1.policy")
    assert not os.path.exists(os.path.join(out, "student.policy"))  # students export nothing


def test_more_devices_than_there_are_are_refused_before_any_compute(tmp_path):
    spec = _spec({"test": SCALE["test"][:1]})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    with pytest.raises(RunError, match=r"--devices 2: asked for 2 devices; 1 are available"):
        reproduce({"toy": spec}, "test", (0, 1), results, runs, progress=False, devices=2)
    assert not os.path.exists(results) and not os.path.exists(runs)
    # Seeds a resume left uneven split over the largest number of devices that divides them.
    assert group_mesh([0, 1], None) is None and group_mesh([3], make_mesh(1)) is None
    assert group_mesh([0, 1, 2], make_mesh(1)) is None


def test_the_finding_line_reads_the_interval():
    spec = TASKS["pointnav"]

    def summary(ours, theirs):
        entries = {}
        for routine, values in (("gridtopix", ours), ("directpix", theirs)):
            for k, v in enumerate(values):
                name = routine if k == 0 else f"{routine}.seed{k}"
                entries[name] = {"@100%": {"spl": v, "success": v}, "seed": k}
        return {"routines": entries}

    assert finding_line(spec, summary([0.6, 0.62, 0.58], [0.05, 0.1, 0.02])).endswith(
        "gridtopix is ahead, as in the paper.")
    assert finding_line(spec, summary([0.1, 0.12, 0.08], [0.5, 0.55, 0.6])).endswith(
        "gridtopix is behind, unlike the paper.")
    assert finding_line(spec, summary([0.6, 0.1, 0.3], [0.4, 0.2, 0.5])).endswith(
        "the interval spans 0: not resolved with these seeds.")
    assert finding_line(spec, summary([0.6], [])) is None
    # An entry an earlier version recorded under other metrics is left out.
    old = summary([0.6, 0.62, 0.58], [0.05, 0.1, 0.02])
    old["routines"]["gridtopix.seed3"] = {"@100%": {"reward": 0.9}, "seed": 3}
    assert "3 and 3 seeds" in finding_line(spec, old)


def test_a_seeds_table_whose_rows_come_from_two_devices_names_each_rows_devices():
    spec = TASKS["pointnav"]
    settings = spec.settings("test", "shaped")

    def entry(spl, device, seed):
        return {"@10%": {"spl": spl, "success": 0.5}, "@100%": {"spl": spl, "success": 1.0},
                "env_steps": 1_000_000, "wall_seconds": 60.0, "device": device, "seed": seed}

    cpu, gpu = "cpu (2 cores, x86_64)", "gpu NVIDIA H200"
    summary = {"device": gpu, "routines": {
        "expert": entry(0.5, cpu, 0), "expert.seed1": entry(0.7, cpu, 1),
        "gridtopix": entry(0.2, gpu, 0), "gridtopix.seed1": entry(0.4, cpu, 1)}}
    lines = seeds_table(spec, summary, settings).splitlines()
    assert lines[0].startswith("PointNav, test preset, shaped reward, device per row;")
    assert lines[3] == ("| routine | seeds | SPL @10% / @100% | Success @10% / @100% | "
                        "env steps | wall time per seed | device | paper: SPL | "
                        "paper: Success |")
    expert = next(line for line in lines if line.startswith("| expert |"))
    student = next(line for line in lines if line.startswith("| gridtopix |"))
    assert expert.split(" | ")[6] == cpu
    assert student.split(" | ")[6] == f"{cpu}, {gpu}"
    mean, half = mean_ci([20.0, 40.0])
    assert student.split(" | ")[2] == f"{mean:.1f} ± {half:.1f} / {mean:.1f} ± {half:.1f}"
    # Every row on one device: the caption names it and there is no device column.
    summary["routines"]["gridtopix"]["device"] = cpu
    lines = seeds_table(spec, summary, settings).splitlines()
    assert lines[0].startswith(f"PointNav, test preset, shaped reward, {cpu};")
    assert "device" not in lines[3]


def test_a_seeds_table_whose_runs_came_from_two_processors_names_each_rows():
    spec = TASKS["pointnav"]
    settings = spec.settings("test", "terminal")

    def entry(seed, processor=None):
        return {"@10%": {"spl": 0.1, "success": 0.5}, "@100%": {"spl": 0.5, "success": 1.0},
                "env_steps": 1_000_000, "wall_seconds": 60.0, "device": "cpu", "seed": seed,
                **({"processor": processor} if processor else {})}

    summary = {"routines": {"expert": entry(0, "AMD EPYC, avx512f"),
                            "expert.seed1": entry(1, "AMD EPYC, avx2"),
                            "directpix": entry(0)}}
    lines = seeds_table(spec, summary, settings).splitlines()
    assert lines[lines.index("| directpix | 0 | 10.0 / 50.0 | 50.0 / 100.0 | 1.00M | 1.0 min "
                             "| 0.0 / 0.1 | 0.0 / 0.2 |") + 2] == (
        "Host processors (a CPU run's rounding, and so its trajectory, depends on the "
        "instruction set): expert: AMD EPYC, avx2 and AMD EPYC, avx512f; directpix: not recorded.")
    # One processor throughout: no such line.
    for e in summary["routines"].values():
        e["processor"] = "AMD EPYC, avx2"
    assert not any(line.startswith("Host processors") for line in
                   seeds_table(spec, summary, settings).splitlines())
    # A GPU run's host processor is not a CPU run's rounding: not counted, and not named.
    summary["routines"]["directpix.seed1"] = {**entry(1, "Intel Xeon, avx512f"),
                                              "device": "gpu NVIDIA H200"}
    assert not any(line.startswith("Host processors") for line in
                   seeds_table(spec, summary, settings).splitlines())
    summary["routines"]["directpix"]["processor"] = "Intel Xeon, avx512f"
    lines = seeds_table(spec, summary, settings).splitlines()
    assert [line for line in lines if line.startswith("Host processors")] == [
        "Host processors (a CPU run's rounding, and so its trajectory, depends on the "
        "instruction set): expert: AMD EPYC, avx2; directpix: Intel Xeon, avx512f."]
