"""experiments/bench.py and its report: the CLI at toy sizes writes the JSON and the markdown,
the profile times each piece of an update with the trainer's own code, each compiled and timed
on its own, and bench_report renders the committed results as they read."""

import glob
import json
import os
import re
import sys

import jax
import jax.numpy as jnp
import pytest
from toy_env import REWARD, Toy, ToyParams
from toy_task import toy_spec

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import bench  # noqa: E402
import bench_report  # noqa: E402

from g2p_envs.core import wrap_for_training  # noqa: E402
from g2p_envs.pointnav import PRESETS, PointNav  # noqa: E402
from g2p_jax.distill import ILConfig  # noqa: E402
from g2p_jax.networks import NetConfig, init_params, make_policy  # noqa: E402
from g2p_jax.ppo import PPOConfig  # noqa: E402
from g2p_jax.rollout import policy_teacher  # noqa: E402
from g2p_jax.routines import TrainConfig, Trainer  # noqa: E402

RESULTS = os.path.join(os.path.dirname(__file__), "..", "..", "results", "bench")


@pytest.mark.slow
def test_bench_writes_the_env_and_train_sections(tmp_path):
    report = bench.main([
        "--quick", "--sections", "env", "train", "--world", "test", "--train-preset", "test",
        "--batch-sizes", "4",
        "--image-sizes", "64", "--env-steps", "2", "--train-envs", "4", "--repeats", "1",
        "--routines", "gridtopix", "--out", str(tmp_path), "--name", "toy",
    ])
    with open(tmp_path / "toy.json") as f:
        on_disk = json.load(f)
    assert on_disk == json.loads(json.dumps(report))
    # One grid row and one pixels row per batch size.
    assert [(r["view"], r["batch"]) for r in on_disk["env"]] == [("grid", 4), ("pixels", 4)]
    for r in on_disk["env"]:
        assert r["frames_per_s"] == pytest.approx(4 * 2 / r["median_s"])
    (r,) = on_disk["train"]
    assert (r["routine"], r["view"], r["num_envs"]) == ("gridtopix", "pixels", 4)
    steps = r["updates"] * r["num_envs"] * r["rollout_len"]
    assert r["frames_per_s"] == pytest.approx(steps / r["median_s"])
    assert r["compile_s"] > 0
    md = (tmp_path / "toy.md").read_text()
    assert "| gridtopix | pixels | 64 |" in md and on_disk["jax"] in md


@pytest.mark.slow  # a benchmark section's own checks; the default run smokes the others
def test_mpe_section_times_ours_against_jaxmarl(tmp_path):
    report = bench.main(["--sections", "mpe", "--batch-sizes", "4", "--env-steps", "2",
                         "--repeats", "1", "--out", str(tmp_path), "--name", "mpe"])
    assert [(r["predators"], r["batch"]) for r in report["mpe"]] == [(3, 4), (6, 4)]
    for r in report["mpe"]:
        assert r["ours_steps_per_s"] == pytest.approx(4 * 2 / r["ours"]["median_s"])
        assert r["ratio"] == pytest.approx(r["ours_steps_per_s"] / r["jaxmarl_steps_per_s"])
    assert "MPE_simple_tag_v3" in (tmp_path / "mpe.md").read_text()
    assert not report["env"] and not report["train"]


@pytest.mark.slow
def test_profile_section_of_the_cli(tmp_path):
    report = bench.main([
        "--sections", "profile", "--world", "test", "--train-preset", "test",
        "--train-envs", "4", "--repeats", "1", "--updates", "1", "--routines", "expert",
        "--dtypes", "float32", "--out", str(tmp_path), "--name", "prof",
    ])
    (row,) = report["profile"]
    assert "error" not in row, row
    assert (row["routine"], row["compute_dtype"], row["num_envs"]) == ("expert", "float32", 4)
    for piece in ("update", "collect", "learn", "grad"):
        assert row["pieces"][piece]["compile_s"] > 0
    assert row["flops_from"] == "hlo" and row["flops_per_step"] > 0
    md = (tmp_path / "prof.md").read_text()
    assert "| expert | float32 | 4 x" in md and "`Trainer.collect`" in md


# ------------------------------------------------------------------------------------------------
# The profile on the toy task: each reported time comes from timing its own piece.

def _toy_trainer(env, routine: str = "expert", updates: int = 1, num_envs: int = 8):
    net = NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), mlp_layers=(16,),
                    core="none")
    cfg = TrainConfig(routine=routine, total_steps=num_envs * 16 * updates, view="grid",
                      net=net, num_envs=num_envs, rollout_len=16, num_chunks=1, eval_fracs=(1.0,),
                      ppo=PPOConfig(num_epochs=3, num_minibatches=2),
                      il=ILConfig(num_epochs=1, num_minibatches=4))
    teacher, teacher_params = None, None
    if routine == "gridtopix":  # a grid network as teacher: its cost, not its skill, matters
        teacher_net = make_policy(net)
        teacher_params = init_params(teacher_net, jax.random.key(1),
                                     env.observation_spec("grid", env.default_params))
        teacher = policy_teacher(env, "grid", teacher_net, teacher_params)
    trainer = Trainer(cfg, env, teacher)
    state = trainer.init(jax.random.key(0), env.default_params)
    return trainer, state, teacher_params


@pytest.mark.parametrize("routine", ["expert", "gridtopix"])
def test_profile_times_each_piece_with_its_own_compiled_function(monkeypatch, routine):
    # Every Trainer method an update runs logs itself when traced, and every timed function
    # is traced anew; the fake timer reports a time that names what the timed function ran
    # (it compiles and runs nothing but collect, whose batch the later pieces take). A time
    # derived from others (say learn = update - collect) would not be one of these.
    traced = []

    def spy(name, method):
        def logged(self, *args):
            traced.append(name)
            return method(self, *args)
        return logged

    for name in ("collect", "learn", "loss_fn"):
        monkeypatch.setattr(Trainer, name, spy(name, getattr(Trainer, name)))
    fake_s = {frozenset({"collect", "learn", "loss_fn"}): 8.0,  # a chunk of whole updates
              frozenset({"collect"}): 1.0, frozenset({"learn", "loss_fn"}): 2.0,
              frozenset({"loss_fn"}): 0.25}
    timed = []

    def fake_measure(fn, args, repeats):
        jax.clear_caches()
        before = len(traced)
        fn.lower(*args)
        ran = frozenset(traced[before:])
        timed.append(ran)
        out = fn(*args) if ran == {"collect"} else None
        return {"median_s": fake_s[ran], "times_s": [], "compile_s": 0.0,
                "compiled_bytes": None}, out

    monkeypatch.setattr(bench, "measure", fake_measure)
    env = wrap_for_training(Toy(), REWARD)
    trainer, state, teacher_params = _toy_trainer(env, routine, updates=2)
    row = bench.profile_update(trainer, state, env.default_params, teacher_params, repeats=1)
    assert len(timed) == len(fake_s) and set(timed) == set(fake_s)  # each piece timed once
    assert row["update_s"] == 8.0 / 2  # two updates per chunk
    assert (row["collect_s"], row["learn_s"], row["grad_s"]) == (1.0, 2.0, 0.25)
    assert row["frames_per_s"] == pytest.approx(8 * 16 / 4.0)
    # The phase's own SGD: PPO's 3 epochs x 2 minibatches, or imitation's 1 x 4.
    assert row["grads_per_update"] == (6 if routine == "expert" else 4)


class SlowParams(ToyParams):
    work: jax.Array  # int32[], matmuls per step


class SlowStepToy(Toy):
    """The toy task whose step also runs ``params.work`` dependent 64x64 matmuls (their result
    decides nothing, but XLA cannot tell): an env step as expensive as one likes, with the
    same compiled code for any cost."""

    @property
    def default_params(self) -> SlowParams:
        return SlowParams(shift=jnp.asarray(1, jnp.int32), work=jnp.asarray(0, jnp.int32))

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        x = jnp.full((64, 64), 1e-3) * state.t
        x = jax.lax.fori_loop(0, params.work, lambda i, x: jnp.tanh(x @ x), x)
        return state.replace(cue=jnp.where(x[0, 0] > 2.0, 0, state.cue)), ts


def test_profile_puts_the_env_steps_cost_in_collect_not_learn():
    env = wrap_for_training(SlowStepToy(), REWARD)
    trainer, state, _ = _toy_trainer(env)
    pieces = bench.update_pieces(trainer)
    fast, slow = (
        bench.profile_update(trainer, state, env.default_params.replace(work=jnp.int32(work)),
                             None, repeats=3, pieces=pieces)
        for work in (0, 400)
    )
    extra = slow["collect_s"] - fast["collect_s"]
    # 400 matmuls a step make the extra cost dwarf timer noise on any CPU; the relative check
    # is the claim, the absolute floor only keeps it from passing on noise.
    assert extra > 0.02 and slow["collect_s"] > 3 * fast["collect_s"]
    # Learning never steps the env; the whole update pays for the steps it collects.
    assert slow["learn_s"] - fast["learn_s"] < 0.25 * extra
    assert slow["update_s"] - fast["update_s"] > 0.3 * extra


@pytest.mark.slow  # a benchmark section's own checks; the default run smokes the others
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
    md = bench_report.markdown({"device": "d", "backend": "gpu", "jax": "0", "command": "c",
                                "repeats": 1, "profile": [row]})
    line = next(x for x in md.splitlines() if x.startswith("| expert |"))
    assert "| 10 | 0.600 | 17% | 83% | 67% | - | - | - |" in line
    assert "cuDNN and cuBLAS" in md


def test_profile_rows_show_each_piece_as_a_share_of_the_update():
    row = {"routine": "gridtopix", "compute_dtype": "bfloat16", "num_envs": 2, "rollout_len": 3,
           "frames_per_s": 6.0, "update_s": 1.0, "collect_s": 0.3, "learn_s": 0.6,
           "grad_s": 0.05, "grads_per_update": 8, "flops_per_step": 2e9, "grad_tflops": 9.0}
    md = bench_report.markdown({"device": "d", "backend": "gpu", "jax": "0", "command": "c",
                                "repeats": 1, "profile": [row]})
    table = [x for x in md.splitlines() if x.startswith("|")]
    assert len({x.count("|") for x in table}) == 1  # heading, rule and row: the same columns
    # collect, learn, the two together, and 8 gradients of 0.05 s.
    assert table[2].endswith("| 6 | 1.000 | 30% | 60% | 90% | 40% | 2.000 | - | 9.0 | - | - |")


def test_profile_rows_that_timed_the_env_get_its_share_of_collect():
    base = {"compute_dtype": "float32", "num_envs": 2, "rollout_len": 3, "frames_per_s": 6.0,
            "update_s": 1.0, "collect_s": 0.5, "learn_s": 0.4, "grad_s": 0.05,
            "grads_per_update": 8}
    rows = [{"routine": "football expert", "view": "grid", **base, "step_s": 0.1,
             "step_view_s": 0.2},
            {"routine": "pointnav expert", "view": "grid", **base}]  # env not timed
    md = bench_report.markdown({"device": "d", "backend": "gpu", "jax": "0", "command": "c",
                                "repeats": 1, "profile": rows})
    share = md.split("## The env inside the rollout")[1]
    table = [x for x in share.splitlines() if x.startswith("|")]
    assert len(table) == 3 and len({x.count("|") for x in table}) == 1
    assert table[2] == ("| football expert | grid | 2 x 3 | 0.5000 | 0.1000 | 0.2000 | 20% "
                        "| 40% |")
    # Reports without the env timings render as before: no such section.
    md = bench_report.markdown({"device": "d", "backend": "gpu", "jax": "0", "command": "c",
                                "repeats": 1, "profile": rows[1:]})
    assert "The env inside the rollout" not in md


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(RESULTS, "*.json"))),
                         ids=os.path.basename)
def test_report_renders_the_committed_results_as_they_read(path):
    # Each committed .md is its JSON's rendering; two files written before the train table's
    # last heading was renamed differ in that heading only. When the layout changes on
    # purpose, re-render the committed JSON (python experiments/bench_report.py --write).
    with open(path) as f:
        md = bench_report.markdown(json.load(f))
    with open(path.removesuffix(".json") + ".md") as f:
        committed = f.read().replace("| compiled MiB | peak MiB |",
                                     "| compiled MiB | process peak MiB so far |")
    assert md == committed


def test_bench_refuses_bad_sizes():
    with pytest.raises(SystemExit):
        bench.main(["--batch-sizes", "0"])


@pytest.mark.slow  # a benchmark section's own checks; the default run smokes the others
def test_cost_section_counts_per_env_step(tmp_path):
    def cost(envs, *routines):
        report = bench.main([
            "--sections", "cost", "--world", "test", "--train-preset", "test",
            "--train-envs", str(envs), "--routines", *routines, "--image-sizes", "64",
            "--dtypes", "float32", "--out", str(tmp_path), "--name", f"cost{envs}", "--memory",
        ])
        for r in report["cost"]:
            assert "error" not in r, r
        return {r["routine"]: r for r in report["cost"]}

    four, eight = cost(4, "gridtopix", "directpix"), cost(8, "directpix")
    # Per env step, the count does not depend on how many envs share an update.
    assert eight["directpix"]["flops_per_step"] == pytest.approx(
        four["directpix"]["flops_per_step"], rel=0.05)
    # GridToPix's rollout also runs the grid teacher (its view and forward) every step.
    assert four["gridtopix"]["rollout_flops_per_step"] > four["directpix"][
        "rollout_flops_per_step"]
    # Twice the envs: a rollout and minibatches twice as large to hold.
    assert eight["directpix"]["chunk_compiled_bytes"] > four["directpix"]["chunk_compiled_bytes"]
    md = (tmp_path / "cost4.md").read_text()
    assert "TFLOP/s at 50M in 10 min" in md and "chunk MiB (XLA estimate)" in md


@pytest.mark.slow  # a benchmark section's own checks; the default run smokes the others
def test_directpix_flops_do_not_depend_on_the_conv_form_or_encoder_chunks():
    task = PointNav(PRESETS["test"])
    preset = bench.POINTNAV.learner_presets["test"]
    lax_cost = bench.bench_cost(task, "directpix", preset, 4)
    # The s2d form regroups the strided convs' sums: the same work, in another layout.
    s2d_cost = bench.bench_cost(task, "directpix", preset, 4, conv_impl="s2d")
    assert s2d_cost["flops_per_step"] == pytest.approx(lax_cost["flops_per_step"], rel=1e-6)
    # A chunked encoder is a loop whose body XLA would count once: its FLOPs are counted with
    # one chunk (the same math), its memory with the preset's chunks.
    chunked = bench.bench_cost(task, "directpix",
                               bench.dataclasses.replace(preset, encode_chunks=4), 4, memory=True)
    assert chunked["flops_per_step"] == pytest.approx(lax_cost["flops_per_step"], rel=1e-6)
    assert (lax_cost["encode_chunks"], chunked["encode_chunks"]) == (1, 4)
    assert chunked["chunk_compiled_bytes"] > 0


def test_the_tasks_section_takes_a_preset_and_options_per_task():
    plans = bench.task_plans(["furnmove", "predator_prey"],
                             ["cpu", "predator_prey=paper"], ["predator_prey.n=6"])
    assert plans == {"furnmove": ("cpu", {}), "predator_prey": ("paper", {"n": 6})}
    for presets, options, message in (
            (["n6"], [], "furnmove has presets"),
            (["cpu"], ["predator_prey.m=6"], "predator_prey has options ['n']"),
            (["cpu"], ["pointnav.n=6"], "expected TASK.NAME=VALUE"),
            (["cpu"], ["predator_prey.n=2"], "--task-option predator_prey.n: --n must be at "),
            (["cpu", "football=paper"], [], "are not among --tasks")):
        with pytest.raises(SystemExit, match=re.escape(message)):
            bench.task_plans(["furnmove", "predator_prey"], presets, options)


@pytest.mark.slow  # a benchmark section's own checks; the default run smokes the others
def test_task_profile_profiles_a_registered_routine_with_its_own_config():
    # The toy spec's student: pixels, 8-step rollouts and a policy teacher (the spec's teacher
    # routine's network, randomly initialised); --train-envs replaces the envs per update.
    spec, _ = toy_spec()
    row = bench.bench_task_profile(spec, spec.settings("test", "terminal"), "student",
                                   updates=2, repeats=1, num_envs=4)
    assert (row["view"], row["num_envs"], row["rollout_len"]) == ("pixels", 4, 8)
    assert row["frames_per_s"] == pytest.approx(4 * 8 / row["update_s"])
    assert row["collect_s"] > 0 and row["learn_s"] > 0 and row["grads_per_update"] >= 1
    # The env's part of the rollout, timed apart on the same 4 envs x 8 steps.
    assert row["step_s"] > 0 and row["step_view_s"] > 0
    assert set(row["pieces"]) >= {"collect", "step", "step_view"}
