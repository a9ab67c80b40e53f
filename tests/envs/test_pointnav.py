"""PointNav: interface, dynamics, episode rules, metrics, rewards, splits and views."""

import dataclasses
import functools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.core import EpisodeStats
from g2p_envs.pointnav import (
    MOVE_FORWARD,
    PRESETS,
    REWARD_STRUCTURES,
    STOP,
    TURN_LEFT,
    TURN_RIGHT,
    PointNav,
    dynamics,
)
from g2p_envs.pointnav import episodes as episodes_lib
from g2p_envs.pointnav.env import split_scenes
from g2p_envs.pointnav.geodesic import blocked_sums, compute_fields, geodesic_at_np
from g2p_envs.pointnav.scenes import inflate
from g2p_envs.testing import check_env

KEY = jax.random.key(0)


@functools.cache
def tiny_env() -> PointNav:
    return PointNav(PRESETS["test"])


@functools.cache
def jitted(name: str):
    """Jitted methods of the tiny env, compiled once per test session (eager JAX is slow)."""
    env = tiny_env()
    if name == "reset_eval":
        return jax.jit(env.reset_eval, static_argnames="split")
    if name in env.view_names:
        return jax.jit(functools.partial(env.view, name))
    return jax.jit(getattr(env, name))


def crafted(walls=()):
    """The test env with scene 0 replaced by an empty room (plus ``walls``: blocks of cells).

    The outer wall is 2 cells thick. Returns (env, params, nav bool[N, N]).
    """
    env = tiny_env()
    params = env.default_params
    n = env.shape[0]
    solid = np.zeros((n, n), np.uint8)
    solid[:2], solid[-2:], solid[:, :2], solid[:, -2:] = 1, 1, 1, 1
    for block in walls:
        solid[block] = 1
    nav = inflate(solid > 0, env.cfg.cell_m, env.cfg.agent_radius_m)
    params = params.replace(
        nav=params.nav.at[0].set(nav),
        nav_sums=params.nav_sums.at[0].set(blocked_sums(nav)),
        solid=params.solid.at[0].set(solid),
        region=params.region.at[0].set(np.where(solid > 0, 0, 1).astype(np.uint8)),
    )
    return env, params, nav


def with_goal(env, params, nav, goal_cell):
    """Put the distance field of ``goal_cell`` into field 0; returns (params, goal f32[2])."""
    field = compute_fields(nav[None], np.array([goal_cell]), env.cfg.cell_m)[0]
    params = params.replace(fields=params.fields.at[0].set(field.astype(params.fields.dtype)))
    return params, (np.array(goal_cell) + 0.5) * env.cfg.cell_m


def run_actions(env, params, state, actions):
    """Steps a python list of actions; returns the list of (state, ts) after each."""
    step = jitted("step")
    out = []
    for a in actions:
        state, ts = step(KEY, state, jnp.array([a], jnp.int32), params)
        out.append((state, ts))
    return out


# ----------------------------------------------------------------------------- interface


def test_interface_and_presets():
    env = tiny_env()
    assert env.num_agents == 1 and env.num_actions == 4
    assert env.view_names == ("grid", "pixels")
    assert (STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT) == (0, 1, 2, 3)
    assert set(PRESETS) >= {"cpu-small", "paper", "test"}
    for cfg in PRESETS.values():
        assert cfg.num_val_scenes == 14 and cfg.num_val_episodes == 994
        assert cfg.max_steps == 500 and cfg.forward_m == 0.25 and cfg.turn_deg == 10.0
    assert PRESETS["paper"].image_size == 256 and PRESETS["paper"].grid_size == 100
    # cpu-paper-world is the paper's world (same floorplans and episodes) seen through small views.
    paper, small = PRESETS["paper"], PRESETS["cpu-paper-world"]
    for f in dataclasses.fields(paper):
        if f.name not in PointNav.VIEW_FIELDS:
            assert getattr(small, f.name) == getattr(paper, f.name), f.name
    assert (small.image_size, small.grid_size) == (48, 16)
    # paper-64 differs from paper in its camera alone.
    assert PRESETS["paper-64"] == dataclasses.replace(paper, image_size=64)
    t, s = REWARD_STRUCTURES["terminal"], REWARD_STRUCTURES["shaped"]
    assert (t.success_reward, t.alpha, t.progress_weight, t.indep_weight) == (10.0, 0.9, 0, 0)
    assert (s.success_reward, s.alpha, s.progress_weight, s.indep_weight) == (10.0, 0, 1, 1)
    assert env.num_eval_episodes("val") == 994
    assert env.num_eval_episodes("test") == PRESETS["test"].num_test_episodes
    with pytest.raises(ValueError):
        env.num_eval_episodes("nope")
    with pytest.raises(ValueError):
        env.view("depth", env.reset(KEY, env.default_params)[0], env.default_params)


def test_views_match_specs():
    env = tiny_env()
    params = env.default_params
    cfg = env.cfg
    state, _ = jitted("reset")(KEY, params)
    expected = {
        "grid": {
            "map": ((1, cfg.grid_size, cfg.grid_size, 2), jnp.float32),
            "goal": ((1, 2), jnp.float32),
        },
        "pixels": {
            "rgb": ((1, cfg.image_size, cfg.image_size, 3), jnp.uint8),
            "goal": ((1, 2), jnp.float32),
        },
    }
    for name, spec in expected.items():
        obs = jitted(name)(state, params)
        assert {k: (v.shape, v.dtype) for k, v in obs.items()} == spec
        declared = env.observation_spec(name, params)
        assert {k: (v.shape, v.dtype) for k, v in declared.items()} == spec



def test_with_views_shares_the_world_and_changes_only_views():
    env = tiny_env()
    big = env.with_views(image_size=32, grid_size=8)
    assert big.default_params is env.default_params
    state, _ = jitted("reset")(KEY, env.default_params)
    assert big.view("pixels", state, big.default_params)["rgb"].shape == (1, 32, 32, 3)
    assert big.view("grid", state, big.default_params)["map"].shape == (1, 8, 8, 2)
    # The goal sensor does not depend on the view settings.
    np.testing.assert_array_equal(big.view("pixels", state, big.default_params)["goal"],
                                  jitted("pixels")(state, env.default_params)["goal"])
    with pytest.raises(ValueError, match="map_size_m"):
        env.with_views(map_size_m=9.0)

def test_reset_and_reset_eval():
    env = tiny_env()
    params = env.default_params
    state, ts = jitted("reset")(KEY, params)
    assert not ts.terminated and not ts.truncated and float(ts.time_frac) == 0.0
    assert all(float(x[0]) == 0.0 for x in ts.reward_parts[:3])
    assert state.pos.shape == (1, 2) and state.heading.shape == (1,) and state.goal.shape == (2,)
    keys = jax.random.split(KEY, 64)
    batch, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    assert len(np.unique(np.asarray(batch.episode))) > 20  # random train episodes
    reset_eval = jitted("reset_eval")
    a, _ = reset_eval(jnp.int32(5), params, split="val")
    b, _ = reset_eval(jnp.int32(5), params, split="val")
    chex.assert_trees_all_equal(a, b)
    np.testing.assert_allclose(a.pos[0], params.val.start[5])
    np.testing.assert_allclose(float(a.d0), float(params.val.d0[5]), atol=1e-3)


# ----------------------------------------------------------------------------- dynamics


def test_forward_moves_exactly_a_quarter_metre_in_open_space():
    env, params, nav = crafted()
    params, goal = with_goal(env, params, nav, (30, 30))
    state, _ = jitted("init_state")(params, 0, 0, jnp.array([1.0, 1.1]), 0.3, goal)
    traj = run_actions(env, params, state, [MOVE_FORWARD] * 6)
    pos = np.array([np.asarray(state.pos[0])] + [np.asarray(s.pos[0]) for s, _ in traj])
    np.testing.assert_allclose(np.linalg.norm(np.diff(pos, axis=0), axis=1), 0.25, atol=1e-5)
    np.testing.assert_allclose(
        pos[-1] - pos[0], 1.5 * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-5
    )
    np.testing.assert_allclose(float(traj[-1][1].metrics["path_length"]), 1.5, atol=1e-5)


@pytest.mark.parametrize("action, sign", [(TURN_LEFT, 1.0), (TURN_RIGHT, -1.0)])
def test_turns(action, sign):
    env, params, nav = crafted()
    params, goal = with_goal(env, params, nav, (30, 30))
    h0 = 2.9
    state, _ = jitted("init_state")(params, 0, 0, jnp.array([1.0, 1.0]), h0, goal)
    traj = run_actions(env, params, state, [action] * 36)
    first = float(traj[0][0].heading[0])
    diff = (first - h0 - sign * math.radians(10.0) + math.pi) % (2 * math.pi) - math.pi
    assert abs(diff) < 1e-5  # one turn is 10 degrees, TURN_LEFT counter-clockwise
    last = float(traj[-1][0].heading[0])
    assert abs((last - h0 + math.pi) % (2 * math.pi) - math.pi) < 1e-4
    assert np.all(np.asarray(traj[-1][0].pos) == np.asarray(state.pos))  # turning never moves


@pytest.mark.parametrize("heading_deg", [45.0, 90.0, 60.0])
def test_forward_moves_reach_the_wall_and_slide_along_it(heading_deg):
    # A horizontal wall (constant y) across the room at cells j = 20, 21 (y in [2.0, 2.2)).
    env, params, nav = crafted(walls=[(slice(None), slice(20, 22))])
    params, goal = with_goal(env, params, nav, (10, 10))
    y_wall = 1.9  # navigable cells end at j = 18 (cell 19 is within the agent radius)
    heading = math.radians(heading_deg)
    state, _ = jitted("init_state")(params, 0, 0, jnp.array([0.6, 1.6]), heading, goal)
    traj = run_actions(env, params, state, [MOVE_FORWARD] * 8)
    pos = np.array([np.asarray(s.pos[0]) for s, _ in traj])
    # Exact geometry: the move along the wall is never blocked; across it the agent goes up to
    # the navigable cells' edge (less the gap) and stays there.
    k = np.arange(1, 9)
    want_x = 0.6 + 0.25 * k * math.cos(heading)
    free_y = 1.6 + 0.25 * k * math.sin(heading)
    np.testing.assert_allclose(pos[:, 0], want_x, atol=2e-6)
    # Up to the wall, within the gap left there (a move that ends on the edge itself stays in
    # the last cell by float rounding).
    np.testing.assert_allclose(pos[:, 1], np.minimum(free_y, y_wall), atol=dynamics.WALL_GAP_M
                               + 2e-6)
    assert (pos[:, 1] < y_wall).all() and pos[-1, 1] > y_wall - 2e-4


def test_never_inside_obstacles_over_long_random_rollouts():
    env = tiny_env()
    params = env.default_params
    num_envs, steps = 48, 400

    @chex.assert_max_traces(n=1)
    def rollout(key):
        key_reset, key_act = jax.random.split(key)
        state, _ = env.reset(key_reset, params)

        def body(state, key):
            # Mostly forward, so the agent keeps pushing into walls and corners.
            a = jax.random.choice(key, 4, p=jnp.array([0.0, 0.6, 0.2, 0.2]))
            state, _ = env.step(key, state, a[None].astype(jnp.int32), params)
            return state, (state.pos[0], state.scene)

        _, out = jax.lax.scan(body, state, jax.random.split(key_act, steps))
        return out

    run = jax.jit(jax.vmap(rollout))
    pos, scene = run(jax.random.split(KEY, num_envs))
    pos, scene = np.asarray(pos).reshape(-1, 2), np.asarray(scene).reshape(-1)
    ij = np.floor(pos / env.cfg.cell_m).astype(int)
    nav = np.asarray(params.nav)
    solid = np.asarray(params.solid)
    assert np.all(nav[scene, ij[:, 0], ij[:, 1]])
    # Distance from the agent centre to every solid cell exceeds the radius (3x3 around it is
    # enough, since cells are as large as the radius).
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            ci, cj = ij[:, 0] + di, ij[:, 1] + dj
            blocked = solid[scene, ci, cj] > 0
            gap_x = np.maximum(np.abs(pos[:, 0] - (ci + 0.5) * 0.1) - 0.05, 0)
            gap_y = np.maximum(np.abs(pos[:, 1] - (cj + 0.5) * 0.1) - 0.05, 0)
            assert np.all(np.hypot(gap_x, gap_y)[blocked] >= env.cfg.agent_radius_m - 1e-6)
    run(jax.random.split(jax.random.key(1), num_envs))  # no retrace


def test_jit_vmap_step_matches_single_env():
    env = tiny_env()
    params = env.default_params
    keys = jax.random.split(KEY, 8)
    states, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    actions = jnp.array([[1], [2], [3], [0], [1], [1], [2], [1]], jnp.int32)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    b_states, b_ts = batched(keys, states, actions, params)
    for k in (0, 3, 5):
        one = jax.tree.map(lambda x, k=k: x[k], states)
        s, ts = jitted("step")(keys[k], one, actions[k], params)
        chex.assert_trees_all_close(s, jax.tree.map(lambda x, k=k: x[k], b_states), atol=1e-6)
        chex.assert_trees_all_close(
            ts.metrics, jax.tree.map(lambda x, k=k: x[k], b_ts.metrics), atol=1e-6
        )


def test_check_env():
    # MOVE_FORWARD, then STOP ends the episode (terminated), then a turn in the fresh one.
    actions = jnp.array([[MOVE_FORWARD], [STOP], [TURN_LEFT]], jnp.int32)
    check_env(tiny_env(), actions=actions, key=KEY)


# ----------------------------------------------------------------------------- episodes end


def test_stop_far_from_goal_fails():
    env = tiny_env()
    params = env.default_params
    state, _ = jitted("reset_eval")(0, params, "val")
    assert float(state.d0) >= 1.0
    _, ts = jitted("step")(KEY, state, jnp.array([STOP], jnp.int32), params)
    assert bool(ts.terminated) and not bool(ts.truncated)
    assert float(ts.metrics["success"]) == 0.0 and float(ts.metrics["spl"]) == 0.0
    assert float(ts.reward_parts.success[0]) == 0.0
    assert float(ts.metrics["episode_steps"]) == 1.0
    np.testing.assert_allclose(float(ts.time_frac), 1 / 500)


DETOUR = (
    [TURN_LEFT] * 9
    + [MOVE_FORWARD] * 2
    + [TURN_RIGHT] * 18
    + [MOVE_FORWARD] * 2
    + [TURN_LEFT] * 9
    + [MOVE_FORWARD] * 4
    + [STOP]
)


def detour_episode():
    """Start 1 m west of the goal facing it; walk 0.5 m north and back, then 1 m east; STOP."""
    env, params, nav = crafted()
    params, goal = with_goal(env, params, nav, (25, 15))
    start = goal - np.array([1.0, 0.0])
    state, ts0 = jitted("init_state")(params, 0, 0, jnp.asarray(start, jnp.float32), 0.0, goal)
    return env, params, state, ts0


def test_scripted_success_and_spl():
    env, params, state, _ = detour_episode()
    traj = run_actions(env, params, state, DETOUR)
    d0 = float(state.d0)
    np.testing.assert_allclose(d0, 1.0, atol=1e-5)  # straight along the grid
    for _, ts in traj[:-1]:
        assert not bool(ts.terminated | ts.truncated)
    final_state, ts = traj[-1]
    assert bool(ts.terminated) and not bool(ts.truncated)
    assert float(ts.metrics["distance_to_goal"]) < 1e-4
    assert float(ts.metrics["success"]) == 1.0 and float(ts.reward_parts.success[0]) == 1.0
    np.testing.assert_allclose(float(ts.metrics["path_length"]), 2.0, atol=1e-5)
    np.testing.assert_allclose(float(ts.metrics["spl"]), d0 / max(d0, 2.0), atol=1e-5)
    assert float(ts.metrics["episode_steps"]) == len(DETOUR)


def test_reward_structures_on_a_scripted_trajectory():
    env, params, state, _ = detour_episode()
    d0 = float(state.d0)
    steps = len(DETOUR)
    for name, structure in REWARD_STRUCTURES.items():
        wrapped = EpisodeStats(env, structure)
        w_state = wrapped.reset(KEY, params)[0].replace(env_state=state)
        step = jax.jit(wrapped.step)
        rewards, dists = [], [d0]
        for a in DETOUR:
            w_state, ts = step(KEY, w_state, jnp.array([a], jnp.int32), params)
            rewards.append(float(ts.reward[0]))
            dists.append(float(ts.metrics["distance_to_goal"]))
            np.testing.assert_allclose(float(ts.reward_parts.indep[0]), -0.01)
            np.testing.assert_allclose(
                float(ts.reward_parts.progress[0]), dists[-2] - dists[-1], atol=1e-6
            )
        rewards = np.array(rewards)
        if name == "terminal":
            assert np.all(rewards[:-1] == 0.0)
            np.testing.assert_allclose(rewards[-1], 10.0 * (1 - 0.9 * steps / 500), atol=1e-5)
        else:
            expected = np.diff(-np.array(dists)) - 0.01
            expected[-1] += 10.0
            np.testing.assert_allclose(rewards, expected, atol=1e-5)
            np.testing.assert_allclose(
                rewards.sum(), d0 - dists[-1] - 0.01 * steps + 10.0, atol=1e-4
            )
        np.testing.assert_allclose(float(ts.metrics["return"]), rewards.sum(), atol=1e-4)


def test_truncation_at_max_steps():
    env = tiny_env()
    params = env.default_params.replace(max_steps=jnp.int32(7))
    state, _ = jitted("reset_eval")(3, params, "val")
    traj = run_actions(env, params, state, [TURN_LEFT] * 7)
    for t, (_, ts) in enumerate(traj, start=1):
        assert bool(ts.truncated) == (t == 7) and not bool(ts.terminated)
        np.testing.assert_allclose(float(ts.time_frac), t / 7)
    # STOP on the last step terminates instead.
    _, ts = run_actions(env, params, traj[5][0], [STOP])[0]
    assert bool(ts.terminated) and not bool(ts.truncated)
    # With the real limit of 500.
    params = env.default_params
    late = state.replace(t=jnp.int32(499))
    _, ts = run_actions(env, params, late, [MOVE_FORWARD])[0]
    assert bool(ts.truncated) and float(ts.metrics["episode_steps"]) == 500.0


# ----------------------------------------------------------------------------- episodes, splits


def test_episode_tables_follow_the_generator_rules():
    env = tiny_env()
    params = env.default_params
    cfg = env.cfg
    nav = np.asarray(params.nav)
    distance = jax.jit(jax.vmap(env.distance, in_axes=(None, 0, 0, 0, 0)))
    for split in ("train", "val", "test"):
        table = jax.tree.map(np.asarray, getattr(params, split))
        scene, start, goal = table.scene, table.start, table.goal
        ij = np.floor(start / cfg.cell_m).astype(int)
        assert np.all(nav[scene, ij[:, 0], ij[:, 1]])  # starts navigable
        g = np.floor(goal / cfg.cell_m).astype(int)
        assert np.all(nav[scene, g[:, 0], g[:, 1]])
        np.testing.assert_allclose(goal, (g + 0.5) * cfg.cell_m, atol=1e-6)  # cell centres
        d0 = np.asarray(distance(params, jnp.asarray(scene), jnp.asarray(table.field),
                                 jnp.asarray(goal), jnp.asarray(start)))
        np.testing.assert_allclose(d0, table.d0, atol=1e-3)
        assert np.all((d0 >= cfg.min_geodesic_m - 1e-3) & (d0 <= cfg.max_geodesic_m))
        assert np.all(np.abs(table.heading) <= math.pi)
        for s in np.unique(scene):
            labels, radii = episodes_lib.island_radii(nav[s], cfg.cell_m)
            mine = scene == s
            assert np.all(radii[labels[g[mine, 0], g[mine, 1]]] >= cfg.min_island_radius_m)
            # Start and goal on the same island.
            assert np.all(labels[ij[mine, 0], ij[mine, 1]] == labels[g[mine, 0], g[mine, 1]])


def _open_room():
    """A 6 m walled room of 0.1 m cells with no furniture, its goal cell in the middle:
    (nav bool[60, 60], goal int[2], the goal's distance field, cell size)."""
    n, cell = 60, 0.1
    solid = np.zeros((n, n), bool)
    solid[:2], solid[-2:], solid[:, :2], solid[:, -2:] = True, True, True, True
    nav = inflate(solid, cell, 0.1)
    goal = np.array([30, 30])
    return nav, goal, compute_fields(nav[None], goal[None], cell)[0], cell


def test_straight_episodes_are_thinned_like_habitat():
    """In an open room every ratio is < 1.1: starts survive with probability 20 (r - 0.98)^2."""
    nav, goal, field, cell = _open_room()
    rng = np.random.default_rng(0)
    kept, probs = 0, []
    for _ in range(20):
        starts, d0 = episodes_lib.accept_starts(
            rng, field, nav, goal, cell, 1.0, 30.0, max_candidates=10**9
        )
        kept += len(starts)
        ratio = d0 / np.hypot(*(starts - (goal + 0.5) * cell).T)
        assert np.all(ratio < 1.1) and np.all(d0 >= 1.0)
    # Expected number of survivors from the same candidate distribution (one per nav cell).
    cells = np.argwhere(nav)
    for _ in range(20):
        pos = (cells + rng.uniform(0.01, 0.99, cells.shape)) * cell
        d = geodesic_at_np(field, blocked_sums(nav), pos, (goal + 0.5) * cell, cell)
        r = d / np.hypot(*(pos - (goal + 0.5) * cell).T)
        probs.append(np.where(d >= 1.0, np.clip(20 * (r - 0.98) ** 2, 0, 1), 0.0))
    expected = np.concatenate(probs).sum()
    assert abs(kept - expected) < 5 * math.sqrt(expected)


def test_a_zero_ratio_threshold_keeps_every_start_in_range():
    """min_ratio = 0 (PointNavConfig.min_geodesic_ratio) turns habitat's thinning off: every
    candidate whose d0 is in [min, max] is kept, the same candidates as the generator draws."""
    nav, goal, field, cell = _open_room()
    starts, d0 = episodes_lib.accept_starts(np.random.default_rng(5), field, nav, goal, cell,
                                            1.0, 2.0, max_candidates=10**9, min_ratio=0.0)
    # The same draws: one point per navigable cell, in cell order.
    cells = np.argwhere(nav)
    pos = (cells + np.random.default_rng(5).uniform(0.01, 0.99, cells.shape)) * cell
    d = geodesic_at_np(field, blocked_sums(nav), pos, (goal + 0.5) * cell, cell)
    want = pos[(d >= 1.0) & (d <= 2.0)]
    assert len(starts) == len(want) > 100
    order = lambda a: a[np.lexsort(a.T)]  # noqa: E731
    np.testing.assert_allclose(order(starts), order(want.astype(np.float32)))
    # Habitat's threshold keeps a few percent of these all-straight starts.
    kept, _ = episodes_lib.accept_starts(np.random.default_rng(5), field, nav, goal, cell,
                                         1.0, 2.0, max_candidates=10**9)
    assert 0 < len(kept) < 0.1 * len(want)


def test_splits_are_disjoint_fixed_and_deterministic():
    env = tiny_env()
    params = env.default_params
    cfg = env.cfg
    val_scenes = np.unique(np.asarray(params.val.scene))
    train_scenes = np.unique(np.asarray(params.train.scene))
    test_scenes = np.unique(np.asarray(params.test.scene))
    assert len(val_scenes) == 14 and len(train_scenes) == cfg.num_train_scenes
    assert len(test_scenes) == cfg.num_test_scenes
    assert not set(val_scenes) & set(train_scenes) and not set(test_scenes) & set(val_scenes)
    assert np.all(np.bincount(np.asarray(params.val.scene))[val_scenes] == 71)
    solid = np.asarray(params.solid)
    for v in val_scenes:  # unseen: no val floorplan equals a train floorplan
        assert not any(np.array_equal(solid[v], solid[t]) for t in train_scenes)
    again = PointNav(PRESETS["test"]).default_params
    chex.assert_trees_all_equal(params.val, again.val)
    chex.assert_trees_all_equal(params.solid, again.solid)


@pytest.mark.parametrize("preset", ["cpu-small", "cpu-paper-world"])
def test_val_and_test_layouts_are_unlike_every_train_layout_over_seeds(preset):
    # The empty one-room box (one room, no furniture) came up in val and test as a copy of a
    # train scene; now every val/test layout differs from every train one in at least
    # min_layout_difference of its cells.
    for seed in range(5):
        cfg = dataclasses.replace(PRESETS[preset], seed=seed)
        drawn = split_scenes(cfg)
        train = np.stack([scene.solid > 0 for scene, _ in drawn["train"]])
        for split in ("val", "test"):
            assert len(drawn[split]) == getattr(cfg, f"num_{split}_scenes")
            for scene, _ in drawn[split]:
                differ = (train != (scene.solid > 0)).mean(axis=(1, 2))  # independent count
                assert differ.min() >= cfg.min_layout_difference, (preset, seed, split)


# ----------------------------------------------------------------------------- views


def test_grid_view_shows_goal_and_occupancy_where_expected():
    env, params, nav = crafted()
    cfg = env.cfg
    g, gc = cfg.grid_size, cfg.grid_cell_m
    params, goal = with_goal(env, params, nav, (25, 17))
    # Agent facing +x; the goal 1.0 m ahead and 0.5 m to the left (+y).
    pos = goal - np.array([1.0, 0.5])
    state, _ = jitted("init_state")(params, 0, 0, jnp.asarray(pos, jnp.float32), 0.0, goal)
    obs = jitted("grid")(state, params)
    grid = np.asarray(obs["map"][0])
    row = g - 1 - int(round(1.0 / gc))
    col = int(round(g / 2 - 0.5 - 0.5 / gc))
    assert grid[row, col, 1] == 1.0
    ys, xs = np.nonzero(grid[..., 1])
    assert np.all(np.abs(ys - row) + np.abs(xs - col) <= 1) and len(ys) == 5
    rho, phi = np.asarray(obs["goal"][0])
    np.testing.assert_allclose([rho, phi], [math.hypot(1.0, 0.5), math.atan2(0.5, 1.0)], atol=1e-5)
    # Rotating the agent by +90 degrees puts the goal to its right (phi < 0).
    turned = state.replace(heading=jnp.array([math.pi / 2]))
    rho2, phi2 = np.asarray(jitted("grid")(turned, params)["goal"][0])
    np.testing.assert_allclose(phi2, math.atan2(-1.0, 0.5), atol=1e-5)
    # Facing the outer wall from 0.25 m away: far rows are the wall or outside the map (1).
    near_wall = state.replace(pos=jnp.array([[0.45, 2.0]]), heading=jnp.array([math.pi]))
    occ = np.asarray(jitted("grid")(near_wall, params)["map"][0, ..., 0])
    assert np.all(occ[: g - 3] == 1.0)
    assert np.all(occ[-1, g // 2 - 1 : g // 2 + 1] == 0.0)  # the agent's own cells are free


def test_pixels_view_changes_with_pose_and_is_deterministic():
    env = tiny_env()
    params = env.default_params
    view = jitted("pixels")
    state, _ = jitted("reset_eval")(10, params, "val")
    a = np.asarray(view(state, params)["rgb"][0])
    b = np.asarray(view(state, params)["rgb"][0])
    c = np.asarray(view(state.replace(heading=state.heading + 0.5), params)["rgb"][0])
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.std() > 5  # not a blank image
