"""Smoke run of experiments/football.py on the tiny ``test`` preset: the expert and
GridToPix->DirectPix (all four routines, in the slow set) train, are evaluated on the fixed
episodes, and land in summary.json with a table and a plot."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import football  # noqa: E402


def _run_and_check(tmp_path, routines):
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    for routine in routines:
        summary = football.main(["--preset", "test", "--routine", routine, "--results", results,
                                 "--runs", runs, "--no-progress"])
    out = os.path.join(results, "football", "test", "terminal")
    with open(os.path.join(out, "summary.json")) as f:
        on_disk = json.load(f)
    want = {r for routine in routines for r in football.SPEC.expand(routine)}
    assert on_disk["routines"].keys() == summary["routines"].keys() == want
    for routine, entry in on_disk["routines"].items():
        for label in ("@10%", "@100%"):
            ev = entry["evals"][label]
            assert entry[label]["score"] == ev["score"]
            # Every episode ends one way: a goal, out of play, lost possession or the time.
            ends = ev["end_goal"] + ev["end_out"] + ev["end_lost"] + ev["end_time"]
            assert ends == pytest.approx(1.0)
        assert f"| {routine} |" in open(os.path.join(out, "table.md")).read()
    taught = want & {"gridtopix", "gridtopix_then_directpix"}
    teacher = os.path.join("expert", "seed0")
    assert taught and all(on_disk["routines"][r]["teacher"].endswith(teacher) for r in taught)
    assert os.path.getsize(os.path.join(out, "learning_curves.png")) > 10_000


@pytest.mark.slow  # as predator-prey's: the routines are the toy spec's tests in CI
def test_expert_then_its_student_run_and_are_summarised(tmp_path):
    _run_and_check(tmp_path, ["expert", "gridtopix_then_directpix"])


@pytest.mark.slow
def test_every_routine_runs_and_is_summarised(tmp_path):
    _run_and_check(tmp_path, ["main"])
