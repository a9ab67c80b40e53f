"""Invariants of every env over random action sequences (hypothesis draws the seed and how
often each action is taken, so long runs of one action, e.g. walking into walls, come up),
each checked against an independent numpy computation of the rule on every step.

CI runs 5 examples of 32 envs x 64 steps (over 10,000 steps per env); the ``slow`` set 100."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from g2p_envs.furnmove import PRESETS as FURNMOVE_PRESETS
from g2p_envs.furnmove import FurnMove
from g2p_envs.furnmove.rooms import TV_OFFSETS
from g2p_envs.pointnav import PRESETS as POINTNAV_PRESETS
from g2p_envs.pointnav import PointNav
from g2p_envs.predator_prey import PRESETS as PREDATOR_PREY_PRESETS
from g2p_envs.predator_prey import PredatorPrey

NUM_ENVS, NUM_STEPS = 32, 64


def property_tests(check, fixture: str, num_actions: int):
    """``check(env, rollout, seed, weights)`` as two hypothesis tests: 5 examples (over
    10,000 env steps) and, marked ``slow``, 100."""
    def make(examples: int):
        @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
                  suppress_health_check=[HealthCheck.too_slow,
                                         HealthCheck.function_scoped_fixture])
        @given(seed=st.integers(0, 2**31 - 1), weights=action_weights(num_actions))
        def test(request, seed, weights):
            check(*request.getfixturevalue(fixture), seed, weights)

        return test

    return make(5), pytest.mark.slow(make(100))


def action_weights(num_actions: int):
    """How often each action is drawn: some near zero, so runs of a few actions come up."""
    return st.lists(st.floats(0.0, 1.0), min_size=num_actions, max_size=num_actions).map(
        lambda w: np.asarray(w) + 1e-3)


def random_actions(seed: int, weights: np.ndarray, num_agents: int) -> np.ndarray:
    """int32[T, B, A] actions drawn with probabilities ``weights`` (normalised)."""
    rng = np.random.default_rng(seed)
    p = weights / weights.sum()
    return rng.choice(len(p), size=(NUM_STEPS, NUM_ENVS, num_agents), p=p).astype(np.int32)


def make_rollout(env):
    """A jitted ``(key, actions [T, B, A]) -> (states [T+1, B], done [T, B])``: B envs step
    through the actions; a finished episode is reset the step after (its next state is kept
    first, so the invariants see every state that a step made)."""
    params = env.default_params

    def one_env(key, actions):
        key, key_reset = jax.random.split(key)
        state, _ = env.reset(key_reset, params)

        def body(carry, action):
            state, key = carry
            key, key_step, key_reset = jax.random.split(key, 3)
            nxt, ts = env.step(key_step, state, action, params)
            fresh, _ = env.reset(key_reset, params)
            again = jax.tree.map(lambda a, b: jnp.where(ts.done, a, b), fresh, nxt)
            return (again, key), (nxt, ts.done)

        _, (states, done) = jax.lax.scan(body, (state, key), actions)
        return jax.tree.map(lambda s0, s: jnp.concatenate([s0[None], s]), state, states), done

    return jax.jit(jax.vmap(one_env, in_axes=(0, 1), out_axes=(1, 1)))


def run(rollout, seed, actions):
    keys = jax.random.split(jax.random.PRNGKey(seed), NUM_ENVS)
    return jax.device_get(rollout(keys, jnp.asarray(actions)))


def before_and_after(states, done):
    """(state before each step, state it made, done) with the steps after a reset dropped
    from the "before" side: a step starts from the state the last one made unless that one
    finished its episode."""
    before = jax.tree.map(lambda s: s[:-1], states)
    after = jax.tree.map(lambda s: s[1:], states)
    starts = np.concatenate([np.zeros((1, NUM_ENVS), bool), done[:-1]])
    return before, after, ~starts


# --- PointNav -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pointnav():
    env = PointNav(POINTNAV_PRESETS["test"])
    return env, make_rollout(env)


def check_pointnav(env, rollout, seed, weights):
    """Agents stay off walls (their centres in navigable cells) and turn by exactly 10
    degrees; only MOVE_FORWARD moves, by at most its length."""
    cfg, params = env.cfg, env.default_params
    actions = random_actions(seed, weights, 1)
    states, done = run(rollout, seed, actions)
    nav = np.asarray(params.nav)
    # Every state's centre lies in a navigable cell of its scene (obstacles inflated by the
    # agent's radius).
    pos = states.pos[..., 0, :]
    cell = np.floor(pos / cfg.cell_m).astype(int)
    assert (cell >= 0).all() and (cell < nav.shape[1]).all()
    assert nav[states.scene, cell[..., 0], cell[..., 1]].all()
    before, after, chained = before_and_after(states, done)
    a = actions[..., 0]
    turn = np.where(a == 2, 1.0, np.where(a == 3, -1.0, 0.0))
    change = np.angle(np.exp(1j * (after.heading[..., 0] - before.heading[..., 0])))
    step = np.linalg.norm(after.pos[..., 0, :] - before.pos[..., 0, :], axis=-1)
    ok = chained
    np.testing.assert_allclose(np.degrees(change[ok]), (turn * cfg.turn_deg)[ok], atol=1e-3)
    assert (step[ok & (a != 1)] == 0).all()  # only MOVE_FORWARD moves
    assert (step[ok & (a == 1)] <= cfg.forward_m + 1e-5).all()


test_pointnav_invariants, test_pointnav_invariants_long = property_tests(
    check_pointnav, "pointnav", 4)


# --- predator-prey ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def predator_prey():
    env = PredatorPrey(PREDATOR_PREY_PRESETS["test"])
    return env, make_rollout(env)


def check_predator_prey(env, rollout, seed, weights):
    """Every disc keeps its speed limit, and moves at most that far in a step."""
    cfg = env.cfg
    states, done = run(rollout, seed, random_actions(seed, weights, env.num_agents))
    limit = np.array([cfg.predator_max_speed] * cfg.num_predators
                     + [cfg.prey_max_speed] * (states.vel.shape[2] - cfg.num_predators))
    speed = np.linalg.norm(states.vel, axis=-1)
    assert np.isfinite(states.pos).all()
    assert (speed <= limit * (1 + 1e-5) + 1e-6).all()
    before, after, chained = before_and_after(states, done)
    moved = np.linalg.norm(after.pos - before.pos, axis=-1)
    assert (moved[chained] <= (limit * cfg.dt * (1 + 1e-4) + 1e-5)).all()


test_predator_prey_invariants, test_predator_prey_invariants_long = property_tests(
    check_predator_prey, "predator_prey", 5)


# --- FurnMove -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def furnmove():
    env = FurnMove(FURNMOVE_PRESETS["test"])
    return env, make_rollout(env)


def check_furnmove(env, rollout, seed, weights):
    """The TV stays on free floor, the agents on standable cells of its ring, apart."""
    cfg, params = env.cfg, env.default_params
    states, _ = run(rollout, seed, random_actions(seed, weights, 2))
    free = np.asarray(params.free)
    room, tv, agents, dresser = states.room, states.tv, states.agents, states.dresser
    assert ((tv[..., 2] >= 0) & (tv[..., 2] < 4)).all()
    assert ((agents[..., 2] >= 0) & (agents[..., 2] < 4)).all()
    # The TV's 13 cells are on the room's free floor.
    cells = tv[..., None, :2] + TV_OFFSETS[tv[..., 2]]  # [T+1, B, 13, 2]
    g = free.shape[1]
    assert ((cells >= 0) & (cells < g)).all()
    assert free[room[..., None], cells[..., 0], cells[..., 1]].all()
    ring = (cfg.ring_m / cfg.cell_m) ** 2
    for i in range(2):
        c = agents[..., i, :2]
        assert free[room, c[..., 0], c[..., 1]].all()
        # ... off the dresser (5 x 3, along x when its orientation is 0) ...
        half = np.where(dresser[..., 2:3] == 0, [2, 1], [1, 2])
        assert not (np.abs(c - dresser[..., :2]) <= half).all(-1).any()
        # ... off the TV and within the ring's radius of its centre.
        assert not (c[..., None, :] == cells).all(-1).any()
        assert (((c - tv[..., :2]) ** 2).sum(-1) <= ring + 1e-9).all()
    gap = np.abs(agents[..., 0, :2] - agents[..., 1, :2]).max(-1)
    assert (gap >= cfg.min_agent_separation).all()


test_furnmove_invariants, test_furnmove_invariants_long = property_tests(
    check_furnmove, "furnmove", 13)
