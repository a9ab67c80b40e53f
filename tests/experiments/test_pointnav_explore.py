"""experiments/pointnav_explore.py: a random policy's episodes on the tiny ``test`` world."""

import json
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import pointnav_explore  # noqa: E402

from g2p_envs.pointnav.config import PRESETS  # noqa: E402
from g2p_envs.pointnav.env import PointNav  # noqa: E402


@pytest.fixture(scope="module")
def env():
    return PointNav(PRESETS["test"])


def test_deterministic_policies_give_exact_episode_lengths(env):
    train_d0 = np.asarray(env.default_params.train.d0)
    # Always STOP: one step, and no episode starts within 0.2 m of its goal (d0 >= 1 m).
    r = pointnav_explore.random_policy_episodes(env, (50.0, -50.0, -50.0, -50.0), 64)
    assert (r["steps"] == 1).all() and (r["success"] == 0).all()
    # d0 is the state's (read from the goal's distance field): the generator's up to rounding.
    nearest = np.abs(r["d0"][:, None] - train_d0[None, :]).min(axis=1)
    assert nearest.max() < 1e-4 and r["d0"].min() > 0.999
    # Never STOP: every episode runs to the step limit and none succeeds.
    r = pointnav_explore.random_policy_episodes(env, (-50.0, 0.0, 0.0, 0.0), 64)
    assert (r["steps"] == env.max_steps).all() and (r["success"] == 0).all()


@pytest.mark.parametrize("logits", [(0.0, 0.0, 0.0, 0.0), (-3.0, 0.0, 0.0, 0.0)])
def test_episode_lengths_follow_the_stop_probability(env, logits):
    # Episodes end at the first STOP (or at T), so their length is a geometric variable
    # truncated at T: mean (1 - (1 - p)^T) / p for p = p(STOP).
    p = math.exp(logits[0]) / sum(math.exp(x) for x in logits)
    expected = (1.0 - (1.0 - p) ** env.max_steps) / p
    n = 1024
    r = pointnav_explore.random_policy_episodes(env, logits, n, seed=3)
    std_of_mean = math.sqrt(1.0 - p) / p / math.sqrt(n)
    assert abs(r["steps"].mean() - expected) < 5 * std_of_mean
    # Success needs a STOP, so successful episodes are never the truncated ones.
    assert (r["steps"][r["success"] > 0] < env.max_steps).all()


def test_main_writes_json_and_table(tmp_path):
    out = str(tmp_path)
    pointnav_explore.main(["--preset", "test", "--episodes", "128", "--tag", "t", "--out", out,
                           "--world", "max_obstacles_per_room=0"])
    with open(os.path.join(out, "t.json")) as f:
        res = json.load(f)
    assert res["world"] == ["max_obstacles_per_room=0"] and set(res["policies"]) == {
        "uniform", "stop-3"}
    for pol in res["policies"].values():
        assert 0 <= pol["successes"] <= pol["episodes"] == 128
        assert 1.0 <= pol["mean_episode_steps"] <= 500.0
    with open(os.path.join(out, "table.md")) as f:
        lines = f.read().splitlines()
    assert len(lines) == 4 and lines[2].startswith("| t | 4 m, 1-2 rooms")


def test_bad_world_overrides_are_refused():
    with pytest.raises(SystemExit):
        pointnav_explore.main(["--preset", "test", "--world", "no_such_field=1"])
    with pytest.raises(SystemExit):
        pointnav_explore.main(["--preset", "test", "--world", "map_size_m"])
    with pytest.raises(SystemExit):
        pointnav_explore.main(["--preset", "test", "--episodes", "0"])


def test_line_of_sight_of_scripted_segments():
    # A 5x5 grid of 1 m cells with one blocked cell at (2, 2).
    nav = np.ones((5, 5), bool)
    nav[2, 2] = False
    start = np.array([[0.5, 2.5], [0.5, 0.5], [0.5, 0.5], [2.5, 0.5], [1.9, 1.5]])
    goal = np.array([[4.5, 2.5], [4.5, 0.5], [4.5, 4.5], [2.5, 1.9], [2.5, 3.5]])
    # Through the block; along the bottom row; the diagonal through (2, 2); up to the block's
    # edge; a segment that enters (2, 2) at its lower left corner region.
    sees = pointnav_explore.line_of_sight(nav[None], np.zeros(len(start), int), start, goal,
                                          1.0)
    assert sees.tolist() == [False, True, False, True, False]


def test_episode_shapes_agree_with_the_episode_table(env):
    shapes = pointnav_explore.episode_shapes(env, "train")
    table = env.default_params.train
    d0 = np.asarray(table.d0)
    assert shapes["episodes"] == len(d0)
    assert shapes["d0_under_2m"] == pytest.approx(np.mean(d0 < 2.0))
    assert shapes["d0_median"] == pytest.approx(np.median(d0))
    # Every start that sees its goal has a geodesic equal to the straight line (to the
    # lookup's error), so its ratio is under 1.1: that share bounds the line-of-sight share.
    assert 0.0 <= shapes["sees_goal"] <= shapes["ratio_under_1.1"] <= 1.0
