"""The env protocol's contract, pinned on the toy task (its dynamics are known exactly)."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import (
    AutoReset,
    Env,
    EpisodeStats,
    RewardParts,
    RewardStructure,
    TimeStep,
    Wrapper,
    wrap_for_training,
)


def _ts(success, progress, indep, time_frac):
    parts = RewardParts(jnp.array([success]), jnp.array([progress]), jnp.array([indep]))
    return TimeStep(
        parts, jnp.asarray(False), jnp.asarray(False), jnp.asarray(time_frac), {}, jnp.zeros(1)
    )


def test_reward_structures_follow_the_papers_equations():
    terminal = RewardStructure(10.0, 0.9, 0.0, 0.0, name="terminal")
    shaped = RewardStructure(10.0, 0.0, 1.0, 1.0, name="shaped")
    # Success after 100 of 500 steps: 10 * (1 - 0.9 * 0.2) = 8.2; shaping is ignored.
    np.testing.assert_allclose(terminal(_ts(1.0, 0.3, -0.01, 0.2)), [8.2], rtol=1e-6)
    np.testing.assert_allclose(terminal(_ts(0.0, 0.3, -0.01, 0.2)), [0.0])
    # Shaped: 10 + progress + step penalty, no time decay.
    np.testing.assert_allclose(shaped(_ts(1.0, 0.3, -0.01, 0.2)), [10.29], rtol=1e-6)
    np.testing.assert_allclose(shaped(_ts(0.0, -0.25, -0.01, 0.5)), [-0.26], rtol=1e-6)


def test_a_structure_drops_named_goal_independent_terms():
    parts = RewardParts(jnp.array([0.0]), jnp.array([0.0]), jnp.array([-0.03]),
                        {"failed_action": jnp.array([-0.02])})
    ts = TimeStep(parts, jnp.asarray(False), jnp.asarray(False), jnp.asarray(0.0), {},
                  jnp.zeros(1))
    keep = RewardStructure(1.0, 0.0, 0.0, 1.0)
    drop = RewardStructure(1.0, 0.0, 0.0, 1.0, drop=("failed_action",), name="no_failed")
    np.testing.assert_allclose(keep(ts), [-0.03], rtol=1e-6)
    np.testing.assert_allclose(drop(ts), [-0.01], rtol=1e-6)
    with pytest.raises(ValueError, match="drops \\['nothing'\\], which the task does not"):
        RewardStructure(drop=("nothing",))(ts)
    with pytest.raises(ValueError, match="its terms: \\[\\]"):
        drop(_ts(0.0, 0.0, -0.01, 0.0))


def test_autoreset_exposes_final_metrics_and_final_observation():
    env = Toy(num_actions=4, length=3)
    wrapped = wrap_for_training(env, RewardStructure(1.0, name="terminal"))
    params = env.default_params
    state, _ = wrapped.reset(jax.random.PRNGKey(0), params)
    step = jax.jit(wrapped.step)
    key = jax.random.PRNGKey(1)
    for t in range(1, 4):
        inner = wrapped.unwrap_state(state)
        right = env.oracle_action(inner, params)
        wrong = (right + 1) % 4
        action = right if t != 2 else wrong  # right, wrong, right
        key, sub = jax.random.split(key)
        new_state, ts = step(sub, state, action, params)
        final = wrapped.unwrap_state(ts.final_state)
        assert int(final.t) == t
        if t < 3:
            assert not bool(ts.done)
            # Without an episode end, the returned state is the stepped one.
            assert int(wrapped.unwrap_state(new_state).t) == t
        state = new_state
    assert bool(ts.truncated) and not bool(ts.terminated)
    # The finished episode's statistics are visible on its last step...
    np.testing.assert_allclose(float(ts.metrics["return"]), 2.0)
    np.testing.assert_allclose(float(ts.metrics["length"]), 3.0)
    np.testing.assert_allclose(float(ts.metrics["success"]), 2.0 / 3.0, rtol=1e-6)
    # ... and so is its final observation, while the returned state is a fresh episode.
    final_obs = wrapped.view("grid", ts.final_state, params)
    np.testing.assert_array_equal(final_obs["vec"], jax.nn.one_hot(final.cue, 4))
    fresh = wrapped.unwrap_state(state)
    assert int(fresh.t) == 0 and float(fresh.correct.sum()) == 0.0
    assert int(state.episode_length) == 0


def test_episode_stats_accumulate_per_agent_return():
    env = Toy(num_actions=3, num_agents=2, length=4)
    wrapped = EpisodeStats(env, RewardStructure(1.0, name="terminal"))
    params = env.default_params
    state, ts = wrapped.reset(jax.random.PRNGKey(0), params)
    assert ts.reward.shape == (2,)
    for i in range(4):
        right = env.oracle_action(state.env_state, params)
        action = right.at[1].set((right[1] + 1) % 3)  # agent 0 always right, agent 1 never
        state, ts = wrapped.step(jax.random.PRNGKey(i), state, action, params)
    np.testing.assert_array_equal(state.episode_return, [4.0, 0.0])
    np.testing.assert_allclose(float(ts.metrics["return"]), 2.0)  # mean over agents
    np.testing.assert_allclose(float(ts.metrics["team_return"]), 4.0)  # sum over agents


def test_episode_stats_wrap_fixed_episodes_like_random_ones():
    env = Toy(num_actions=3, num_agents=2, length=4)
    params = env.default_params
    wrapped = wrap_for_training(env, RewardStructure(1.0, name="terminal"))
    state, ts = wrapped.reset_eval(jnp.asarray(5, jnp.int32), params, "val")
    inner, inner_ts = env.reset_eval(jnp.asarray(5, jnp.int32), params, "val")
    chex.assert_trees_all_equal(wrapped.unwrap_state(state), inner)
    assert int(state.episode_length) == 0 and float(state.episode_return.sum()) == 0.0
    # Same structure, shapes and dtypes as a random episode's, and the same metric keys.
    rand_state, rand_ts = wrapped.reset(jax.random.PRNGKey(0), params)
    chex.assert_trees_all_equal_shapes_and_dtypes(state, rand_state)
    assert set(ts.metrics) == set(rand_ts.metrics) == {*inner_ts.metrics, "return",
                                                       "team_return", "length"}
    chex.assert_trees_all_equal(ts.final_state, state)


class _NoHooks(Toy):
    """A task with neither fixed episodes nor an oracle."""

    reset_eval = Env.reset_eval
    num_eval_episodes = Env.num_eval_episodes
    oracle_action = Env.oracle_action


def test_unknown_view_is_a_clear_error():
    env = Toy()
    state, _ = env.reset(jax.random.PRNGKey(0), env.default_params)
    with pytest.raises(ValueError, match="no view 'depth'"):
        env.view("depth", state, env.default_params)


def test_wrappers_delegate_static_fields_and_task_helpers():
    env = Toy(num_actions=5, num_agents=3, length=7)
    wrapped = AutoReset(EpisodeStats(env, RewardStructure()))
    assert (wrapped.num_actions, wrapped.num_agents, wrapped.max_steps) == (5, 3, 7)
    assert wrapped.unwrapped is env
    assert wrapped.num_eval_episodes("val") == 64
    assert wrapped.has_eval_episodes and wrapped.has_oracle and wrapped.eval_block_size is None
    spec = wrapped.observation_spec("pixels", env.default_params)
    assert spec["img"].shape == (3, 12, 12, 1) and spec["img"].dtype == jnp.uint8
    # The oracle reads the inner state through both wrappers.
    state, _ = wrapped.reset(jax.random.PRNGKey(0), env.default_params)
    np.testing.assert_array_equal(wrapped.oracle_action(state, env.default_params),
                                  env.oracle_action(state.env_state, env.default_params))


def test_optional_hooks_are_flagged_and_forwarded():
    bare = _NoHooks()
    wrapped = wrap_for_training(bare, RewardStructure())
    assert not bare.has_oracle and not wrapped.has_oracle
    assert not bare.has_eval_episodes and not wrapped.has_eval_episodes
    state, _ = wrapped.reset(jax.random.PRNGKey(0), bare.default_params)
    with pytest.raises(NotImplementedError, match="_NoHooks has no oracle"):
        wrapped.oracle_action(state, bare.default_params)
    with pytest.raises(NotImplementedError, match="_NoHooks has no fixed evaluation"):
        wrapped.num_eval_episodes("val")
    # A wrapper that does not wrap reset_eval does not claim fixed episodes.
    assert not Wrapper(Toy()).has_eval_episodes and EpisodeStats(Toy(), REWARD).has_eval_episodes
    # eval_block_size is declared on Env, so wrappers must copy it rather than inherit None.
    blocked = type("Blocked", (Toy,), {"eval_block_size": 16})()
    assert wrap_for_training(blocked, RewardStructure()).eval_block_size == 16
