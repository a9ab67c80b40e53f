"""Data-parallel cases, run by ``test_parallel.py`` in a subprocess whose CPU is split into 4
devices (``XLA_FLAGS=--xla_force_host_platform_device_count=4`` must be set before JAX starts,
so these cannot share the main test process). Not collected on their own (no ``test_`` prefix).
"""

import functools
import json

import chex
import jax
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.parallel import make_mesh
from g2p_jax.ppo import PPOConfig
from g2p_jax.rollout import oracle_teacher
from g2p_jax.routines import TrainConfig, Trainer
from g2p_jax.runner import run

# Partitioned reductions sum in another order than one device does.
TOL = dict(rtol=2e-4, atol=2e-5)

MLP = NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=16)
CNN = NetConfig(encoder="grid_cnn", num_actions=4, image_key="img", conv_widths=(4, 4, 4, 4),
                feature_size=16, hidden_size=16)


def config(routine, net, view, **kw):
    base = dict(routine=routine, total_steps=16 * 8 * 2 * 4, view=view, num_envs=16,
                rollout_len=8, net=net, num_chunks=4, eval_fracs=(1.0,),
                ppo=PPOConfig(lr=1e-3), il=ILConfig(lr=3e-3), shuffle_groups=4)
    return TrainConfig(**{**base, **kw})


CASES = {
    "ppo": config("expert", MLP, "grid"),
    # One shuffle group: minibatches gather across devices, the numbers are still the same.
    "ppo_one_group": config("expert", MLP, "grid", shuffle_groups=1),
    "a2c": config("expert", MLP, "grid", ppo=PPOConfig.a2c(lr=1e-3)),
    "distill_cnn": config("gridtopix", CNN, "pixels", teacher="oracle"),
    "il_then_ppo_cnn": config("gridtopix_then_directpix", CNN, "pixels"),
}


def train_chunks(cfg, devices, chunks=2):
    env = wrap_for_training(Toy(), REWARD)
    # The toy's oracle stands in for a network teacher (the IL code path is the same).
    teacher = oracle_teacher(env) if cfg.routine != "expert" else None
    mesh = make_mesh(devices)
    trainer = Trainer(cfg, env, teacher, mesh=mesh)
    params = trainer.replicate(env.default_params)
    state = trainer.init(jax.random.PRNGKey(0), params)
    history = []
    for chunk in range(chunks):
        state = trainer.enter_phase(state, chunk)
        state, metrics = trainer.chunk(chunk)(state, params, None)
        history.append(jax.device_get(metrics))
    return trainer, state, history


def test_four_devices_are_available():
    assert jax.device_count() == 4, "run with --xla_force_host_platform_device_count=4"


CHUNKS = {"il_then_ppo_cnn": 4}  # through the IL -> RL switch; the other cases train 2 chunks


@functools.cache
def one_device_run(name):
    """The one-device reference of a case, shared by its 2- and 4-device comparisons."""
    _, state, hist = train_chunks(CASES[name], 1, CHUNKS.get(name, 2))
    return jax.device_get(state.params), hist


# Two devices take the same code path as four, with larger shards, and cost another compile
# per case, so they are in the slow set. So are three cases whose reductions the default ones
# share: A2C differs from PPO only in its loss, one shuffle group only in where minibatches
# are gathered, and distillation alone is the first half of il_then_ppo_cnn.
SLOW_CASES = ("a2c", "ppo_one_group", "distill_cnn")


@pytest.mark.parametrize("devices", [4, pytest.param(2, marks=pytest.mark.slow)])
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_CASES
                                  else n for n in sorted(CASES)])
def test_more_devices_agree_with_one(name, devices):
    ref_params, ref_hist = one_device_run(name)
    _, state, hist = train_chunks(CASES[name], devices, CHUNKS.get(name, 2))
    # The environment batch is really split: each device holds a quarter (a half) of it.
    carry = state.runner.carry
    assert len(carry.sharding.device_set) == devices
    assert carry.addressable_shards[0].data.shape[0] == carry.shape[0] // devices
    assert len(state.params["params"]["actor"]["kernel"].sharding.device_set) == devices
    chex.assert_trees_all_close(jax.device_get(state.params), ref_params, **TOL)
    for got, want in zip(hist, ref_hist, strict=True):
        losses = {k: v for k, v in want.items() if "loss" in k or k == "agreement"}
        assert losses, want.keys()
        for k, v in losses.items():
            np.testing.assert_allclose(got[k], v, **TOL, err_msg=f"{name} {devices} {k}")


def _records(out_dir):
    with open(f"{out_dir}/metrics.jsonl") as f:
        rows = [json.loads(line) for line in f]
    return [{k: v for k, v in r.items() if k not in ("seconds", "steps_per_second")}
            for r in rows]


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """One uninterrupted one-device run of the "ppo" case: (its run dir, its evaluations)."""
    env = wrap_for_training(Toy(), REWARD)
    straight = str(tmp_path_factory.mktemp("straight"))
    return straight, run(CASES["ppo"], env, env.default_params, straight, progress=False)


@pytest.mark.parametrize("first,second", [pytest.param(4, 1, marks=pytest.mark.slow), (1, 4)])
def test_checkpoints_resume_on_another_device_count(tmp_path, straight_run, first, second):
    env = wrap_for_training(Toy(), REWARD)
    cfg = CASES["ppo"]
    straight, full = straight_run
    split = str(tmp_path / "split")
    run(cfg, env, env.default_params, split, progress=False, max_chunks=2,
        mesh=make_mesh(first))
    resumed = run(cfg, env, env.default_params, split, progress=False, mesh=make_mesh(second))
    a, b = checkpoint.load_policy(straight), checkpoint.load_policy(split)
    chex.assert_trees_all_close(a.params, b.params, **TOL)
    assert set(resumed) == set(full) == {"@100%"}
    np.testing.assert_allclose(resumed["@100%"]["success"], full["@100%"]["success"], atol=0.05)
    assert [r["chunk"] for r in _records(split)] == [r["chunk"] for r in _records(straight)]


def test_batch_that_does_not_divide_is_refused():
    env = wrap_for_training(Toy(), REWARD)
    with pytest.raises(ValueError, match="num_envs=6 does not divide across 4 devices"):
        Trainer(config("expert", MLP, "grid", num_envs=6, total_steps=6 * 8 * 4), env,
                mesh=make_mesh(4))
    with pytest.raises(ValueError, match="asked for 5 devices"):
        make_mesh(5)
