"""Seeds trained together (``run_seeds``: one ``jit(vmap(chunk))`` over stacked states) give
each seed the run it gets alone, in the same files, and resume like single runs."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.errors import CheckpointError, ConfigMismatchError
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.runner import run, run_seeds


def _config(seed=0, **kw):
    return TrainConfig(
        routine="expert", total_steps=16 * 8 * 2 * 3, view="grid", num_envs=16, rollout_len=8,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=16),
        num_chunks=3, eval_fracs=(1 / 3, 1.0), ppo=PPOConfig(lr=1e-3), seed=seed, **kw)


def _records(path):
    with open(f"{path}/metrics.jsonl") as f:
        return [json.loads(line) for line in f]


def _params(path):
    return checkpoint.load_policy(path).params


@pytest.fixture(scope="module")
def env():
    return wrap_for_training(Toy(), REWARD)


@pytest.fixture(scope="module")
def alone(env, tmp_path_factory):
    """Seeds 3 and 5, each trained alone by ``run``."""
    root = tmp_path_factory.mktemp("alone")
    out = {}
    for seed in (3, 5):
        path = str(root / f"seed{seed}")
        out[seed] = (run(_config(seed), env, env.default_params, path, progress=False), path)
    return out


def test_seeds_together_match_each_seed_alone(env, alone, tmp_path):
    dirs = [str(tmp_path / "s3"), str(tmp_path / "s5")]
    results = run_seeds([_config(3), _config(5)], env, env.default_params, dirs, progress=False)
    for seed, path, got in zip((3, 5), dirs, results, strict=True):
        want, want_path = alone[seed]
        assert sorted(got) == sorted(want) == ["@100%", "@33%"]
        for label in want:
            for k in want[label]:
                np.testing.assert_allclose(got[label][k], want[label][k], rtol=1e-4, atol=1e-5)
        a, b = _records(path), _records(want_path)
        assert [(r["kind"], r["chunk"]) for r in a] == [(r["kind"], r["chunk"]) for r in b]
        assert all(r["seeds_together"] == 2 for r in a if r["kind"] == "train")
        last_a, last_b = ([r for r in x if r["kind"] == "train"][-1] for x in (a, b))
        np.testing.assert_allclose(last_a["train_return"], last_b["train_return"], rtol=1e-4)
        for x, y in zip(jax.tree.leaves(_params(path)), jax.tree.leaves(_params(want_path)),
                        strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    # The seeds' own runs differ: each seed got its own key.
    p3, p5 = (jax.tree.leaves(_params(d))[0] for d in dirs)
    assert not np.allclose(p3, p5)


def test_interrupted_seeds_resume_exactly_and_one_ahead_is_rewound(env, alone, tmp_path):
    dirs = [str(tmp_path / "s3"), str(tmp_path / "s5")]
    cfgs = [_config(3), _config(5)]
    run_seeds(cfgs, env, env.default_params, dirs, progress=False, max_chunks=1)
    # Seed 5 gets one chunk further alone (as if a crash fell between the two seeds' saves).
    run(cfgs[1], env, env.default_params, dirs[1], progress=False, max_chunks=1)
    assert checkpoint.latest_step(f"{dirs[1]}/checkpoints") == 2
    resumed = run_seeds(cfgs, env, env.default_params, dirs, progress=False)
    # Each ends where its uninterrupted run alone ends.
    for seed, got in zip((3, 5), resumed, strict=True):
        want = alone[seed][0]
        for k in want["@100%"]:
            np.testing.assert_allclose(got["@100%"][k], want["@100%"][k], rtol=1e-4, atol=1e-5)
    assert [r["chunk"] for r in _records(dirs[1]) if r["kind"] == "train"] == [0, 1, 2]


def test_seeds_too_far_apart_or_of_other_configs_are_refused(env, tmp_path):
    dirs = [str(tmp_path / "s0"), str(tmp_path / "s1")]
    run(_config(0), env, env.default_params, dirs[0], progress=False, max_chunks=2)
    with pytest.raises(CheckpointError, match="seed 1 has no checkpoint while seed 0 is at "
                       "chunk 2: resume the seeds apart"):
        run_seeds([_config(0), _config(1)], env, env.default_params, dirs, progress=False)
    with pytest.raises(ValueError, match=r"seed 1's config differs from seed 0's in more than "
                       r"the seed \(num_envs: 16 -> 8"):
        run_seeds([_config(0), dataclasses.replace(_config(1), num_envs=8)], env,
                  env.default_params, dirs, progress=False)
    with pytest.raises(ValueError, match=r"seeds \[1, 1\] repeat"):
        run_seeds([_config(1), _config(1)], env, env.default_params, dirs, progress=False)
    other = dataclasses.replace(_config(0), ppo=PPOConfig(lr=3e-4))
    with pytest.raises(ConfigMismatchError, match="ppo.lr: 0.001 -> 0.0003"):
        run_seeds([other, dataclasses.replace(other, seed=1)], env, env.default_params,
                  [dirs[0], str(tmp_path / "s9")], progress=False)
