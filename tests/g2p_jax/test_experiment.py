"""g2p_jax.experiment: summaries recorded by processes that share a results directory; the
host processor a summary entry names."""

import argparse
import dataclasses
import json
import os
import platform

from g2p_jax import experiment
from g2p_tasks import TASKS


def test_a_recorded_summary_keeps_what_another_process_wrote(tmp_path):
    path = str(tmp_path / "summary.json")
    # This process read the summary when only the expert was in it ...
    mine = {"command": "x", "routines": {"expert": {"spl": 0.5}}}
    # ... while another process recorded gridtopix, and a newer expert entry.
    with open(path, "w") as f:
        json.dump({"routines": {"expert": {"spl": 0.7}, "gridtopix": {"spl": 0.6}}}, f)
    mine["routines"]["directpix"] = {"spl": 0.1}
    experiment._merge_from_disk(mine, path, keep="directpix")
    experiment.write_json_atomic(path, mine)
    with open(path) as f:
        on_disk = json.load(f)
    assert on_disk["routines"] == {"expert": {"spl": 0.7}, "gridtopix": {"spl": 0.6},
                                   "directpix": {"spl": 0.1}}
    assert on_disk["command"] == "x"
    assert os.listdir(tmp_path) == ["summary.json"]  # no temporary file left behind


def test_merging_without_a_summary_on_disk_changes_nothing(tmp_path):
    mine = {"routines": {"expert": {"spl": 0.5}}}
    experiment._merge_from_disk(mine, str(tmp_path / "summary.json"), keep="expert")
    assert mine == {"routines": {"expert": {"spl": 0.5}}}


def test_a_summary_garbled_on_disk_is_set_aside_and_this_process_keeps_its_entries(
        tmp_path, capsys):
    path = str(tmp_path / "summary.json")
    with open(path, "w") as f:
        f.write('{"routines": {"exp')
    mine = {"routines": {"expert": {"spl": 0.5}}}
    experiment._merge_from_disk(mine, path, keep="gridtopix")
    assert mine == {"routines": {"expert": {"spl": 0.5}}}
    (aside,) = os.listdir(tmp_path)
    assert aside.startswith("summary.json.garbled-")
    assert f"warning: {path} is not a readable summary (JSONDecodeError: " in (
        capsys.readouterr().err)
    with open(path, "w") as f:
        json.dump([1, 2], f)  # JSON, but not a summary
    assert experiment.read_summary(path) is None and len(os.listdir(tmp_path)) == 2


def test_runs_are_named_by_seed_and_budget_and_fresh_removes_only_the_one_named(tmp_path):
    spec = TASKS["pointnav"]
    runs = str(tmp_path)
    for name in ("seed0", "seed1", "seed1-steps9000"):
        os.makedirs(os.path.join(runs, "expert", name, "checkpoints"))
    args = argparse.Namespace(seed=1, steps=None, fresh=True, preset="test", teacher=None)
    run_dir, teacher, _ = experiment.prepare_run(spec, "expert", runs, args, env=None)
    assert (run_dir, teacher) == (os.path.join(runs, "expert", "seed1"), None)
    assert sorted(os.listdir(os.path.join(runs, "expert"))) == ["seed0", "seed1-steps9000"]
    default = spec.config("test", "expert").total_steps
    assert experiment.budget_arg(spec, argparse.Namespace(steps=default, preset="test",
                                                          reward="terminal"),
                                 "expert") is None
    assert experiment.result_name("expert", 0, None) == "expert"
    assert experiment.result_name("expert", 2, 9000) == "expert.seed2.steps9000"
    assert experiment.run_folder("expert", 2, 9000) == os.path.join("expert", "seed2-steps9000")


def test_the_processor_names_the_model_and_its_widest_vector_extension(tmp_path):
    info = tmp_path / "cpuinfo"
    core = ("processor\t: {i}\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) "
            "Platinum 8481C CPU @ 2.70GHz\nflags\t\t: fpu sse4_2 avx avx2 fma {extra}\n\n")
    info.write_text(core.format(i=0, extra="avx512f avx512bw") + core.format(i=1, extra=""))
    assert experiment.processor_name(str(info)) == (
        "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz, avx512f")  # the first core's
    info.write_text("model name\t: AMD EPYC\nflags\t\t: fpu sse4_2 avx avx2\n")
    assert experiment.processor_name(str(info)) == "AMD EPYC, avx2"
    info.write_text("model name\t: Some CPU\nflags\t\t: fpu\n")
    assert experiment.processor_name(str(info)) == "Some CPU"
    assert experiment.processor_name(str(tmp_path / "missing")) == (
        platform.processor() or platform.machine())


def _run_dir(path, lines: int) -> str:
    """A run folder as the runner leaves it: ``lines`` metrics records, a config, no checkpoint
    of the last chunk."""
    os.makedirs(path)
    with open(os.path.join(path, "metrics.jsonl"), "w") as f:
        f.writelines(json.dumps({"kind": "train", "chunk": i, "seconds": 1.0}) + "\n"
                     for i in range(lines))
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump({"run": lines}, f)
    return path


def test_an_unfinished_retrain_leaves_the_recorded_runs_files_alone(tmp_path, capsys):
    cfg = TASKS["pointnav"].config("test", "expert")
    results = str(tmp_path / "results")
    os.makedirs(results)
    recorded = {"metrics.jsonl": '{"kind": "eval", "chunk": 19}\n', "config.json": "{}"}
    for file, text in recorded.items():
        with open(os.path.join(results, f"expert.{file}"), "w") as f:
            f.write(text)
    summary = {"routines": {"expert": {"@100%": {"spl": 0.5}}}}
    partial = _run_dir(str(tmp_path / "runs" / "expert"), lines=3)
    args = dict(command="x", metrics=("spl",), table=None)
    assert experiment.record_run(cfg, {}, summary, results, partial, **args) is None
    assert "expert: stopped early" in capsys.readouterr().err
    for file, text in recorded.items():
        with open(os.path.join(results, f"expert.{file}")) as f:
            assert f.read() == text
    # A routine with nothing recorded keeps its unfinished run's metrics, so nothing is lost.
    fresh = _run_dir(str(tmp_path / "runs" / "gridtopix"), lines=2)
    gridtopix = dataclasses.replace(cfg, routine="gridtopix")
    assert experiment.record_run(gridtopix, {}, summary, results, fresh, **args) is None
    with open(os.path.join(results, "gridtopix.metrics.jsonl")) as f:
        assert len(f.readlines()) == 2
    assert summary == {"routines": {"expert": {"@100%": {"spl": 0.5}}}}


def test_a_teacher_trained_again_with_other_numbers_sets_its_students_aside(
        tmp_path, monkeypatch, capsys):
    cfg = TASKS["pointnav"].config("test", "expert")
    monkeypatch.setattr(experiment, "latest_step", lambda _: cfg.num_chunks)  # finished
    results = str(tmp_path / "results" / "pointnav" / "test" / "terminal")
    run_dir = _run_dir(str(tmp_path / "runs" / "pointnav" / "test" / "terminal" / "expert"
                           / "seed0"), lines=2)
    recorded = {"@100%": {"spl": 0.5}}
    students = {  # name: its teacher, as runs from other checkouts and clones record it
        "gridtopix": "/elsewhere/runs/pointnav/test/terminal/expert/seed0",
        "gridtopix_then_directpix": "results/pointnav/test/terminal/expert.policy",
        "gridtopix.seed1": "runs/pointnav/test/terminal/expert/seed1",
        "directpix": None,
    }
    summary = {"routines": {
        "expert": {**recorded, "evals": recorded},
        **{name: {"@100%": {"spl": 0.1}, "teacher": t} for name, t in students.items()}}}
    os.makedirs(results)
    for name in ["expert", *students]:
        for file in ("metrics.jsonl", "config.json"):
            with open(os.path.join(results, f"{name}.{file}"), "w") as f:
                f.write(name)
    with open(os.path.join(results, "summary.json"), "w") as f:
        json.dump(summary, f)
    args = dict(command="x", metrics=("spl",), table=None)

    # Trained again to the same numbers: nothing moves.
    experiment.record_run(cfg, recorded, experiment.load_summary(results, "x"), results,
                          run_dir, **args)
    on_disk = experiment.read_summary(os.path.join(results, "summary.json"))
    assert set(on_disk["routines"]) == {"expert", *students} and "stale" not in on_disk

    # Trained again to other numbers: the two students of this run (its folder, its export)
    # leave the table with their files; the other teacher's student and DirectPix stay.
    here = experiment.processor_name()  # what the first retrain recorded
    monkeypatch.setattr(experiment, "processor_name", lambda: "Other CPU, avx512f")
    experiment.record_run(cfg, {"@100%": {"spl": 0.25}}, experiment.load_summary(results, "x"),
                          results, run_dir, **args)
    on_disk = experiment.read_summary(os.path.join(results, "summary.json"))
    assert set(on_disk["routines"]) == {"expert", "gridtopix.seed1", "directpix"}
    assert set(on_disk["stale"]) == {"gridtopix", "gridtopix_then_directpix"}
    reason = on_disk["stale"]["gridtopix"]["stale"]
    assert "spl 0.500 before, spl 0.250 now" in reason
    assert f"processor then {here}, now Other CPU, avx512f" in reason
    assert on_disk["stale"]["gridtopix"]["@100%"] == {"spl": 0.1}
    assert sorted(os.listdir(os.path.join(results, "stale"))) == [
        f"{name}.{file}" for name in ("gridtopix", "gridtopix_then_directpix")
        for file in ("config.json", "metrics.jsonl")]
    assert not os.path.exists(os.path.join(results, "gridtopix.metrics.jsonl"))
    assert os.path.exists(os.path.join(results, "gridtopix.seed1.metrics.jsonl"))
    assert "gridtopix: set aside" in capsys.readouterr().err
