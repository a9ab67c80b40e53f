"""experiments/furnmove.py on the tiny ``test`` preset: the SYNC expert and its GridToPix
student train and land in summary.json with every headline metric; bad input (a preset, a
reward structure, a teacher of another task, view or world, an image the encoder cannot take)
fails with one clear line before any training."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import furnmove  # noqa: E402
import predator_prey  # noqa: E402

from g2p_jax.networks import NetConfig, check_image_size  # noqa: E402

METRICS = {"md_spl", "success", "ep_length", "invalid_mass", "final_distance", "tvd"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The test preset's expert and GridToPix runs (shared by the tests below)."""
    root = tmp_path_factory.mktemp("furnmove")
    args = ["--preset", "test", "--results", str(root / "results"), "--runs", str(root / "runs"),
            "--no-progress"]
    for routine in ("expert", "gridtopix"):
        summary = furnmove.main(["--routine", routine, *args])
    return root, summary


def test_expert_and_student_are_summarised_with_every_metric(trained):
    root, summary = trained
    out = root / "results" / "furnmove" / "test" / "terminal"
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["routines"].keys() == summary["routines"].keys() == {"expert", "gridtopix"}
    for routine, entry in on_disk["routines"].items():
        assert set(entry["@10%"]) == METRICS, routine
        assert set(entry["@100%"]) == METRICS, routine
        ev = entry["evals"]["@100%"]
        assert 0.0 <= ev["invalid_mass"] <= 1.0 and 0.0 <= ev["md_spl"] <= ev["success"] + 1e-6
        # Episode length in agent steps: two per joint step.
        assert ev["ep_length"] == pytest.approx(2 * ev["length"])
    assert on_disk["routines"]["gridtopix"]["teacher"].endswith("expert")
    table = (out / "table.md").read_text()
    assert "| expert |" in table and "Invalid mass" in table


def test_bad_arguments_fail_before_training(trained, tmp_path, capsys):
    root, _ = trained
    for bad, message in ((["--preset", "huge"], "invalid choice: 'huge'"),
                         (["--reward", "dense"], "invalid choice: 'dense'")):
        with pytest.raises(SystemExit):
            furnmove.main(bad)
        assert message in capsys.readouterr().err
    out = ["--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs")]
    # A pixel policy as the teacher: the student's own GridToPix run.
    pixel_run = root / "runs" / "furnmove" / "test" / "terminal" / "gridtopix"
    with pytest.raises(SystemExit, match="reads the 'pixels' view; furnmove's teachers read "
                                         "'grid'"):
        furnmove.main(["--preset", "test", "--routine", "gridtopix", "--teacher",
                       str(pixel_run), *out])
    # The expert of another world preset.
    expert = root / "runs" / "furnmove" / "test" / "terminal" / "expert"
    with pytest.raises(SystemExit, match="trained on the 'test' world, this run is 'cpu'"):
        furnmove.main(["--preset", "cpu", "--routine", "gridtopix", "--teacher", str(expert),
                       *out])
    # Another task's teacher.
    with pytest.raises(SystemExit, match="trained on task 'furnmove', not 'predator_prey'"):
        predator_prey.main(["--preset", "test", "--routine", "gridtopix", "--teacher",
                            str(expert), *out])
    assert not (tmp_path / "results").exists()


def test_an_image_too_small_for_the_encoder_is_named():
    net = NetConfig(encoder="nature_cnn_k4", num_actions=13, image_key="rgb")
    check_image_size(net, (22, 22, 3))  # 22 -> 10 -> 4 -> 1
    with pytest.raises(ValueError, match="a 20x20 'rgb' image is too small for encoder "
                                         "'nature_cnn_k4': conv 3 of 3"):
        check_image_size(net, (20, 20, 3))
