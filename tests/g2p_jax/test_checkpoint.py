import json
import os
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.errors import CheckpointError
from g2p_jax.networks import NetConfig, init_params, make_policy
from g2p_jax.ppo import PPOConfig
from g2p_jax.rollout import Rows, env_view
from g2p_jax.routines import TrainConfig, Trainer
from g2p_jax.runner import run


def _config(**kw):
    base = dict(
        routine="expert", total_steps=16 * 8 * 12, view="grid", num_envs=16, rollout_len=8,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=16),
        num_chunks=6, eval_fracs=(0.5, 1.0), ppo=PPOConfig(lr=1e-3),
    )
    return TrainConfig(**{**base, **kw})


def test_round_trip_restores_every_leaf(tmp_path):
    env = wrap_for_training(Toy(), REWARD)
    trainer = Trainer(_config(), env)
    state = trainer.init(jax.random.PRNGKey(0), env.default_params)
    state, _ = trainer.chunk(0)(state, env.default_params, None)
    checkpoint.save(str(tmp_path), 1, state, state.params, {"net": _config().net.to_dict(),
                                                             "view": "grid"})
    target = trainer.init(jax.random.PRNGKey(5), env.default_params)
    restored, config, step = checkpoint.restore(str(tmp_path), target)
    assert step == 1 and config["view"] == "grid"
    chex.assert_trees_all_equal(restored, state)
    policy = checkpoint.load_policy(str(tmp_path))
    chex.assert_trees_all_close(policy.params, jax.device_get(state.params))
    assert policy.view == "grid" and policy.net == _config().net


def _train_records(out_dir):
    with open(f"{out_dir}/metrics.jsonl") as f:
        records = [json.loads(line) for line in f]
    drop = ("seconds", "steps_per_second")
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """One uninterrupted run of ``_config()``: (its run dir, its evaluations), the reference
    that the interrupted runs below must reproduce."""
    env = wrap_for_training(Toy(), REWARD)
    straight = str(tmp_path_factory.mktemp("straight"))
    return straight, run(_config(), env, env.default_params, straight, progress=False)


def test_interrupted_run_resumes_exactly(tmp_path, straight_run):
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config()
    straight, full = straight_run
    split = str(tmp_path / "split")
    # Stop after 2 chunks (as a crash or a time limit would), then resume in a new call.
    run(cfg, env, env.default_params, split, progress=False, max_chunks=2)
    assert checkpoint.latest_step(f"{split}/checkpoints") == 2
    resumed = run(cfg, env, env.default_params, split, progress=False)
    assert resumed == full
    a = checkpoint.load_policy(straight)
    b = checkpoint.load_policy(split)
    chex.assert_trees_all_equal(a.params, b.params)
    assert _train_records(straight) == _train_records(split)
    assert set(full) == {"@50%", "@100%"}


def test_time_limit_stops_after_a_chunk_and_the_run_resumes(tmp_path, straight_run):
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config()
    _, full = straight_run
    split = str(tmp_path / "split")
    # Any chunk outlasts a microsecond: the first call stops after its first chunk.
    partial = run(cfg, env, env.default_params, split, progress=False, time_limit_s=1e-6)
    assert checkpoint.latest_step(f"{split}/checkpoints") == 1 and partial == {}
    assert run(cfg, env, env.default_params, split, progress=False) == full


def test_resuming_with_another_config_is_refused(tmp_path):
    env = wrap_for_training(Toy(), REWARD)
    out = str(tmp_path / "run")
    run(_config(), env, env.default_params, out, progress=False, max_chunks=1)
    with pytest.raises(ValueError, match="another config"):
        run(_config(seed=9), env, env.default_params, out, progress=False)


def test_a_run_saved_before_a_config_field_existed_resumes(tmp_path, straight_run):
    """A checkpoint whose stored config lacks a later-added field (here NetConfig's
    compute_dtype) reads that field's default, so the run resumes rather than refusing."""
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config()
    _, full = straight_run
    split = str(tmp_path / "split")
    run(cfg, env, env.default_params, split, progress=False, max_chunks=2)
    meta = tmp_path / "split" / "checkpoints" / "2" / "config" / "metadata"
    stored = json.loads(meta.read_text())
    del stored["train"]["net"]["compute_dtype"]
    meta.write_text(json.dumps(stored))
    (meta.parent.parent / checkpoint.MANIFEST).unlink()  # such runs had no manifests either
    assert run(cfg, env, env.default_params, split, progress=False) == full


def _tree_bytes(directory):
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(directory)
               for f in fs)


def test_exported_policy_loads_as_the_run_does_without_its_train_state(tmp_path):
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config(total_steps=16 * 8 * 4, num_chunks=4)
    run_dir, out = str(tmp_path / "run"), str(tmp_path / "exported")
    run(cfg, env, env.default_params, run_dir, progress=False)
    checkpoint.main([run_dir, out])
    a, b = checkpoint.load_policy(run_dir), checkpoint.load_policy(out)
    chex.assert_trees_all_equal(a.params, b.params)
    assert (a.net, a.view, a.config) == (b.net, b.view, b.config)
    assert checkpoint.latest_step(f"{out}/checkpoints") == checkpoint.latest_step(
        f"{run_dir}/checkpoints") == 4
    assert os.listdir(f"{out}/checkpoints") == ["4"]
    assert "state" not in os.listdir(f"{out}/checkpoints/4")
    # The train state (params, Adam's moments, env states) is most of a checkpoint.
    assert _tree_bytes(out) < _tree_bytes(f"{run_dir}/checkpoints/4") / 2
    # An earlier step by name (the run keeps its last two), and a clear error where there is
    # nothing to export.
    assert checkpoint.export_policy(run_dir, str(tmp_path / "three"), step=3) == 3
    with pytest.raises(FileNotFoundError):
        checkpoint.export_policy(str(tmp_path / "empty"), str(tmp_path / "x"))


def test_load_policy_without_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        checkpoint.load_policy(str(tmp_path))


# --- checkpoints that heal -------------------------------------------------------------------
def _two_step_run(tmp_path):
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config(total_steps=16 * 8 * 4, num_chunks=4, eval_fracs=(1.0,))
    out = str(tmp_path / "run")
    run(cfg, env, env.default_params, out, progress=False)
    return out, f"{out}/checkpoints"


def _a_file(step_dir):
    return next(os.path.join(d, f) for d, _, fs in sorted(os.walk(step_dir)) for f in sorted(fs)
                if f != checkpoint.MANIFEST and os.path.getsize(os.path.join(d, f)) > 8)


def test_manifests_find_a_flipped_byte_and_a_truncated_file(tmp_path):
    _, ckpt = _two_step_run(tmp_path)
    checkpoint.verify(ckpt, 4)
    path = _a_file(f"{ckpt}/4")
    data = bytearray(open(path, "rb").read())
    data[3] ^= 1
    open(path, "wb").write(bytes(data))
    with pytest.raises(ValueError, match="does not match its checksum"):
        checkpoint.verify(ckpt, 4)
    open(path, "wb").write(bytes(data[:-1]))
    with pytest.raises(ValueError, match=f"has {len(data) - 1} bytes, not {len(data)}"):
        checkpoint.verify(ckpt, 4)


def test_a_policy_loads_from_the_newest_intact_step(tmp_path, capsys):
    out, ckpt = _two_step_run(tmp_path)
    want = checkpoint.load_policy(out, step=3)
    open(_a_file(f"{ckpt}/4"), "ab").write(b"x")
    got = checkpoint.load_policy(out)
    chex.assert_trees_all_equal(got.params, want.params)
    assert f"warning: policy checkpoint step 4 under {ckpt} cannot be read" in (
        capsys.readouterr().err)


def test_no_readable_step_is_one_error_naming_the_folder(tmp_path):
    out, ckpt = _two_step_run(tmp_path)
    for step in (3, 4):
        open(_a_file(f"{ckpt}/{step}"), "ab").write(b"x")
    with pytest.raises(CheckpointError, match=f"no policy checkpoint under {ckpt} can be read "
                       r"\(steps 4, 3\); delete " + out):
        checkpoint.load_policy(out)


def test_a_run_resumes_past_a_broken_latest_step_and_sets_it_aside(tmp_path, capsys):
    env = wrap_for_training(Toy(), REWARD)
    cfg = _config(total_steps=16 * 8 * 4, num_chunks=4, eval_fracs=(1.0,))
    straight, split = str(tmp_path / "straight"), str(tmp_path / "split")
    full = run(cfg, env, env.default_params, straight, progress=False)
    run(cfg, env, env.default_params, split, progress=False, max_chunks=3)
    open(_a_file(f"{split}/checkpoints/3"), "ab").write(b"x")
    assert run(cfg, env, env.default_params, split, progress=False) == full
    err = capsys.readouterr().err
    assert "checkpoint step 3 under" in err and "resuming from step 2" in err
    assert os.listdir(f"{split}/checkpoints.broken")[0].startswith("3.at-")
    assert _train_records(straight) == _train_records(split)


# --- using a trained policy from Python ------------------------------------------------------
@pytest.mark.parametrize("joint", [False, True])
def test_act_takes_the_envs_observations_and_gives_its_actions(joint):
    env = Toy(num_agents=2)
    params = env.default_params
    net = NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=16,
                    joint=joint)
    network = make_policy(net)
    weights = init_params(network, jax.random.PRNGKey(0), env.observation_spec("grid", params))
    policy = checkpoint.LoadedPolicy(net=net, params=weights, view="grid", config={})
    states = jax.vmap(lambda k: env.reset(k, params)[0])(jax.random.split(
        jax.random.PRNGKey(1), 5))
    obs = env_view(env, "grid", states, params)
    start = jnp.ones(5, bool)

    carry = policy.initial_carry(5, env.num_agents)
    actions, carry = policy.act(obs, carry, start, jax.random.PRNGKey(2))
    assert actions.shape == (5, 2) and actions.dtype == jnp.int32
    assert ((0 <= actions) & (actions < 4)).all()
    # The deterministic actions are the modes of the policy's own rows.
    rows = Rows(2, joint)
    _, pi, _ = policy.apply(rows.obs(obs), policy.initial_carry(5, 2), rows.start(start))
    mode, _ = policy.act(obs, policy.initial_carry(5, 2), start, None, deterministic=True)
    assert (mode == rows.env_action(pi.mode())).all()


_SAVE_ON_TWO_DEVICES = """
import sys
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from g2p_jax import checkpoint
assert len(jax.devices()) == 2
mesh = Mesh(np.array(jax.devices()), ("batch",))
params = {"w": jax.device_put(jnp.arange(8.0).reshape(2, 4), NamedSharding(mesh, PartitionSpec()))}
checkpoint.save(sys.argv[1], 3, params, params, {"net": {}, "view": "grid"})
"""


def test_a_policy_saved_on_another_device_topology_loads_here(tmp_path):
    # A teacher trained on a 2-device CPU mesh is read by a 1-device process (as a CPU
    # teacher is read on one GPU): restoring with the saved shardings would refuse it.
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    subprocess.run([sys.executable, "-c", _SAVE_ON_TWO_DEVICES, str(tmp_path)], env=env,
                   check=True, capture_output=True)
    assert len(jax.devices()) == 1
    step, restored = checkpoint._restore_policy(str(tmp_path), None)
    assert step == 3
    np.testing.assert_array_equal(restored["policy"]["w"], np.arange(8.0).reshape(2, 4))
    out = str(tmp_path / "exported")
    assert checkpoint.export_policy(str(tmp_path), out) == 3
    np.testing.assert_array_equal(checkpoint._restore_policy(out, None)[1]["policy"]["w"],
                                  np.arange(8.0).reshape(2, 4))
