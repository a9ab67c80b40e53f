"""Smoke run of experiments/predator_prey.py on the tiny ``test`` preset: all four routines
train, are evaluated on the fixed episodes, and land in summary.json with a table and a plot."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import predator_prey  # noqa: E402


def test_every_routine_runs_and_is_summarised(tmp_path):
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    summary = predator_prey.main(["--preset", "test", "--results", results, "--runs", runs,
                                  "--no-progress"])
    out = os.path.join(results, "predator_prey", "test", "n3", "shaped")
    with open(os.path.join(out, "summary.json")) as f:
        on_disk = json.load(f)
    assert on_disk["routines"].keys() == summary["routines"].keys() == set(predator_prey.ROUTINES)
    for routine, entry in on_disk["routines"].items():
        for label in ("@10%", "@100%"):
            assert set(entry[label]) == {"reward", "collisions"}, routine
            ev = entry["evals"][label]
            # The reported reward is the shaped episode sum: 10 x collisions + the shaping term.
            assert entry[label]["reward"] == ev["reward_shaped"]
            assert entry[label]["collisions"] >= 0.0
            assert ev["reward_shaped"] <= 10 * ev["collisions"]  # the shaping term is <= 0
    assert on_disk["routines"]["gridtopix"]["teacher"].endswith("expert")
    assert "| gridtopix |" in open(os.path.join(out, "table.md")).read()
    assert os.path.getsize(os.path.join(out, "learning_curves.png")) > 10_000


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        predator_prey.main(["--n", "2"])
    with pytest.raises(SystemExit):
        predator_prey.main(["--routine", "gridtopix", "--teacher", str(tmp_path / "missing")])
