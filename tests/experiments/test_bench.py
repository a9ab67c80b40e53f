"""Smoke run of experiments/bench.py at toy sizes: every section runs, frames/s are counted from
the work done, and the JSON and markdown reports are written."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import bench  # noqa: E402

from g2p_envs.pointnav import PRESETS, PointNav  # noqa: E402


def test_bench_writes_both_sections(tmp_path):
    report = bench.main([
        "--quick", "--sections", "env", "train", "--world", "test", "--train-preset", "test",
        "--batch-sizes", "4",
        "--image-sizes", "64", "--env-steps", "2", "--train-envs", "4", "--repeats", "1",
        "--routines", "expert", "gridtopix", "--out", str(tmp_path), "--name", "toy",
    ])
    with open(tmp_path / "toy.json") as f:
        on_disk = json.load(f)
    assert on_disk == json.loads(json.dumps(report))
    # One grid row and one pixels row per batch size.
    assert [(r["view"], r["batch"]) for r in on_disk["env"]] == [("grid", 4), ("pixels", 4)]
    for r in on_disk["env"]:
        assert r["frames_per_s"] == pytest.approx(4 * 2 / r["median_s"])
    assert [r["routine"] for r in on_disk["train"]] == ["expert", "gridtopix"]
    for r in on_disk["train"]:
        steps = r["updates"] * r["num_envs"] * r["rollout_len"]
        assert r["frames_per_s"] == pytest.approx(steps / r["median_s"])
        assert r["compile_s"] > 0
    assert [r["view"] for r in on_disk["train"]] == ["grid", "pixels"]
    md = (tmp_path / "toy.md").read_text()
    assert "| gridtopix | pixels | 64 |" in md and on_disk["jax"] in md


def test_mpe_section_times_ours_against_jaxmarl(tmp_path):
    report = bench.main(["--sections", "mpe", "--batch-sizes", "4", "--env-steps", "2",
                         "--repeats", "1", "--out", str(tmp_path), "--name", "mpe"])
    assert [(r["predators"], r["batch"]) for r in report["mpe"]] == [(3, 4), (6, 4)]
    for r in report["mpe"]:
        assert r["ours_steps_per_s"] == pytest.approx(4 * 2 / r["ours"]["median_s"])
        assert r["ratio"] == pytest.approx(r["ours_steps_per_s"] / r["jaxmarl_steps_per_s"])
    assert "MPE_simple_tag_v3" in (tmp_path / "mpe.md").read_text()
    assert not report["env"] and not report["train"]


def test_profile_section_splits_an_update(tmp_path):
    report = bench.main([
        "--sections", "profile", "--world", "test", "--train-preset", "test",
        "--train-envs", "4", "--repeats", "1", "--updates", "1", "--routines", "expert",
        "--dtypes", "float32", "--out", str(tmp_path), "--name", "prof",
    ])
    (row,) = report["profile"]
    assert "error" not in row, row
    assert row["routine"] == "expert" and row["compute_dtype"] == "float32"
    # The update's time is its rollout plus the rest, and frames/s follows from it.
    assert row["rollout_s"] + row["sgd_s"] == pytest.approx(row["update_s"])
    assert row["frames_per_s"] == pytest.approx(4 * row["rollout_len"] / row["update_s"])
    assert row["grads_per_update"] == 4 * 2  # the test preset: 4 PPO epochs x 2 minibatches
    # FLOPs come from the unoptimised HLO, so the profile counts what the cost section counts
    # for the same update (which lowers its pieces without running them).
    assert row["flops_from"] == "hlo" and row["flops_per_step"] > 0
    md = (tmp_path / "prof.md").read_text()
    assert "| expert | float32 | 4 x" in md and "cuDNN" not in md


def test_profile_counts_what_the_cost_section_counts():
    # Both count the unoptimised HLO of the same update, so with the same conv form (the one a
    # GPU runs) they agree, though the profile runs its rollout and the cost section does not.
    task = PointNav(PRESETS["test"])
    preset = bench.pn.TRAIN_PRESETS["test"]
    prof = bench.bench_profile(task, "gridtopix", preset, 4, 1, 1, conv_impl="lax")
    cost = bench.bench_cost(task, "gridtopix", preset, 4)
    assert prof["flops_per_step"] == pytest.approx(cost["flops_per_step"], rel=1e-6)


def test_space_to_depth_convs_count_the_same_flops_as_lax():
    # The s2d form regroups the strided convs' sums: the same work, in another layout.
    task = PointNav(PRESETS["test"])
    preset = bench.pn.TRAIN_PRESETS["test"]
    lax_cost = bench.bench_cost(task, "directpix", preset, 4)
    s2d_cost = bench.bench_cost(task, "directpix", preset, 4, conv_impl="s2d")
    assert s2d_cost["flops_per_step"] == pytest.approx(lax_cost["flops_per_step"], rel=1e-6)


def test_train_section_runs_the_dtype_and_conv_form_asked_for(tmp_path):
    report = bench.main([
        "--sections", "train", "--world", "test", "--train-preset", "test", "--train-envs", "4",
        "--repeats", "1", "--updates", "1", "--routines", "directpix", "--dtypes", "bfloat16",
        "--conv-impls", "s2d", "--out", str(tmp_path), "--name", "train",
    ])
    (row,) = report["train"]
    assert "error" not in row, row
    assert (row["compute_dtype"], row["conv_impl"]) == ("bfloat16", "s2d")
    assert "| directpix (bfloat16, s2d convs) | pixels |" in (tmp_path / "train.md").read_text()


def test_xla_cost_counts_a_conv_exactly():
    x, w = jnp.zeros((8, 32, 32, 3)), jnp.zeros((3, 3, 3, 16))
    conv = jax.jit(lambda x, w: jax.lax.conv_general_dilated(
        x, w, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")))
    # A multiply and an add per kernel tap, input channel, output channel and output pixel.
    assert bench.xla_cost(conv.lower(x, w))["flops"] == 2 * 3 * 3 * 3 * 16 * 30 * 30 * 8


def test_profile_rows_counted_from_the_compiled_executable_show_no_flops():
    # Rows written before the counts came from the HLO (on a GPU they missed every cuDNN and
    # cuBLAS call) keep their times but not their FLOP columns.
    row = {"routine": "expert", "compute_dtype": "float32", "num_envs": 2, "rollout_len": 3,
           "frames_per_s": 10.0, "update_s": 0.6, "rollout_s": 0.1, "sgd_s": 0.5,
           "sgd_grad_s": 0.4, "flops_per_step": 1e6, "grad_tflops": 9.0}
    md = bench.markdown({"device": "d", "backend": "gpu", "jax": "0", "command": "c",
                         "repeats": 1, "profile": [row]})
    line = next(x for x in md.splitlines() if x.startswith("| expert |"))
    assert "| 10 | 0.600 | 17% | 83% | 67% | - | - | - |" in line
    assert "cuDNN and cuBLAS" in md


def test_bench_refuses_bad_sizes():
    with pytest.raises(SystemExit):
        bench.main(["--batch-sizes", "0"])


def test_cost_section_counts_per_env_step(tmp_path):
    rows = {}
    for envs in (4, 8):
        report = bench.main([
            "--sections", "cost", "--world", "test", "--train-preset", "test",
            "--train-envs", str(envs), "--routines", "gridtopix", "directpix",
            "--image-sizes", "64", "--dtypes", "float32", "--out", str(tmp_path),
            "--name", f"cost{envs}", "--memory",
        ])
        for r in report["cost"]:
            assert "error" not in r, r
            rows[r["routine"], envs] = r
    for r in rows.values():
        assert r["flops_per_step"] == pytest.approx(
            r["rollout_flops_per_step"] + r["sgd_flops_per_step"])
        assert r["tflops_at"]["1M"] == pytest.approx(r["flops_per_step"] * 1e6 / 1e12)
    for routine in ("gridtopix", "directpix"):
        # Per env step, the count does not depend on how many envs share an update.
        assert rows[routine, 8]["flops_per_step"] == pytest.approx(
            rows[routine, 4]["flops_per_step"], rel=0.05)
    # GridToPix's rollout also runs the grid teacher (its view and forward) every step.
    assert rows["gridtopix", 4]["rollout_flops_per_step"] > rows["directpix", 4][
        "rollout_flops_per_step"]
    md = (tmp_path / "cost4.md").read_text()
    assert "TFLOP/s at 50M in 10 min" in md and "chunk MiB (XLA estimate)" in md
    for routine in ("gridtopix", "directpix"):
        # Twice the envs: a rollout and minibatches twice as large to hold.
        assert rows[routine, 8]["chunk_compiled_bytes"] > rows[routine, 4]["chunk_compiled_bytes"]


def test_cost_counts_flops_with_one_chunk_and_memory_with_the_presets():
    task = PointNav(PRESETS["test"])
    preset = bench.pn.TRAIN_PRESETS["test"]
    one = bench.bench_cost(task, "directpix", preset, 4)
    four = bench.bench_cost(task, "directpix", bench.dataclasses.replace(preset, encode_chunks=4),
                            4, memory=True)
    # A chunked encoder is a loop whose body XLA would count once; the math is the same.
    assert four["flops_per_step"] == pytest.approx(one["flops_per_step"], rel=1e-6)
    assert (one["encode_chunks"], four["encode_chunks"]) == (1, 4)
    assert four["chunk_compiled_bytes"] > 0
