"""Data parallelism: the multi-device cases run in a subprocess with the CPU split into 4
devices (see multidevice_cases.py); the one-device checks run here."""

import os
import subprocess
import sys

import jax
import pytest
from jax.sharding import PartitionSpec

from g2p_jax.parallel import check_divisible, make_mesh, state_shardings

HERE = os.path.dirname(os.path.abspath(__file__))


def _run_multidevice_cases(marks: str) -> None:
    """Runs the cases that ``marks`` (a pytest -m expression) selects on 4 CPU devices."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") +
                         " --xla_force_host_platform_device_count=4").strip()}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", marks,
         os.path.join(HERE, "multidevice_cases.py")],
        env=env, cwd=os.path.dirname(os.path.dirname(HERE)), capture_output=True, text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout


@pytest.mark.slow
def test_multidevice_cases_pass_on_four_cpu_devices():
    _run_multidevice_cases("not slow")


@pytest.mark.slow
def test_slow_multidevice_cases_pass_on_four_cpu_devices():
    # The subprocess's own addopts deselect slow cases; this selects them (two devices, A2C).
    _run_multidevice_cases("slow")


def test_one_device_mesh_and_clear_errors():
    mesh = make_mesh(1)
    assert mesh.shape == {"data": 1}
    check_divisible(7, mesh)  # anything divides over one device
    with pytest.raises(ValueError, match="asked for 0 devices"):
        make_mesh(0)
    with pytest.raises(ValueError, match=f"{jax.device_count()} are available"):
        make_mesh(jax.device_count() + 1)


def test_state_shardings_split_only_the_runner():
    from toy_env import REWARD, Toy

    from g2p_envs.core import wrap_for_training
    from g2p_jax.networks import NetConfig
    from g2p_jax.routines import TrainConfig, Trainer

    env = wrap_for_training(Toy(), REWARD)
    cfg = TrainConfig(routine="expert", total_steps=4 * 8 * 2, view="grid", num_envs=4,
                      rollout_len=8, num_chunks=2, eval_fracs=(1.0,),
                      net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",),
                                    hidden_size=8))
    state = Trainer(cfg, env, mesh=make_mesh(1)).init(jax.random.PRNGKey(0), env.default_params)
    specs = state_shardings(state, make_mesh(1))
    runner, rest = jax.tree.leaves(specs.runner), jax.tree.leaves(specs.replace(runner=None))
    assert runner and rest
    assert all(s.spec == PartitionSpec("data") for s in runner)
    assert all(s.spec == PartitionSpec() for s in rest)


MULTIHOST = r"""
import socket, sys
import jax
# One process of a (one-process) multi-host job, as on a cluster: initialise first.
with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=1,
                           process_id=0)
sys.path.insert(0, sys.argv[1])
from toy_env import REWARD, Toy
from g2p_envs.core import wrap_for_training
from g2p_jax.networks import NetConfig
from g2p_jax.parallel import make_mesh
from g2p_jax.routines import TrainConfig
from g2p_jax.runner import run
env = wrap_for_training(Toy(), REWARD)
cfg = TrainConfig(routine="expert", total_steps=8 * 8 * 2, view="grid", num_envs=8,
                  rollout_len=8, num_chunks=2, eval_fracs=(1.0,), shuffle_groups=4,
                  net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",),
                                hidden_size=8))
mesh = make_mesh()
out = run(cfg, env, env.default_params, sys.argv[2], progress=False, mesh=mesh)
print("processes", jax.process_count(), "devices", mesh.size, "success",
      out["@100%"]["success"])
"""


@pytest.mark.slow
def test_multihost_entry_point_runs_as_one_process(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") +
                         " --xla_force_host_platform_device_count=4").strip()}
    proc = subprocess.run([sys.executable, "-c", MULTIHOST, os.path.dirname(HERE),
                           str(tmp_path / "run")], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "processes 1 devices 4 success" in proc.stdout
