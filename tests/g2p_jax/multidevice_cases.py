"""Data-parallel cases, run by ``test_parallel.py`` in a subprocess whose CPU is split into 4
devices (``XLA_FLAGS=--xla_force_host_platform_device_count=4`` must be set before JAX starts,
so these cannot share the main test process). Not collected on their own (no ``test_`` prefix).
"""

import dataclasses
import functools
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.parallel import make_mesh, shard_seeds
from g2p_jax.ppo import PPOConfig
from g2p_jax.rollout import oracle_teacher
from g2p_jax.routines import TrainConfig, Trainer
from g2p_jax.runner import run, run_seeds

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


def test_seeds_split_over_devices_train_whole_runs_with_each_seeds_numbers(tmp_path):
    env = wrap_for_training(Toy(), REWARD)
    params = env.default_params
    cfgs = [dataclasses.replace(CASES["ppo"], seed=s) for s in range(4)]
    # shard_seeds puts one whole seed (its params, optimiser and envs) on each device.
    trainer = Trainer(cfgs[0], env)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs),
                           *[trainer.init(jax.random.PRNGKey(c.seed), params) for c in cfgs])
    split = shard_seeds(stacked, make_mesh(4))
    for leaf in (split.params["params"]["actor"]["kernel"], split.runner.carry):
        assert len(leaf.sharding.device_set) == 4
        assert [s.data.shape[0] for s in leaf.addressable_shards] == [1, 1, 1, 1]
    one = [str(tmp_path / f"one{c.seed}") for c in cfgs]
    four = [str(tmp_path / f"four{c.seed}") for c in cfgs]
    want = run_seeds(cfgs, env, params, one, progress=False)
    got = run_seeds(cfgs, env, params, four, progress=False, mesh=make_mesh(4))
    for w, g, d1, d4 in zip(want, got, one, four, strict=True):
        assert sorted(w) == sorted(g) == ["@100%"]
        for k in w["@100%"]:
            np.testing.assert_allclose(g["@100%"][k], w["@100%"][k], **TOL)
        chex.assert_trees_all_close(checkpoint.load_policy(d4).params,
                                    checkpoint.load_policy(d1).params, **TOL)
        r1, r4 = _records(d1), _records(d4)
        assert [r["chunk"] for r in r1] == [r["chunk"] for r in r4]
        for a, b in zip(r1, r4, strict=True):
            if a["kind"] == "train":
                assert b["seed_devices"] == 4 and "seed_devices" not in a
                np.testing.assert_allclose(b["value_loss"], a["value_loss"], **TOL)
                np.testing.assert_allclose(b["policy_loss"], a["policy_loss"], **TOL)
    with pytest.raises(ValueError, match="3 seeds do not split over 4 devices"):
        run_seeds(cfgs[:3], env, params, one[:3], progress=False, mesh=make_mesh(4))


def test_reproduce_splits_the_seeds_over_devices(tmp_path):
    from toy_task import toy_spec

    from g2p_jax.reproduce import group_mesh, reproduce

    spec, _ = toy_spec(scales={"test": ({"preset": "test", "length": 8},)},
                       groups={"main": ("grid_rl",), "paper": ("grid_rl", "student")})
    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    assert reproduce({"toy": spec}, "test", range(4), results, runs, progress=False,
                     together=True, devices=4) == 0
    out = tmp_path / "results/toy/test/len8/terminal"
    for name in ("grid_rl.seed3", "student.seed1"):
        with open(out / f"{name}.metrics.jsonl") as f:
            train = [json.loads(line) for line in f if '"train"' in line]
        assert train and all(r["seed_devices"] == 4 and r["seeds_together"] == 4 for r in train)
    # Three seeds over four devices: none divides them but one; six seeds over four: two.
    assert group_mesh([0, 1, 2], make_mesh(4)) is None
    assert group_mesh(list(range(6)), make_mesh(4)).shape == {"data": 2}
