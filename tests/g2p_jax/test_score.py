"""g2p_jax.score (``experiments/evaluate.py``): a saved policy scored outside training gives
its run's recorded evaluation with the run's key, mode actions are each distribution's mode,
world changes are named, and bad input fails before any env is built."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from toy_env import Toy
from toy_task import toy_spec

from g2p_envs.core import wrap_for_training
from g2p_jax import experiment, score
from g2p_jax.checkpoint import load_policy


def _train_teacher(spec, tmp_path):
    common = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs"),
              "--no-progress"]
    summary = experiment.main(spec, ["--routine", "grid_rl", *common])
    out = tmp_path / "results/toy/test/len8/terminal"
    return summary["routines"]["grid_rl"], out / "grid_rl.policy", \
        tmp_path / "runs/toy/test/len8/terminal/grid_rl/seed0"


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    """The toy spec (and its list of envs built) with its teacher trained once:
    ``(spec, built, summary entry, export path, run path)``."""
    spec, built = toy_spec()
    return (spec, built, *_train_teacher(spec, tmp_path_factory.mktemp("toy")))


def test_an_export_or_its_run_scores_the_runs_recorded_evaluation(teacher, tmp_path, capsys):
    spec, built, entry, export, run = teacher
    built.clear()
    out_file = tmp_path / "scores.json"
    got = score.main({"toy": spec}, [str(export), str(run), "--out", str(out_file)])
    assert len(built) == 1  # one env for both policies
    recorded = entry["@100%"]["right"]
    for row in got:
        assert row["task"] == "toy" and row["step"] == 10 and row["split"] == "val"
        assert row["episodes"] == 64 and row["world_differences"] == []
        # The run's own key: the sampled score is the one its last evaluation recorded.
        assert row["scores"]["sampled"]["success"] == recorded
    mode = got[0]["scores"]["mode"]["success"]
    assert json.loads(out_file.read_text())[0]["scores"] == got[0]["scores"]
    printed = capsys.readouterr().out
    assert f"{export}: Toy test, length 8, step 10, val split (64 episodes)" in printed
    assert f"| sampled | {100 * recorded:.1f} | {recorded:.3f} |" in printed
    assert f"| mode | {100 * mode:.1f} | {mode:.3f} |" in printed
    # Another key, one way of acting.
    other = score.main({"toy": spec}, [str(export), "--key", "3", "--actions", "mode"])
    assert list(other[0]["scores"]) == ["mode"] and other[0]["key"] == 3


def test_mode_actions_are_each_distributions_mode(teacher):
    """Policies that always pick action a (a zero actor kernel, a bias of 50 on a): on the
    same episodes each step's cue c has exactly one right action, (c + 1) % 4, so the four
    policies' successes add up to 1; and sampling from such a distribution picks its mode."""
    spec, _, _, export, _ = teacher
    policy = load_policy(str(export))
    settings = score.policy_settings(spec, policy.config)
    assert settings == {"preset": "test", "reward": "terminal", "length": 8}
    env = wrap_for_training(spec.build_env(settings), spec.reward_structures["terminal"])
    key = score.run_eval_key(policy)
    successes = []
    for a in range(4):
        params = jax.tree.map(np.copy, policy.params)
        actor = params["params"]["actor"]
        actor["kernel"] = np.zeros_like(actor["kernel"])
        actor["bias"] = 50.0 * np.eye(4, dtype=np.float32)[a]
        got = score.score_policy(dataclasses.replace(policy, params=params), env,
                                 env.default_params, "val", key)
        assert got["sampled"] == got["mode"]
        successes.append(got["mode"]["success"])
    assert sum(successes) == pytest.approx(1.0, abs=1e-6)
    assert all(0.1 < s < 0.4 for s in successes)  # cues are uniform over 4


@dataclasses.dataclass(frozen=True)
class ToyWorld:
    num_actions: int = 4
    shade: float = 0.0  # read by nothing: a world field that a preset can change


def test_a_policy_scored_in_a_world_its_preset_has_changed_since_is_named(tmp_path, capsys):
    def make_env(world, options):
        return Toy(num_actions=world.num_actions, length=options["length"])

    before, _ = toy_spec(world_presets={"test": ToyWorld()}, make_env=make_env)
    _, export, _ = _train_teacher(before, tmp_path)
    after, _ = toy_spec(world_presets={"test": ToyWorld(shade=0.5)}, make_env=make_env)
    got = score.main({"toy": after}, [str(export), "--actions", "sampled"])
    assert got[0]["world_differences"] == ["shade: 0.0 -> 0.5"]
    assert f"note: {export}: world field shade: 0.0 -> 0.5 (recorded -> now)" in \
        capsys.readouterr().err


def test_bad_input_fails_with_one_line_before_any_env_is_built(teacher, tmp_path):
    spec, built, _, export, _ = teacher
    built.clear()
    tasks = {"toy": spec}
    (tmp_path / "empty").mkdir()
    cases = [
        ([str(tmp_path / "nope")], "no such run or policy export"),
        ([str(tmp_path / "empty")], "not a loadable policy"),
        ([str(export), "--reward", "shaped"],
         "reward structure 'shaped' is not one of toy's \\(terminal\\)"),
        ([str(export), "--out", str(tmp_path / "no/such/scores.json")],
         "its folder does not exist"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit, match=message):
            score.main(tasks, argv)
    with pytest.raises(SystemExit, match="trained on task 'toy', which is not registered"):
        score.main({}, [str(export)])
    other, _ = toy_spec(world_presets={"small": {"num_actions": 4}},
                        learner_presets={"small": 640}, default_preset="small")
    with pytest.raises(SystemExit, match="trained on preset 'test', which toy does not have"):
        score.main({"toy": other}, [str(export)])
    with pytest.raises(SystemExit) as err:
        score.main(tasks, [str(export), "--split", "train"])
    assert err.value.code == 2  # argparse's usage error
    assert built == []
