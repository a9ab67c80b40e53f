"""cordial-sync's SYNC pieces: talk-and-reply communication, cell embeddings, the CORDIAL
loss and the coordination scores of evaluations, against brute-force computations; and on the
coordination task, a SYNC policy that learns it and CORDIAL alone teaching coordination."""

import itertools

import distrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coordination_env import Coordination

from g2p_envs.core import RewardStructure, wrap_for_training
from g2p_jax.evaluate import coordination_scores, make_evaluate, summarize
from g2p_jax.networks import (
    CellEmbedding,
    JointCategorical,
    NetConfig,
    _Speaker,
    init_params,
    initial_carry,
    make_policy,
)
from g2p_jax.ppo import PPOConfig, cordial_loss
from g2p_jax.rollout import Rows, init_runner, rollout
from g2p_jax.routines import TrainConfig, Trainer

K = 3


def test_cell_embedding_is_the_mean_of_the_set_channels_embeddings():
    rng = np.random.default_rng(0)
    cells = (rng.random((2, 5, 5, 9)) < 0.3).astype(np.uint8)
    module = CellEmbedding(8)
    params = module.init(jax.random.PRNGKey(0), jnp.asarray(cells))
    table = np.asarray(params["params"]["embedding"])
    got = np.asarray(module.apply(params, jnp.asarray(cells)))
    for idx in itertools.product(range(2), range(5), range(5)):
        on = np.flatnonzero(cells[idx])
        want = table[on].mean(0) if len(on) else np.zeros(8)
        np.testing.assert_allclose(got[idx], want, rtol=1e-5, atol=1e-6)


def test_talk_reply_agents_hear_each_other_and_only_each_other():
    h = jax.random.normal(jax.random.PRNGKey(0), (4, 2, 6))
    speaker = _Speaker(2, 3)
    params = speaker.init(jax.random.PRNGKey(1), h)
    out, said = speaker.apply(params, h, return_messages=True)
    assert out.shape == h.shape and said.shape == (4, 2, 3)
    # Agent 0's new state depends on agent 1's state (what it hears) and vice versa...
    d = jax.jacobian(lambda x: speaker.apply(params, x))(h)  # [4, 2, 6, 4, 2, 6]
    assert np.abs(np.asarray(d[0, 0, :, 0, 1])).max() > 0
    assert np.abs(np.asarray(d[0, 1, :, 0, 0])).max() > 0
    # ...and never on another environment's.
    assert np.abs(np.asarray(d[0, :, :, 1:])).max() == 0
    # A message is a soft choice of symbols: a convex mix of the symbol embeddings.
    table = np.asarray(params["params"]["symbols"])
    w = np.linalg.lstsq(table.T, np.asarray(said).reshape(-1, 3).T, rcond=None)[0]
    np.testing.assert_allclose(w.sum(0), 1.0, atol=1e-5)
    assert (w > -1e-5).all()


def test_cordial_loss_matches_a_brute_force_sum():
    rng = np.random.default_rng(1)
    logits = rng.normal(size=(3, 4, 9))
    log_p = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    coord = rng.integers(-1, 3, size=(3, 4, 9))
    coord[0, 0] = -1  # a row with neither kind: contributes 0
    want = []
    for i, j in itertools.product(range(3), range(4)):
        zero = [log_p[i, j, a] for a in range(9) if coord[i, j, a] == 0]
        pos = [log_p[i, j, a] for a in range(9) if coord[i, j, a] > 0]
        want.append(-0.5 * ((np.mean(zero) if zero else 0.0) + (np.mean(pos) if pos else 0.0)))
    got = cordial_loss(jnp.asarray(log_p, jnp.float32), jnp.asarray(coord))
    assert float(got) == pytest.approx(np.mean(want), rel=1e-5)


def test_coordination_scores_match_brute_force_sums():
    env = wrap_for_training(Coordination(K, length=4), RewardStructure())
    params = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(0), 5)
    state, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    shifts = np.asarray(env.unwrap_state(state).shift)
    rng = np.random.default_rng(2)
    joint = rng.dirichlet(np.ones(K * K), size=5)
    scores = coordination_scores(env, state, params,
                                 JointCategorical(2, K, probs=jnp.asarray(joint, jnp.float32)),
                                 Rows(2, joint=True))
    marg = rng.dirichlet(np.ones(K), size=(5, 2))
    per_agent = coordination_scores(
        env, state, params, distrax.Categorical(probs=jnp.asarray(marg.reshape(10, K))),
        Rows(2))
    for b in range(5):
        p = joint[b].reshape(K, K)
        m0, m1 = p.sum(1), p.sum(0)
        invalid = sum(p[x, y] for x in range(K) for y in range(K) if y != (x + shifts[b]) % K)
        tvd = 0.5 * sum(abs(p[x, y] - m0[x] * m1[y]) for x in range(K) for y in range(K))
        assert float(scores["invalid_mass"][b]) == pytest.approx(invalid, rel=1e-5)
        assert float(scores["tvd"][b]) == pytest.approx(tvd, rel=1e-4, abs=1e-6)
        q = np.outer(marg[b, 0], marg[b, 1])
        invalid = sum(q[x, y] for x in range(K) for y in range(K) if y != (x + shifts[b]) % K)
        assert float(per_agent["invalid_mass"][b]) == pytest.approx(invalid, rel=1e-5)
        assert float(per_agent["tvd"][b]) == pytest.approx(0.0, abs=1e-6)


def _net(components, comm="talk_reply"):
    return NetConfig(encoder="mlp", num_actions=K, vector_keys=("vec",), mlp_layers=(32,),
                     hidden_size=32, core="lstm", joint=True, mixture_components=components,
                     comm=comm)


def test_rollouts_record_the_coordination_types_of_the_states_they_visit():
    env = wrap_for_training(Coordination(K, length=4), RewardStructure())
    params = env.default_params
    net = make_policy(_net(K))
    net_params = init_params(net, jax.random.PRNGKey(0), env.observation_spec("grid", params))
    runner = init_runner(env, params, jax.random.PRNGKey(1), 6, initial_carry(net, 6, 2))
    _, tr = rollout(env, params, "grid", net.apply, net_params, runner, jax.random.PRNGKey(2), 5,
                    rows=Rows(2, joint=True), coordination=True)
    assert tr.coord.shape == (5, 6, K * K) and tr.coord.dtype == jnp.int8
    # The first step's types are those of the initial states.
    want = jax.vmap(env.coordination, in_axes=(0, None))(runner.env_state, params)
    np.testing.assert_array_equal(np.asarray(tr.coord[0]), np.asarray(want))
    with pytest.raises(ValueError, match="coordination types are recorded for a joint policy"):
        rollout(env, params, "grid", net.apply, net_params, runner, jax.random.PRNGKey(2), 5,
                rows=Rows(2), coordination=True)


def _train(net, reward, ppo, updates):
    env = wrap_for_training(Coordination(K, length=4), reward)
    params = env.default_params
    cfg = TrainConfig(routine="expert", total_steps=updates * 32 * 8, view="grid", net=net,
                      num_envs=32, rollout_len=8, num_chunks=10, eval_fracs=(1.0,), ppo=ppo)
    trainer = Trainer(cfg, env)
    state = trainer.init(jax.random.PRNGKey(0), params)
    before = summarize(jax.jit(make_evaluate(env, "grid", trainer.network))(
        state.params, params, jax.random.PRNGKey(5)))
    for chunk in range(cfg.num_chunks):
        state, metrics = trainer.chunk(chunk)(state, params, None)
    after = summarize(jax.jit(make_evaluate(env, "grid", trainer.network))(
        state.params, params, jax.random.PRNGKey(5)))
    return trainer, before, after, metrics


@pytest.mark.slow
def test_cordial_alone_teaches_coordination():
    """With no reward at all, the CORDIAL loss moves a SYNC policy's mass onto the valid
    pairs (at a constant weight: no annealing, no entropy bonus while it is on)."""
    nothing = RewardStructure(success_reward=0.0)
    ppo = PPOConfig.a2c(lr=1e-2, num_epochs=4, coordination_coef=1.0, coordination_floor=1.0)
    trainer, before, after, metrics = _train(_net(K), nothing, ppo, updates=150)
    assert trainer.uses_coordination and "cordial_loss" in metrics
    assert before["invalid_mass"] > 0.66  # 2/3 for a near-uniform policy
    # The shift is seen on the first of 4 steps only: what it learns, it learns to remember.
    assert after["invalid_mass"] < 0.5 and after["return"] == 0.0, after
    # Without the loss, the same run learns nothing (there is no reward).
    plain = PPOConfig.a2c(lr=1e-2, num_epochs=4)
    _, _, unchanged, _ = _train(_net(K), nothing, plain, updates=20)
    assert unchanged["invalid_mass"] > 0.66


def test_a_sync_policy_learns_the_coordination_task():
    reward = RewardStructure(success_reward=1.0)
    ppo = PPOConfig(lr=3e-3, entropy_coef=0.3, num_minibatches=2, linear_decay=False)
    _, _, after, _ = _train(_net(K), reward, ppo, updates=150)
    assert after["success"] > 0.9 and after["invalid_mass"] < 0.1, after
    assert after["tvd"] > 0.2  # it coordinates through its mixture, not a product


def test_the_coordination_weight_anneals_to_its_floor():
    ppo = PPOConfig(coordination_coef=1.0, coordination_anneal_steps=1000)
    w = [float(ppo.coordination_weight(jnp.asarray(s))) for s in (0, 500, 990, 5000)]
    assert w == pytest.approx([1.0, 0.5, 0.01, 0.01])
    assert float(PPOConfig().coordination_weight(jnp.asarray(0))) == pytest.approx(0.01)
