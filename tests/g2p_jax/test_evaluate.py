"""make_evaluate in blocks of episodes scores every episode once, in order, as one batch would."""

import dataclasses

import jax
import numpy as np
import pytest

from g2p_envs.core import wrap_for_training
from g2p_envs.predator_prey import PRESETS, REWARD_STRUCTURES, PredatorPrey
from g2p_jax.evaluate import make_evaluate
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
