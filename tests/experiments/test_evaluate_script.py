"""experiments/evaluate.py on a committed policy export: the n = 3 shaped ``cpu-1m``
predator-prey expert, scored with its run's evaluation key, gives the team reward its run
recorded at 100% (slow: MJX compiles for about a minute on 2 cores)."""

import json
import os
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
sys.path.insert(0, os.path.join(ROOT, "experiments"))
import evaluate  # noqa: E402


@pytest.mark.slow
def test_a_committed_export_scores_the_team_reward_its_run_recorded():
    folder = os.path.join(ROOT, "results/predator_prey/cpu-1m/n3/shaped")
    with open(os.path.join(folder, "summary.json")) as f:
        recorded = json.load(f)["routines"]["expert"]["evals"]["@100%"]
    (row,) = evaluate.main([os.path.join(folder, "expert.policy"), "--actions", "sampled"])
    assert row["settings"] == {"preset": "cpu-1m", "reward": "shaped", "n": 3}
    assert row["episodes"] == 256 and row["step"] == 20
    got = row["scores"]["sampled"]
    assert got["team_return"] == pytest.approx(recorded["team_return"], rel=1e-6)
    assert got["collisions"] == pytest.approx(recorded["collisions"], rel=1e-6)
