"""experiments/furnmove.py on the tiny ``test`` preset: the SYNC expert (and, in the slow set,
its GridToPix student) trains and lands in summary.json with every headline metric; bad input
(a preset, a reward structure, a teacher of another task, view or world, an image the encoder
cannot take) fails with one clear line before any training."""

import dataclasses
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import furnmove  # noqa: E402
import predator_prey  # noqa: E402

from g2p_jax import experiment  # noqa: E402
from g2p_jax.checkpoint import LoadedPolicy  # noqa: E402
from g2p_jax.networks import NetConfig, check_image_size  # noqa: E402

METRICS = {"md_spl", "success", "ep_length", "invalid_mass", "final_distance", "tvd"}


def _train(root, routines):
    args = ["--preset", "test", "--results", str(root / "results"), "--runs", str(root / "runs"),
            "--no-progress"]
    for routine in routines:
        summary = furnmove.main(["--routine", routine, *args])
    return root, summary


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The test preset's expert run (shared by the tests below)."""
    return _train(tmp_path_factory.mktemp("furnmove"), ["expert"])


def _check_summary(root, summary, routines):
    out = root / "results" / "furnmove" / "test" / "terminal"
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["routines"].keys() == summary["routines"].keys() == set(routines)
    for routine, entry in on_disk["routines"].items():
        assert set(entry["@10%"]) == METRICS, routine
        assert set(entry["@100%"]) == METRICS, routine
        ev = entry["evals"]["@100%"]
        assert 0.0 <= ev["invalid_mass"] <= 1.0 and 0.0 <= ev["md_spl"] <= ev["success"] + 1e-6
        # Episode length in agent steps: two per joint step.
        assert ev["ep_length"] == pytest.approx(2 * ev["length"])
    table = (out / "table.md").read_text()
    assert "| expert |" in table and "Invalid mass" in table
    return on_disk


@pytest.mark.slow  # the script's expert run (the scripts' checks: tests/reliability)
def test_the_expert_is_summarised_with_every_metric(trained):
    _check_summary(*trained, ["expert"])


@pytest.mark.slow
def test_expert_and_student_are_summarised_with_every_metric(tmp_path):
    root, summary = _train(tmp_path, ["expert", "gridtopix"])
    on_disk = _check_summary(root, summary, ["expert", "gridtopix"])
    assert on_disk["routines"]["gridtopix"]["teacher"].endswith(os.path.join("expert", "seed0"))


@pytest.mark.slow  # the script's expert run (the scripts' checks: tests/reliability)
def test_bad_arguments_fail_before_training(trained, tmp_path, capsys):
    root, _ = trained
    for bad, message in ((["--preset", "huge"], "invalid choice: 'huge'"),
                         (["--reward", "dense"], "invalid choice: 'dense'")):
        with pytest.raises(SystemExit):
            furnmove.main(bad)
        assert message in capsys.readouterr().err
    out = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs")]
    # The expert of another world preset.
    expert = root / "runs" / "furnmove" / "test" / "terminal" / "expert" / "seed0"
    with pytest.raises(SystemExit, match=r"cannot teach furnmove: its world has .*"
                       r"eval_episodes_per_room=\d+, this run's \(cpu\) has 200"):
        furnmove.main(["--preset", "cpu", "--routine", "gridtopix", "--teacher", str(expert),
                       *out])
    # Another task's teacher.
    with pytest.raises(SystemExit, match="trained on task 'furnmove', not 'predator_prey'"):
        predator_prey.main(["--preset", "test", "--routine", "gridtopix", "--teacher",
                            str(expert), *out])
    assert not (tmp_path / "results").exists()


@pytest.mark.slow  # the script's expert run (the scripts' checks: tests/reliability)
def test_a_teacher_of_another_view_or_action_space_is_refused(monkeypatch, trained):
    root, _ = trained
    expert = experiment.load_policy(str(root / "runs" / "furnmove" / "test" / "terminal" /
                                        "expert" / "seed0"))
    spec, settings = furnmove.SPEC, furnmove.SPEC.settings("test", "terminal")
    pixel = LoadedPolicy(net=expert.net, params=None, view="pixels", config=expert.config)
    monkeypatch.setattr(experiment, "load_policy", lambda path: pixel)
    with pytest.raises(SystemExit, match="reads the 'pixels' view; furnmove's teachers read "
                                         "'grid'"):
        experiment.check_teacher(spec, settings, "some/run")
    per_agent = LoadedPolicy(net=NetConfig(encoder="grid_cnn", image_key="cells",
                                           num_actions=5), params=None, view="grid",
                             config={"preset": "test"})
    monkeypatch.setattr(experiment, "load_policy", lambda path: per_agent)
    with pytest.raises(SystemExit, match="it has 5 actions \\(joint=False\\); furnmove needs "
                                         "13 \\(joint=True\\)"):
        experiment.check_teacher(spec, settings, "some/run")
    monkeypatch.setattr(experiment, "load_policy", lambda path: expert)
    experiment.check_teacher(spec, settings, "some/run")  # the right one passes


def test_an_image_too_small_for_the_encoder_is_named():
    net = NetConfig(encoder="nature_cnn_k4", num_actions=13, image_key="rgb")
    check_image_size(net, (22, 22, 3))  # 22 -> 10 -> 4 -> 1
    with pytest.raises(ValueError, match="a 20x20 'rgb' image is too small for encoder "
                                         "'nature_cnn_k4': conv 3 of 3"):
        check_image_size(net, (20, 20, 3))


def test_the_presets_learners():
    """``paper`` keeps cordial-sync's A2C; ``cpu`` trains with clipped PPO; both carry CORDIAL
    with the preset's anneal; an unknown learner is refused when the preset is made."""
    from g2p_tasks.furnmove import TRAIN_PRESETS, train_config

    a2c = train_config("expert", TRAIN_PRESETS["paper"], None, 0).ppo
    assert (a2c.num_epochs, a2c.num_minibatches, a2c.gae_lambda, a2c.lr) == (1, 1, 1.0, 1e-4)
    assert not a2c.normalize_advantage and a2c.clip > 1e6
    ppo = train_config("directpix", TRAIN_PRESETS["cpu"], None, 0).ppo
    assert (ppo.num_epochs, ppo.num_minibatches, ppo.gae_lambda, ppo.clip) == (4, 4, 0.95, 0.2)
    assert ppo.normalize_advantage
    for cfg, preset in ((a2c, TRAIN_PRESETS["paper"]), (ppo, TRAIN_PRESETS["cpu"])):
        assert cfg.coordination_coef == 1.0
        assert cfg.coordination_anneal_steps == preset.coordination_anneal_steps
    with pytest.raises(ValueError, match="unknown learner 'sgd'"):
        dataclasses.replace(TRAIN_PRESETS["cpu"], learner="sgd")


def test_the_cpu_terminal_runs_take_their_own_learner():
    """With terminal rewards the cpu preset's runs start the 13 components apart and weight
    CORDIAL 10x, annealed to 1x over 0.5M steps, over a 6M-step expert budget and a 2M-step
    budget for each pixel routine; shaped and the appendix's structure keep the preset's
    learner."""
    import jax.numpy as jnp

    from g2p_tasks import TASKS

    spec = TASKS["furnmove"]
    terminal = spec.config("cpu", "expert", reward="terminal")
    assert terminal.total_steps == 6_000_000 and terminal.net.component_init_scale == 3.0
    ppo = terminal.ppo
    assert (ppo.coordination_coef, ppo.coordination_floor,
            ppo.coordination_anneal_steps) == (10.0, 0.1, 500_000)
    # The weight: 10 at the start, 1 from 0.5M steps on.
    weights = [ppo.coordination_coef * float(ppo.coordination_weight(jnp.asarray(s)))
               for s in (0, 250_000, 500_000, 3_000_000)]
    assert weights == pytest.approx([10.0, 5.0, 1.0, 1.0])
    # Every routine of a terminal run reads the same learner, each pixel routine a 2M budget.
    for routine in ("gridtopix", "gridtopix_then_directpix", "directpix"):
        student = spec.config("cpu", routine, reward="terminal")
        assert (student.total_steps, student.net.component_init_scale,
                student.ppo.coordination_coef) == (2_000_000, 3.0, 10.0)
    assert spec.config("cpu", "directpix", reward="shaped").total_steps == 1_000_000
    for reward in ("shaped", "terminal_no_failed_action", None):
        cfg = spec.config("cpu", "expert", reward=reward)
        assert cfg == spec.config("cpu", "expert")
        assert (cfg.total_steps, cfg.net.component_init_scale, cfg.ppo.coordination_coef,
                cfg.ppo.coordination_floor) == (3_000_000, 0.01, 1.0, 0.01)

