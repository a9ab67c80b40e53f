"""The experiment scripts run as a user runs them (subprocesses, tiny presets), each failure
case checked for its outcome: one line (no traceback), the exit status, and what is written or
kept on disk. The guarantees are listed in the README's "Reliability" section."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
EXIT_TIME_LIMIT = 75


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    """One XLA compilation cache for the module's commands: they compile the same programs."""
    return str(tmp_path_factory.mktemp("xla-cache"))


def cli(cache: str, task: str, *args: str, extra_env: dict | None = None,
        timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": cache,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", **(extra_env or {})}
    return subprocess.run([sys.executable, os.path.join(ROOT, "experiments", f"{task}.py"),
                           *args], capture_output=True, text=True, env=env, timeout=timeout,
                          cwd=ROOT)


def folders(root) -> list[str]:
    return ["--results", str(root / "results"), "--runs", str(root / "runs")]


def last_line(proc: subprocess.CompletedProcess) -> str:
    """The one line a failure says: the last of stderr, with no traceback before it."""
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return proc.stderr.strip().splitlines()[-1]


def train_records(path) -> list[dict]:
    """The train and eval records of a metrics file without their timings."""
    timing = {"seconds", "steps_per_second"}
    with open(path) as f:
        return [{k: v for k, v in json.loads(line).items() if k not in timing} for line in f]


EXPERT = ("pointnav", "--preset", "test", "--routine", "expert", "--no-progress")
RUN = os.path.join("runs", "pointnav", "test", "terminal", "expert", "seed0")
RESULTS = os.path.join("results", "pointnav", "test", "terminal")


@pytest.fixture(scope="module")
def expert(tmp_path_factory, cache):
    """A finished tiny PointNav expert run (its run folder, with checkpoints 19 and 20)."""
    root = tmp_path_factory.mktemp("expert")
    proc = cli(cache, *EXPERT, *folders(root))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root


def copy_of(expert, tmp_path):
    shutil.copytree(expert, tmp_path, dirs_exist_ok=True)
    return tmp_path


# ---------------------------------------------------------------------------------------------
@pytest.mark.slow  # test_runner.py pins the same stop in-process, in a second
def test_a_diverging_run_stops_at_once_with_one_line_and_strict_json(tmp_path, cache):
    proc = cli(cache, *EXPERT, *folders(tmp_path), "--set", "ppo.lr=1e30")
    assert proc.returncode == 1
    assert last_line(proc) == (
        "error: expert: policy_loss is not finite at update 1 (chunk 1 of 20); stopped, no "
        "checkpoint was written (lower the learning rate, or look for inputs that overflow)")
    run = tmp_path / RUN
    assert not (run / "checkpoints").exists()
    assert (run / "metrics.jsonl").read_text() == ""
    assert not (tmp_path / RESULTS / "summary.json").exists()


def test_a_teacher_of_another_world_or_task_is_refused_before_the_env_is_built(
        tmp_path, cache, expert):
    teacher = str(expert / RUN)
    proc = cli(cache, "pointnav", "--preset", "cpu-small", "--routine", "gridtopix",
               "--teacher", teacher, *folders(tmp_path))
    assert proc.returncode == 1
    line = last_line(proc)
    assert line.startswith(f"--teacher {teacher} cannot teach pointnav: its world has ")
    assert "grid_cell_m=0.2, this run's (cpu-small) has 0.3" in line
    assert "built" not in proc.stderr and not (tmp_path / "runs").exists()

    proc = cli(cache, "predator_prey", "--preset", "test", "--routine", "gridtopix",
               "--teacher", teacher, *folders(tmp_path))
    assert proc.returncode == 1
    assert "it was trained on task 'pointnav', not 'predator_prey'" in last_line(proc)


@pytest.mark.slow  # a predator-prey expert of its own
def test_a_predator_prey_teacher_of_another_n_is_refused_and_the_bar_shows_its_metrics(
        tmp_path, cache):
    # With the progress bar on: it shows the task's own metrics, and mujoco-mjx's optional
    # Warp backend prints nothing.
    proc = cli(cache, "predator_prey", "--preset", "test", "--routine", "expert",
               *folders(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "val_team_return=" in proc.stderr and "train_team_return=" in proc.stderr
    assert "spl" not in proc.stderr
    assert "Failed to import" not in proc.stdout + proc.stderr
    teacher = str(tmp_path / "runs" / "predator_prey" / "test" / "n3" / "shaped" / "expert"
                  / "seed0")
    proc = cli(cache, "predator_prey", "--preset", "test", "--n", "6", "--routine",
               "gridtopix", "--teacher", teacher, *folders(tmp_path))
    assert proc.returncode == 1
    assert "it was trained with n=3, this run has 6" in last_line(proc)


@pytest.mark.slow  # test_checkpoint.py pins the fallback in-process
def test_a_corrupted_latest_checkpoint_falls_back_to_the_previous_step(tmp_path, cache, expert):
    root = copy_of(expert, tmp_path)
    ckpt = root / RUN / "checkpoints"
    # Flip one byte in the biggest file of the latest step (an array chunk of the state).
    biggest = max((p for p in (ckpt / "20").rglob("*") if p.is_file()),
                  key=lambda p: p.stat().st_size)
    data = bytearray(biggest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    biggest.write_bytes(bytes(data))
    proc = cli(cache, *EXPERT, *folders(root))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (f"warning: checkpoint step 20 under {ckpt} cannot be read (ValueError: "
            f"{biggest.relative_to(ckpt / '20')} does not match its checksum)") in proc.stderr
    assert sorted(os.listdir(ckpt)) == ["19", "20"]  # chunk 20 trained again from step 19
    assert len(os.listdir(str(ckpt) + ".broken")) == 1
    # ... to the same numbers as the run that was never corrupted.
    assert (train_records(root / RESULTS / "expert.metrics.jsonl")
            == train_records(expert / RESULTS / "expert.metrics.jsonl"))

    # With every step broken there is nothing to resume from: one line naming the folder.
    for step in ("19", "20"):
        manifest = ckpt / step / "g2p_manifest.json"
        name = next(iter(json.loads(manifest.read_text())))
        with open(ckpt / step / name, "ab") as f:
            f.write(b"\0")
    proc = cli(cache, *EXPERT, *folders(root))
    assert proc.returncode == 1
    assert last_line(proc) == (f"error: no checkpoint under {ckpt} can be read (steps 20, 19); "
                               f"delete {root / RUN} (or pass --fresh) to start that run over")


def test_a_run_killed_mid_chunk_resumes_to_the_same_numbers(tmp_path, cache, expert):
    args = [sys.executable, os.path.join(ROOT, "experiments", "pointnav.py"), *EXPERT[1:],
            *folders(tmp_path)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": cache,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    proc = subprocess.Popen(args, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = tmp_path / RUN / "checkpoints"
    deadline = time.monotonic() + 240
    while not (ckpt / "6").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = cli(cache, *EXPERT, *folders(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    assert (train_records(tmp_path / RESULTS / "expert.metrics.jsonl")
            == train_records(expert / RESULTS / "expert.metrics.jsonl"))


@pytest.mark.parametrize("args, extra_env, message", [
    (["--num-envs", "3"], None, "expert: 3 environments do not split into 2 rl minibatches x "
     "1 groups x 1 devices; give --num-envs a multiple of 2"),
    (["--devices", "3"], None, "--devices 3: only 1 local cpu device here"),
    (["--devices", "2", "--num-envs", "5"],
     {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
     "expert: 5 environments do not split over 2 devices; give --num-envs a multiple of 2"),
    (["--steps", "2048"], None, "expert: a budget of 2,048 steps is 20 chunks x 1 updates x 8 "
     "envs x 16 steps = 2,560 steps, 25% off; ask for a multiple of 2,560 (or change "
     "--num-envs)"),
])
def test_bad_plans_are_refused_before_any_compute_with_nothing_written(
        tmp_path, cache, args, extra_env, message):
    proc = cli(cache, "pointnav", "--preset", "test", "--routine", "expert", *args,
               *folders(tmp_path), extra_env=extra_env)
    assert (proc.returncode, last_line(proc)) == (1, message)
    assert "built" not in proc.stderr
    assert os.listdir(tmp_path) == []


def test_an_unwritable_results_folder_is_refused_before_any_compute(tmp_path, cache):
    (tmp_path / "file").write_text("")
    proc = cli(cache, "pointnav", "--preset", "test", "--results", str(tmp_path / "file" / "r"))
    assert proc.returncode == 1
    assert last_line(proc) == (f"--results {tmp_path / 'file' / 'r'}/pointnav/test/terminal: "
                               f"cannot write there ({tmp_path / 'file'} is a file)")
    assert "built" not in proc.stderr


def test_a_garbled_summary_is_moved_aside_and_rebuilt(tmp_path, cache, expert):
    root = copy_of(expert, tmp_path)
    summary = root / RESULTS / "summary.json"
    before = json.loads(summary.read_text())
    summary.write_text('{"routines": {"expert": ')
    proc = cli(cache, *EXPERT, *folders(root))  # the finished run: recorded again, no training
    assert proc.returncode == 0, proc.stderr[-3000:]
    (aside,) = [p for p in os.listdir(root / RESULTS) if p.startswith("summary.json.garbled-")]
    assert f"warning: {summary} is not a readable summary (JSONDecodeError: " in proc.stderr
    assert f"moved it to {summary}.garbled-" in proc.stderr
    assert (root / RESULTS / aside).read_text() == '{"routines": {"expert": '
    after = json.loads(summary.read_text())
    assert after["routines"]["expert"]["@100%"] == before["routines"]["expert"]["@100%"]


def test_seeds_coexist(tmp_path, cache, expert):
    root = copy_of(expert, tmp_path)
    seed0 = train_records(root / RESULTS / "expert.metrics.jsonl")
    proc = cli(cache, *EXPERT, "--seed", "1", *folders(root))
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = root / "runs" / "pointnav" / "test" / "terminal" / "expert"
    assert sorted(os.listdir(runs)) == ["seed0", "seed1"]
    assert train_records(root / RESULTS / "expert.metrics.jsonl") == seed0
    seed1 = train_records(root / RESULTS / "expert.seed1.metrics.jsonl")
    assert seed1 != seed0 and len(seed1) == len(seed0)
    summary = json.loads((root / RESULTS / "summary.json").read_text())
    assert (summary["routines"]["expert"]["seed"], summary["routines"]["expert.seed1"]["seed"]
            ) == (0, 1)


def test_a_time_limit_stops_cleanly_with_its_own_exit_status(tmp_path, cache):
    proc = cli(cache, *EXPERT, *folders(tmp_path), "--time-limit", "0.01")
    assert (proc.returncode, last_line(proc)) == (
        EXIT_TIME_LIMIT, "--time-limit reached before expert; run again to resume")
    assert not (tmp_path / "runs").exists()
