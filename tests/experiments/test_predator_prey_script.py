"""Smoke run of experiments/predator_prey.py on the tiny ``test`` preset: the expert and
GridToPix->DirectPix (all four routines, in the slow set) train, are evaluated on the fixed
episodes, and land in summary.json with a table and a plot."""

import dataclasses
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import predator_prey  # noqa: E402


def _run_and_check(tmp_path, routines):
    """Runs each of ``routines`` into the same results and runs folders and checks that
    summary.json, the table and the plot hold all of them."""
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    for routine in routines:
        summary = predator_prey.main(["--preset", "test", "--routine", routine,
                                      "--results", results, "--runs", runs, "--no-progress"])
    out = os.path.join(results, "predator_prey", "test", "n3", "shaped")
    with open(os.path.join(out, "summary.json")) as f:
        on_disk = json.load(f)
    want = {r for routine in routines for r in predator_prey.SPEC.expand(routine)}
    assert on_disk["routines"].keys() == summary["routines"].keys() == want
    assert on_disk["devices"] == 1
    for routine, entry in on_disk["routines"].items():
        for label in ("@10%", "@100%"):
            assert set(entry[label]) == {"reward", "per-predator", "collisions"}, routine
            ev = entry["evals"][label]
            # "reward" is the team's: the sum over the 3 predators of their shared reward.
            assert entry[label]["reward"] == ev["team_return"]
            assert entry[label]["per-predator"] == ev["return"]
            assert ev["team_return"] == pytest.approx(3 * ev["return"], rel=1e-5, abs=1e-5)
            assert entry[label]["collisions"] >= 0.0
            # One predator's shaped reward: 10 x collisions + the shaping term, which is <= 0.
            assert ev["return"] <= 10 * ev["collisions"] + 1e-5
        assert f"| {routine} |" in open(os.path.join(out, "table.md")).read()
    taught = want & {"gridtopix", "gridtopix_then_directpix"}
    teacher = os.path.join("expert", "seed0")
    assert taught and all(on_disk["routines"][r]["teacher"].endswith(teacher) for r in taught)
    assert os.path.getsize(os.path.join(out, "learning_curves.png")) > 10_000


@pytest.mark.slow  # the scripts' expert runs in tests/reliability; every routine: the toy spec
def test_expert_then_its_student_run_and_are_summarised(tmp_path):
    # GridToPix->DirectPix takes both pixel code paths (imitation of the expert, then PPO);
    # all four routines are the slow test below.
    _run_and_check(tmp_path, ["expert", "gridtopix_then_directpix"])


@pytest.mark.slow
def test_every_routine_runs_and_is_summarised(tmp_path):
    _run_and_check(tmp_path, ["main"])


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        predator_prey.main(["--n", "2"])
    assert "--n must be at least 3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        predator_prey.main(["--routine", "gridtopix", "--teacher", str(tmp_path / "missing")])
    assert "does not exist" in capsys.readouterr().err
    # Without --teacher and without this preset's expert run, before any env is built.
    with pytest.raises(SystemExit, match="gridtopix needs a teacher: run --routine expert"):
        predator_prey.main(["--routine", "gridtopix", "--runs", str(tmp_path / "runs"),
                            "--results", str(tmp_path / "results")])
    assert not (tmp_path / "results").exists()


def test_cpu_pixel_models_normalise_their_features_and_the_paper_models_do_not():
    from g2p_tasks import TASKS

    spec = TASKS["predator_prey"]
    for preset, normed in (("cpu", True), ("cpu-1m", True), ("paper", False)):
        cfg = spec.config(preset, "gridtopix")
        assert cfg.net.feature_norm is normed, preset
        assert cfg.net.core == ("gru" if normed else "none")
        # The grid expert, the students' teacher, is the same model either way.
        assert spec.config(preset, "expert").net.feature_norm is False


def test_cpu_gridtopix_imitates_under_teacher_forcing_and_the_rest_under_dagger():
    from g2p_tasks import TASKS

    spec = TASKS["predator_prey"]
    for preset, schedule in (("cpu", "teacher"), ("cpu-1m", "teacher"), ("paper", "dagger")):
        assert spec.config(preset, "gridtopix").il.schedule == schedule, preset
        # The warm start of GridToPix->DirectPix hands PPO a student that has driven.
        assert spec.config(preset, "gridtopix_then_directpix").il.schedule == "dagger", preset
    # Only the schedule differs from the preset's DAgger config.
    cfg = spec.config("cpu-1m", "gridtopix")
    dagger = spec.config("cpu-1m", "gridtopix_then_directpix").il
    assert cfg.il == dataclasses.replace(dagger, schedule="teacher")


def test_the_paper_expert_learns_as_the_cpu_expert_and_its_pixel_routines_step_512_envs():
    from g2p_tasks import TASKS

    spec = TASKS["predator_prey"]
    paper, cpu = spec.config("paper", "expert"), spec.config("cpu-1m", "expert")
    assert (paper.num_envs, paper.ppo.num_minibatches) == (64, 2)
    # The grid view does not see the image size, so only the evaluation points differ.
    assert dataclasses.replace(paper, eval_fracs=cpu.eval_fracs) == cpu
    for routine in ("gridtopix", "gridtopix_then_directpix", "directpix"):
        cfg = spec.config("paper", routine)
        assert (cfg.num_envs, cfg.ppo.num_minibatches) == (512, 4), routine
