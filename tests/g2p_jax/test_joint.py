"""Joint policies over two agents' actions: the distribution against a brute-force oracle, a
mixture of marginals that learns a coordination task a product of marginals cannot (GRU and
LSTM cores), the GridToPix distillation of such a joint teacher, and ``jit(vmap(train))`` over
seeds against separate runs."""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coordination_env import REWARD, Coordination

from g2p_envs.core import wrap_for_training
from g2p_envs.testing import check_env
from g2p_jax.distill import ILConfig
from g2p_jax.evaluate import make_evaluate, summarize
from g2p_jax.networks import JointActorCritic, JointCategorical, NetConfig, init_params
from g2p_jax.ppo import PPOConfig
from g2p_jax.rollout import oracle_teacher, policy_teacher
from g2p_jax.routines import TrainConfig, Trainer, make_train

K = 3  # actions per agent: 3 of the 9 joint actions are valid for a given shift
# A strong entropy bonus: a mixture can keep its entropy (log 3, spread over the valid pairs)
# and still be valid everywhere; a product of marginals cannot have both.
ENTROPY = 0.3


def _env():
    return wrap_for_training(Coordination(K, length=4), REWARD)


def _net(components, core="gru", view="grid"):
    key = "vec" if view == "grid" else "img"
    return NetConfig(encoder="mlp", num_actions=K, vector_keys=(key,), mlp_layers=(32,),
                     hidden_size=32, core=core, joint=True, mixture_components=components)


def _config(net, routine="expert", view="grid", updates=150, teacher="policy", chunks=10):
    return TrainConfig(
        routine=routine, teacher=teacher, total_steps=updates * 32 * 8, view=view, net=net,
        num_envs=32, rollout_len=8, num_chunks=chunks, eval_fracs=(1.0,),
        ppo=PPOConfig(lr=3e-3, entropy_coef=ENTROPY, num_minibatches=2, linear_decay=False),
        il=ILConfig(lr=3e-3, num_epochs=4),
    )


def _train(cfg, teacher=None, seed=0):
    env = _env()
    params = env.default_params
    trainer = Trainer(cfg, env, teacher)
    state = trainer.init(jax.random.PRNGKey(seed), params)
    teacher_params = None if teacher is None else teacher.params
    for chunk in range(cfg.num_chunks):
        state, metrics = trainer.chunk(chunk)(state, params, teacher_params)
    evaluate = jax.jit(make_evaluate(env, cfg.view, trainer.network))
    return trainer, state, metrics, summarize(evaluate(state.params, params,
                                                       jax.random.PRNGKey(5)))


@functools.cache
def _trained(components, core):
    return _train(_config(_net(components, core)))


def test_the_coordination_task_keeps_the_env_contract():
    task = Coordination(K, length=4)
    check_env(task, task.default_params)


def test_joint_categorical_matches_a_brute_force_oracle():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(2, K * K)).astype(np.float32)
    pi = JointCategorical(2, K, logits=jnp.asarray(logits))
    probs = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    actions = jnp.asarray([[[a, b] for a in range(K) for b in range(K)]] * 2)  # [2, 9, 2]
    lp = jax.vmap(pi.log_prob, in_axes=1, out_axes=1)(actions)
    np.testing.assert_allclose(np.exp(lp), probs, rtol=1e-5)  # agent 0 most significant
    np.testing.assert_allclose(pi.entropy(), -(probs * np.log(probs)).sum(-1), rtol=1e-5)
    grid = probs.reshape(2, K, K)
    np.testing.assert_allclose(pi.marginals(), np.stack([grid.sum(2), grid.sum(1)], 1),
                               rtol=1e-5)
    samples = pi.sample(seed=jax.random.PRNGKey(0), sample_shape=20000)  # [20000, 2, 2]
    chex.assert_shape(samples, (20000, 2, 2))
    counts = np.zeros((2, K * K))
    for row in range(2):
        idx = np.asarray(samples[:, row, 0] * K + samples[:, row, 1])
        counts[row] = np.bincount(idx, minlength=K * K) / 20000
    np.testing.assert_allclose(counts, probs, atol=0.015)
    np.testing.assert_array_equal(pi.mode(), np.stack(np.divmod(probs.argmax(-1), K), -1))


def test_one_mixture_component_is_a_product_of_marginals():
    env = _env()
    params = env.default_params
    net = JointActorCritic(_net(1))
    weights = init_params(net, jax.random.PRNGKey(3), env.observation_spec("grid", params))
    # Bigger actor weights than the init's, so the marginals are far from uniform.
    weights = jax.tree_util.tree_map_with_path(
        lambda path, x: x * 3000.0 if "components" in jax.tree_util.keystr(path) else x, weights)
    state, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), 4),
                                                        params)
    obs = jax.vmap(env.view, in_axes=(None, 0, None))("grid", state, params)
    _, pi, value = net.apply(weights, obs, net.initial_carry(4, 2), jnp.ones((4,), bool))
    chex.assert_shape(value, (4, 2))
    joint = np.asarray(pi.flat.probs).reshape(4, K, K)
    m = np.asarray(pi.marginals())
    np.testing.assert_allclose(joint, m[:, 0, :, None] * m[:, 1, None, :], atol=1e-6)
    assert joint.max() > 0.3  # far from uniform (1/9), so the check is not trivial


def _component_kernel(weights):
    found = [x for path, x in jax.tree_util.tree_leaves_with_path(weights)
             if "components" in jax.tree_util.keystr(path)
             and "kernel" in jax.tree_util.keystr(path)]
    assert len(found) == 1
    return np.asarray(found[0])


def test_the_component_init_scale_is_the_gain_of_the_component_logits_init():
    env = _env()
    spec = env.observation_spec("grid", env.default_params)
    kernels = {}
    for scale in (0.01, 1.0):
        net = JointActorCritic(dataclasses.replace(_net(K), component_init_scale=scale))
        kernels[scale] = _component_kernel(init_params(net, jax.random.PRNGKey(3), spec))
    # The same orthogonal matrix times the gain: a hundred times further apart at 1.0.
    np.testing.assert_allclose(kernels[1.0], 100.0 * kernels[0.01], rtol=1e-5, atol=1e-7)
    assert np.abs(kernels[1.0]).max() > 0.1
    with pytest.raises(ValueError, match="component_init_scale must be > 0"):
        dataclasses.replace(_net(K), component_init_scale=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("core", ["gru", "lstm"])
def test_a_mixture_of_marginals_learns_the_coordination_a_product_cannot(core):
    _, _, metrics, mixture = _trained(K, core)
    _, _, _, product = _trained(1, core)
    # Sampled actions on the 128 fixed evaluation episodes; chance is 1/3.
    assert mixture["success"] > 0.85, mixture
    assert mixture["success"] - product["success"] > 0.25, (mixture, product)
    # It stays spread over the valid pairs: the joint entropy is well above zero.
    assert float(metrics["entropy"]) > 0.8


@pytest.mark.slow  # a learning run; test_distill.py's per-agent distillation runs in CI
def test_gridtopix_distills_a_joint_teacher_into_a_pixel_student():
    teacher_trainer, teacher_state, _, teacher_eval = _trained(K, "gru")
    env = _env()
    teacher = policy_teacher(env, "grid", teacher_trainer.network, teacher_state.params)
    cfg = _config(_net(K, view="pixels"), routine="gridtopix", view="pixels", updates=100)
    trainer, state, metrics, student = _train(cfg, teacher=teacher, seed=1)
    assert float(metrics["teacher_prob"]) == 0.0  # DAgger ended in student forcing
    assert student["success"] > teacher_eval["success"] - 0.1, (student, teacher_eval)
    # The student's joint distribution is the teacher's: the cross-entropy is near the
    # teacher's own entropy (> 0.8 here) and the joint actions are spread, not collapsed.
    assert float(metrics["il_loss"]) < float(metrics["entropy"]) + 0.1
    assert float(metrics["entropy"]) > 0.8


def test_the_oracle_teaches_a_joint_student_as_a_joint_teacher_only():
    env = _env()
    cfg = _config(_net(K, view="pixels"), routine="gridtopix", view="pixels",
                  teacher="oracle")
    with pytest.raises(ValueError, match="per-agent teacher cannot teach a joint student"):
        Trainer(cfg, env, oracle_teacher(env))
    # As a joint teacher its one-hot target is the encoded pair (0, c): index c.
    teacher = oracle_teacher(env, joint=True)
    params = env.default_params
    state, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(2), 8),
                                                        params)
    _, pi = teacher.act((None, params), state, teacher.initial_carry(8, 2), jnp.ones((8,), bool))
    shift = np.asarray(env.unwrap_state(state).shift)
    np.testing.assert_array_equal(np.asarray(pi.flat.probs).argmax(-1), shift)
    np.testing.assert_array_equal(pi.mode(), np.stack([np.zeros(8, int), shift], -1))
    Trainer(cfg, env, teacher)  # accepted


@pytest.mark.slow  # test_seeds.py pins seeds vmapped against seeds alone in CI
def test_jit_vmap_train_over_seeds_equals_separate_runs():
    env = _env()
    # Two chunks of 8 updates: the whole run is one traced program (chunks unrolled).
    cfg = _config(_net(K), updates=16, chunks=2)
    train = make_train(cfg, env, env.default_params)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))
    together_state, together = jax.jit(jax.vmap(train))(keys)
    single = jax.jit(train)
    # vmap batches the matmuls, which may sum in another order: equal up to float rounding,
    # which 16 updates of Adam grow to about 1e-5 in the params.
    for seed in range(3):
        state, metrics = single(keys[seed])
        for chunk, (a, b) in enumerate(zip(metrics, together, strict=True)):
            for name in a:
                np.testing.assert_allclose(b[name][seed], a[name], rtol=1e-4, atol=1e-5,
                                           err_msg=f"seed {seed} chunk {chunk} {name}")
        chex.assert_trees_all_close(jax.tree.map(lambda x, s=seed: x[s], together_state.params),
                                    state.params, rtol=1e-3, atol=1e-4)
