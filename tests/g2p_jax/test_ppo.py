import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig, gae, leads_to_success, ppo_batch
from g2p_jax.rollout import Transition
from g2p_jax.routines import TrainConfig, Trainer


def gae_oracle(reward, value, done, last_value, gamma, lam):
    """Textbook GAE written as an explicit backward loop."""
    T, n = reward.shape
    adv = np.zeros((T, n))
    for j in range(n):
        running = 0.0
        for t in reversed(range(T)):
            next_value = last_value[j] if t == T - 1 else value[t + 1, j]
            nd = 1.0 - float(done[t, j])
            delta = reward[t, j] + gamma * next_value * nd - value[t, j]
            running = delta + gamma * lam * nd * running
            adv[t, j] = running
    return adv


def test_gae_matches_an_explicit_loop():
    rng = np.random.default_rng(0)
    reward, value = rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    done = rng.random((9, 3)) < 0.3
    last = rng.normal(size=3)
    adv, ret = gae(jnp.asarray(reward), jnp.asarray(value), jnp.asarray(done), jnp.asarray(last),
                   0.99, 0.95)
    np.testing.assert_allclose(adv, gae_oracle(reward, value, done, last, 0.99, 0.95), atol=1e-5)
    np.testing.assert_allclose(ret, np.asarray(adv) + value, atol=1e-6)


def _toy_config(**kw):
    base = dict(
        routine="expert", total_steps=32 * 16 * 40, view="grid", num_envs=32, rollout_len=16,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=32),
        num_chunks=10, eval_fracs=(0.1, 1.0), ppo=PPOConfig(lr=3e-3, entropy_coef=0.0),
    )
    return TrainConfig(**{**base, **kw})


def test_ppo_learns_the_toy_task_and_compiles_once():
    env = wrap_for_training(Toy(), REWARD)
    params = env.default_params
    trainer = Trainer(_toy_config(), env)
    state = trainer.init(jax.random.PRNGKey(0), params)
    chunk = trainer.chunk(0)
    traced = chex.assert_max_traces(n=1)(lambda s, p: chunk(s, p, None))
    successes = []
    for _ in range(10):
        state, metrics = traced(state, params)
        successes.append(float(metrics["success_sum"] / metrics["episodes"]))
    # A uniform policy is right 25% of the time; PPO must get well beyond it.
    assert successes[0] < 0.5
    assert successes[-1] > 0.9
    assert int(state.update) == 40


def test_a2c_learns_the_toy_task():
    # A2C is PPO with one pass over one minibatch and no ratio clip; a feed-forward MLP
    # expert trained that way must learn the cue -> (cue + shift) % 4 mapping.
    env = wrap_for_training(Toy(), REWARD)
    params = env.default_params
    cfg = _toy_config(
        total_steps=32 * 16 * 40,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), mlp_layers=(32,),
                      core="none"),
        ppo=PPOConfig.a2c(lr=1e-2, entropy_coef=0.0),
    )
    trainer = Trainer(cfg, env)
    state = trainer.init(jax.random.PRNGKey(0), params)
    successes, clip_fracs = [], []
    for i in range(cfg.num_chunks):
        state, metrics = trainer.chunk(i)(state, params, None)
        successes.append(float(metrics["success_sum"] / metrics["episodes"]))
        clip_fracs.append(float(metrics["clip_frac"]))
    # Chance is 1 in 4 actions right.
    assert successes[0] < 0.5
    assert successes[-1] > 0.8
    assert max(clip_fracs) == 0.0  # the ratio clip never binds
    assert int(state.update) == 40



def test_reward_scale_scales_what_the_critic_learns_and_not_the_reported_returns():
    rng = np.random.default_rng(1)
    reward = rng.normal(size=(7, 4)).astype(np.float32)
    done = rng.random((7, 4)) < 0.3
    zeros = jnp.zeros((7, 4))
    tr = Transition(obs={}, start=jnp.asarray(done), action=zeros, log_prob=zeros, value=zeros,
                    reward=jnp.asarray(reward), done=jnp.asarray(done), target=zeros,
                    ep_done=jnp.asarray(done), ep_metrics={})
    _, adv, ret, imitate = ppo_batch(tr, jnp.zeros(4), PPOConfig(reward_scale=0.1, gamma=0.9))
    want = gae_oracle(0.1 * reward, np.zeros((7, 4)), done, np.zeros(4), 0.9, 0.95)
    np.testing.assert_allclose(adv, want, atol=1e-6)
    np.testing.assert_allclose(ret, want, atol=1e-6)  # zero values: returns = advantages
    assert imitate is None  # self-imitation is off by default
    # In a run: the same rollout under both scales reports the same episode returns.
    env = wrap_for_training(Toy(), REWARD)
    infos = []
    for scale in (1.0, 0.1):
        trainer = Trainer(_toy_config(ppo=PPOConfig(reward_scale=scale)), env)
        state = trainer.init(jax.random.PRNGKey(0), env.default_params)
        infos.append(trainer.collect("rl", state, env.default_params, None, 0, 10)[2])
    assert float(infos[0]["return_sum"]) > 0
    assert float(infos[0]["return_sum"]) == float(infos[1]["return_sum"])
    assert float(infos[0]["reward_mean"]) == float(infos[1]["reward_mean"])


def test_the_value_loss_is_clipped_only_with_clip_value():
    env = wrap_for_training(Toy(), REWARD)
    losses = {}
    for clip_value in (True, False):
        trainer = Trainer(_toy_config(ppo=PPOConfig(clip_value=clip_value)), env)
        state = trainer.init(jax.random.PRNGKey(0), env.default_params)
        _, (carry0, (tr, adv, ret, imitate)), _ = trainer.collect(
            "rl", state, env.default_params, None, 0, 10)
        # Old values 3 below the current ones: a clipped critic's error is taken at old + 0.1.
        shifted = tr._replace(value=tr.value - 3.0)
        loss = trainer.loss_fn("rl", clip=0.1)
        _, aux = loss(state.params, (carry0, (shifted, adv, ret, imitate)))
        losses[clip_value] = float(aux["value_loss"])
        # The loss re-reads the values the rollout stored (same params, same observations).
        value = np.asarray(tr.value)
        plain = 0.5 * np.mean((value - np.asarray(ret)) ** 2)
        clipped = 0.5 * np.mean(np.maximum((value - np.asarray(ret)) ** 2,
                                           (value - 2.9 - np.asarray(ret)) ** 2))
        np.testing.assert_allclose(losses[clip_value], clipped if clip_value else plain,
                                   rtol=1e-4)
    assert losses[True] > losses[False]


def leads_to_success_oracle(ep_done, success):
    """Per column, forward: a step is marked when the first episode end at or after it in
    the rollout is a success."""
    T, n = ep_done.shape
    mark = np.zeros((T, n), np.float32)
    for j in range(n):
        for t in range(T):
            ends = [u for u in range(t, T) if ep_done[u, j]]
            mark[t, j] = float(bool(ends) and success[ends[0], j] > 0.5)
    return mark


def test_leads_to_success_marks_the_steps_of_won_episodes_in_the_rollout():
    # Scripted: one column, episodes [0..2] won, [3..4] lost, [5..7] still running.
    done = np.array([0, 0, 1, 0, 1, 0, 0, 0], bool)[:, None]
    success = np.array([0, 0, 1, 0, 0, 0, 0, 0], np.float32)[:, None]
    got = np.asarray(leads_to_success(jnp.asarray(done), jnp.asarray(success)))
    np.testing.assert_array_equal(got[:, 0], [1, 1, 1, 0, 0, 0, 0, 0])
    rng = np.random.default_rng(3)
    for _ in range(5):
        done = rng.random((12, 5)) < 0.3
        success = (rng.random((12, 5)) < 0.5).astype(np.float32)
        got = np.asarray(leads_to_success(jnp.asarray(done), jnp.asarray(success)))
        np.testing.assert_array_equal(got, leads_to_success_oracle(done, success))


def test_self_imitation_adds_the_negative_log_prob_of_the_marked_steps():
    env = wrap_for_training(Toy(), REWARD)
    trainer = Trainer(_toy_config(ppo=PPOConfig(self_imitation_coef=2.0)), env)
    state = trainer.init(jax.random.PRNGKey(0), env.default_params)
    _, (carry0, (tr, adv, ret, imitate)), _ = trainer.collect(
        "rl", state, env.default_params, None, 0, 10)
    assert imitate.shape == tr.log_prob.shape
    assert 0.0 < float(imitate.mean()) < 1.0  # some steps lead to a success, not all
    with_term = trainer.loss_fn("rl", clip=0.1)(state.params, (carry0, (tr, adv, ret, imitate)))
    without = trainer.loss_fn("rl", clip=0.1)(state.params, (carry0, (tr, adv, ret, None)))
    want = -np.mean(np.asarray(imitate) * np.asarray(tr.log_prob))  # the rollout's log probs
    np.testing.assert_allclose(float(with_term[1]["self_imitation_loss"]), want, rtol=1e-4)
    np.testing.assert_allclose(float(with_term[0] - without[0]), 2.0 * want, rtol=1e-4)


def test_self_imitation_needs_a_success_metric():
    zeros = jnp.zeros((3, 2))
    tr = Transition(obs={}, start=zeros > 0, action=zeros, log_prob=zeros, value=zeros,
                    reward=zeros, done=zeros > 0, target=zeros, ep_done=zeros > 0,
                    ep_metrics={"return": zeros})
    with pytest.raises(ValueError, match="'success' metric"):
        ppo_batch(tr, jnp.zeros(2), PPOConfig(self_imitation_coef=1.0))
