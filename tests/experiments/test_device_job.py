"""experiments/device_job.sh on the tiny ``test`` preset, on the CPU: a finished expert comes
back as a policy export, and that export, committed beside the preset's results, is the
teacher of a GridToPix step on a machine that has no expert run of its own (as in a later
session on a fresh GPU machine); a stopped expert comes back packed, and a fresh machine
resumes it from the pack."""

import glob
import json
import os
import shutil
import subprocess
import tarfile

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


def _checkout(path) -> str:
    """A bare working tree: the code, no runs/ and no results/."""
    os.makedirs(path)
    for name in ("experiments", "g2p_jax", "envs"):
        os.symlink(os.path.abspath(os.path.join(ROOT, name)), os.path.join(path, name))
    return str(path)


def _job(cwd: str, *steps: str, **settings: str) -> str:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PRESET="test", DTYPE="float32", LIMIT="400",
               OUT="out", CARRY="carry", **settings)
    proc = subprocess.run(["bash", "experiments/device_job.sh", *steps], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(os.path.join(cwd, "out", "log.txt")) as f:
        return f.read()


def _results(cwd: str) -> tuple[set[str], dict]:
    with tarfile.open(os.path.join(cwd, "out", "res.tgz")) as tar:
        names = set(tar.getnames())
        member = tar.extractfile("runs/res/pointnav/test/terminal/summary.json")
        return names, json.load(member)


@pytest.mark.slow
def test_a_committed_expert_teaches_on_a_fresh_machine(tmp_path):
    first = _checkout(tmp_path / "first")
    log = _job(first, "expert:terminal")
    assert "exported runs/pointnav/test/terminal/expert" in log
    export = os.path.join(first, "out", "expert-terminal-policy.tgz")
    _, summary = _results(first)
    assert set(summary["routines"]) == {"expert"}

    # The next session: the export and the summary are committed under results/.
    second = _checkout(tmp_path / "second")
    committed = os.path.join(second, "results", "pointnav", "test", "terminal")
    os.makedirs(committed)
    shutil.copy(export, os.path.join(committed, "expert-policy.tgz"))
    with open(os.path.join(committed, "summary.json"), "w") as f:
        json.dump(summary, f)
    log = _job(second, "gridtopix:terminal")
    assert "unpacked results/pointnav/test/terminal/expert-policy.tgz" in log
    assert "--teacher runs/export/terminal" in log
    names, summary = _results(second)
    # Both routines are in the merged summary; the teacher does not travel back.
    assert set(summary["routines"]) == {"expert", "gridtopix"}
    assert summary["routines"]["gridtopix"]["teacher"].endswith("runs/export/terminal")
    assert not any(n.endswith("expert-policy.tgz") for n in names)


@pytest.mark.slow
def test_a_stopped_expert_is_packed_and_resumes_on_a_fresh_machine(tmp_path):
    # A limit that passes while the env is built stops the job before the expert begins.
    log = _job(_checkout(tmp_path / "zeroth"), "expert:terminal", "gridtopix:terminal",
               STEP_LIMIT="1")
    assert "expert terminal unfinished (rc 0)" in log and "gridtopix terminal" not in log

    first = _checkout(tmp_path / "first")
    # Six seconds (the env builds in about two) stop the run after its first chunk, as the
    # chunk's compile alone takes longer.
    log = _job(first, "expert:terminal", "gridtopix:terminal", STEP_LIMIT="6")
    assert "expert terminal unfinished (rc 0)" in log and "gridtopix terminal" not in log
    parts = sorted(glob.glob(os.path.join(first, "out", "pack-terminal-expert.tgz.part*")))
    assert parts and not os.path.exists(os.path.join(first, "out", "expert-terminal-policy.tgz"))
    with open(os.path.join(first, "out", "pack.tgz"), "wb") as f:
        for part in parts:
            with open(part, "rb") as p:
                f.write(p.read())
    with tarfile.open(os.path.join(first, "out", "pack.tgz")) as tar:
        names = tar.getnames()
    # Only the latest checkpoint, without the params' second copy.
    steps = {n.split("/")[2] for n in names if n.startswith("expert/checkpoints/")}
    assert steps == {"1"}
    assert any(n.startswith("expert/checkpoints/1/state/") for n in names)
    assert not any("/policy/" in n for n in names)

    second = _checkout(tmp_path / "second")
    os.makedirs(os.path.join(second, "carry"))
    for part in parts:
        shutil.copy(part, os.path.join(second, "carry"))
    log = _job(second, "expert:terminal")
    assert "unpacked pack-terminal-expert into runs/pointnav/test/terminal" in log
    assert "exported runs/pointnav/test/terminal/expert" in log
    with open(os.path.join(second, "runs", "pointnav", "test", "terminal", "expert",
                           "metrics.jsonl")) as f:
        records = [json.loads(line) for line in f if line.strip()]
    # The first chunk's record came in with the pack; the fresh machine wrote the rest.
    assert [r["chunk"] for r in records if r["kind"] == "train"] == list(range(20))
    _, summary = _results(second)
    assert set(summary["routines"]) == {"expert"}
