"""make_evaluate in blocks of episodes scores every episode once, in order, as one batch would;
the reference actors (uniform, uniform over the coordinated joint actions) act as stated."""

import dataclasses

import jax
import numpy as np
import pytest
from coordination_env import REWARD, Coordination

from g2p_envs.core import wrap_for_training
from g2p_envs.predator_prey import PRESETS, REWARD_STRUCTURES, PredatorPrey
from g2p_jax.evaluate import make_evaluate, make_evaluate_actor, random_actor, random_valid_actor
from g2p_jax.networks import ActorCritic, NetConfig, init_params


def _setup(num_episodes):
    task = PredatorPrey(dataclasses.replace(PRESETS["test"], num_eval_episodes=num_episodes))
    env = wrap_for_training(task, REWARD_STRUCTURES["shaped"])
    net = ActorCritic(NetConfig(encoder="mlp", num_actions=5, vector_keys=("vec",),
                                mlp_layers=(8,), core="none"))
    params = init_params(net, jax.random.PRNGKey(0),
                         env.observation_spec("grid", env.default_params))
    return env, net, params


@pytest.mark.slow
def test_blocks_match_one_batch_episode_by_episode():
    # 20 episodes in blocks of 8: three blocks, the last padded and trimmed. With the greedy
    # policy and the scripted prey an episode depends only on its index, so each episode's
    # score must not depend on how the episodes were grouped.
    env, net, params = _setup(20)
    key = jax.random.PRNGKey(1)
    whole, blocked = (
        jax.jit(make_evaluate(env, "grid", net, deterministic=True, block_size=b))(
            params, env.default_params, key)
        for b in (20, 8))
    assert blocked["return"].shape == (20,)
    for k in whole:
        np.testing.assert_allclose(blocked[k], whole[k], rtol=1e-5, atol=1e-5)
    assert float(blocked["finished"].min()) == 1.0
    # Not all episodes alike, so an ordering mistake would show.
    assert np.unique(np.round(np.asarray(whole["return"]), 4)).size > 5


def test_predator_prey_evaluates_in_blocks_by_default_and_bad_sizes_are_refused():
    env, net, params = _setup(4)
    assert env.unwrapped.eval_block_size == 64
    with pytest.raises(ValueError, match="block_size"):
        make_evaluate(env, "grid", net, block_size=-2)


def test_random_valid_actor_draws_only_coordinated_joint_actions_uniformly():
    # The coordination env's valid pairs for shift c are (x, (x + c) % K): K of the K * K.
    task = Coordination(num_actions=4, length=4)
    params = task.default_params
    state, _ = jax.vmap(task.reset, in_axes=(0, None))(
        jax.random.split(jax.random.PRNGKey(0), 4000), params)
    actions = np.asarray(jax.jit(random_valid_actor(task))(jax.random.PRNGKey(1), state, params))
    assert actions.shape == (4000, 2)
    np.testing.assert_array_equal(actions[:, 1], (actions[:, 0] + np.asarray(state.shift)) % 4)
    counts = np.bincount(actions[:, 0], minlength=4)
    assert counts.min() > 4000 / 4 * 0.85, counts  # uniform over the K valid pairs
    # Scored on the fixed episodes: every step of every episode valid; uniform per-agent
    # actions hit a valid pair a quarter of the time.
    env = wrap_for_training(task, REWARD)
    valid = jax.jit(make_evaluate_actor(env, random_valid_actor(env), "val"))(
        params, jax.random.PRNGKey(2))
    assert float(valid["success"].min()) == 1.0
    plain = jax.jit(make_evaluate_actor(env, random_actor(env), "val"))(
        params, jax.random.PRNGKey(2))
    assert 0.15 < float(plain["success"].mean()) < 0.35


def test_random_valid_actor_needs_coordination_types():
    env, _, _ = _setup(4)
    with pytest.raises(ValueError, match="declares no coordination types"):
        random_valid_actor(env)
