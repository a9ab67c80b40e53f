"""Smoke run of experiments/pointnav.py on the tiny ``test`` preset: the expert and
GridToPix->DirectPix (every routine, in the slow set) train, are evaluated on the 994 fixed val
episodes, and land in summary.json with a plot."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import pointnav  # noqa: E402


def _run_and_check(tmp_path, routines):
    """Runs each of ``routines`` (the same results and runs folders, as separate commands) and
    checks that summary.json, the metrics files and the plot hold all of them."""
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    for routine in routines:
        summary = pointnav.main(["--preset", "test", "--routine", routine, "--results", results,
                                 "--runs", runs, "--no-progress"])
    out = os.path.join(results, "pointnav", "test", "terminal")
    with open(os.path.join(out, "summary.json")) as f:
        on_disk = json.load(f)
    want = {r for routine in routines for r in pointnav.SPEC.expand(routine)}
    assert on_disk["routines"].keys() == summary["routines"].keys() == want
    assert "device" in on_disk and "pointnav.py" in on_disk["command"]
    assert on_disk["devices"] == 1
    for routine, entry in on_disk["routines"].items():
        for label in ("@10%", "@100%"):
            assert 0.0 <= entry[label]["spl"] <= entry[label]["success"] <= 1.0, routine
        assert os.path.exists(os.path.join(out, f"{routine}.metrics.jsonl"))
    taught = want & {"gridtopix", "gridtopix_then_directpix"}
    teacher = os.path.join("expert", "seed0")
    assert taught and all(on_disk["routines"][r]["teacher"].endswith(teacher) for r in taught)
    if "shortest_path_il" in want:  # GridToPix's distillation from the oracle: no checkpoint
        assert on_disk["routines"]["shortest_path_il"]["teacher"] is None
        with open(os.path.join(out, "shortest_path_il.config.json")) as f:
            train = json.load(f)["train"]
        assert (train["routine"], train["teacher"]) == ("gridtopix", "oracle")
    table = open(os.path.join(out, "table.md")).read()
    assert all(f"| {r} |" in table for r in want)
    assert os.path.getsize(os.path.join(out, "learning_curves.png")) > 10_000


@pytest.mark.slow  # the scripts' expert runs in tests/reliability; every routine: the toy spec
def test_expert_then_its_student_run_and_are_summarised(tmp_path):
    # GridToPix->DirectPix takes both of the pixel routines' code paths (imitation of the
    # expert, then PPO); every routine is the slow test below (each costs ~1 min of compiling).
    _run_and_check(tmp_path, ["expert", "gridtopix_then_directpix"])


@pytest.mark.slow
def test_every_routine_runs_and_is_summarised(tmp_path):
    _run_and_check(tmp_path, ["all"])


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        pointnav.main(["--steps", "-5"])
    with pytest.raises(SystemExit):
        pointnav.main(["--encode-chunks", "0"])
    with pytest.raises(SystemExit):
        pointnav.main(["--num-envs", "0"])
    with pytest.raises(SystemExit):
        pointnav.main(["--routine", "gridtopix", "--teacher", str(tmp_path / "missing")])
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_compute_dtype_reaches_the_run_and_guards_resume(tmp_path):
    common = ["--preset", "test", "--routine", "expert", "--steps", "256",
              "--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs"),
              "--no-progress"]
    pointnav.main(common + ["--compute-dtype", "bfloat16", "--encode-chunks", "2",
                            "--num-envs", "4"])
    out = tmp_path / "results" / "pointnav" / "test" / "terminal"
    with open(out / "expert.config.json") as f:
        saved = json.load(f)
    assert saved["train"]["net"]["compute_dtype"] == "bfloat16"
    assert saved["train"]["net"]["encode_chunks"] == 2
    assert saved["train"]["num_envs"] == 4  # the test preset's is 8
    records = [json.loads(line) for line in open(out / "expert.metrics.jsonl")]
    steps = [r["env_steps"] for r in records if r["kind"] == "train"]
    assert steps[0] % (4 * 16) == 0 and steps[-1] >= 256  # updates of 4 envs x 16 steps
    # The float32 run of the same command is another run: the bfloat16 checkpoint is refused.
    with pytest.raises(ValueError, match="config"):
        pointnav.main(common)


def test_the_paper_expert_updates_on_fewer_envs_than_the_pixel_routines():
    paper = pointnav.TRAIN_PRESETS["paper"]
    expert = pointnav.train_config("expert", paper, None, 0)
    pixels = pointnav.train_config("gridtopix", paper, None, 0)
    assert (expert.num_envs, pixels.num_envs) == (256, 1024)
    # 20 chunks of round(50M / 32,768 / 20) = 76 updates: four times 1024 envs' 20 x 19.
    assert (expert.num_updates, pixels.num_updates) == (1520, 380)
    # Presets without the field train every routine on num_envs.
    small = pointnav.TRAIN_PRESETS["cpu-small"]
    assert pointnav.train_config("expert", small, None, 0).num_envs == small.num_envs == 32
