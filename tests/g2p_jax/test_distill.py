import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax.distill import ILConfig, cross_entropy, teacher_prob
from g2p_jax.networks import ActorCritic, NetConfig, init_params
from g2p_jax.rollout import oracle_teacher, policy_teacher
from g2p_jax.routines import TrainConfig, Trainer


def test_teacher_forcing_schedules():
    linear = ILConfig(schedule="dagger", decay="linear", anneal_frac=0.5)
    np.testing.assert_allclose([float(teacher_prob(linear, jnp.asarray(x)))
                                for x in (0.0, 0.25, 0.5, 0.9)], [1.0, 0.5, 0.0, 0.0])
    expo = ILConfig(schedule="dagger", decay="exponential", anneal_frac=1.0, exp_rate=0.01)
    np.testing.assert_allclose(float(teacher_prob(expo, jnp.asarray(0.5))), 0.1, rtol=1e-5)
    assert float(teacher_prob(ILConfig(schedule="teacher"), jnp.asarray(0.7))) == 1.0
    assert float(teacher_prob(ILConfig(schedule="student"), jnp.asarray(0.0))) == 0.0
    with pytest.raises(ValueError):
        ILConfig(schedule="sometimes")


def test_cross_entropy_is_minimised_by_the_target():
    target = jnp.array([[0.7, 0.2, 0.1]])
    best = cross_entropy(target, jnp.log(target))
    other = cross_entropy(target, jnp.log(jnp.array([[0.4, 0.4, 0.2]])))
    entropy = -(target * jnp.log(target)).sum()
    np.testing.assert_allclose(best, [entropy], rtol=1e-6)
    assert float(other[0]) > float(best[0])


def _il_config(routine="gridtopix", teacher="policy"):
    return TrainConfig(
        routine=routine, teacher=teacher, total_steps=32 * 16 * 40, view="pixels", num_envs=32,
        rollout_len=16,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("img",), hidden_size=32),
        num_chunks=10, eval_fracs=(0.1, 1.0), il=ILConfig(lr=3e-3),
    )


def test_distilling_a_fixed_network_teacher_reaches_high_agreement():
    env = wrap_for_training(Toy(), REWARD)
    params = env.default_params
    # A fixed (randomly initialised, never trained) grid-view network is the teacher; its
    # logits are scaled up so it has clear preferences to imitate.
    teacher_cfg = NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=8,
                            core="none")
    teacher_net = ActorCritic(teacher_cfg)
    spec = env.observation_spec("grid", params)
    teacher_params = init_params(teacher_net, jax.random.PRNGKey(42), spec)
    teacher_params = jax.tree_util.tree_map_with_path(
        lambda path, x: x * 300.0 if "actor" in jax.tree_util.keystr(path) else x,
        teacher_params,
    )
    teacher = policy_teacher(env, "grid", teacher_net, teacher_params)
    trainer = Trainer(_il_config(), env, teacher)
    state = trainer.init(jax.random.PRNGKey(0), params)
    for chunk in range(10):
        state, metrics = trainer.chunk(chunk)(state, params, teacher_params)
    assert float(metrics["agreement"]) > 0.95
    assert float(metrics["teacher_prob"]) == 0.0  # DAgger ended in student forcing


def test_distilling_the_oracle_teacher_imitates_it():
    env = wrap_for_training(Toy(), REWARD)
    params = env.default_params
    trainer = Trainer(_il_config(teacher="oracle"), env, oracle_teacher(env))
    state = trainer.init(jax.random.PRNGKey(1), params)
    for chunk in range(10):
        state, metrics = trainer.chunk(chunk)(state, params, None)
    assert float(metrics["success_sum"] / metrics["episodes"]) > 0.95


def test_routines_that_imitate_need_a_teacher():
    env = wrap_for_training(Toy(), REWARD)
    with pytest.raises(ValueError, match="needs a teacher"):
        Trainer(_il_config(), env)
