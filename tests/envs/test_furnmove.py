"""FurnMove's rules, rewards, metrics and views, pinned by scripted steps with exact outcomes
in a hand-made open room, and by brute-force oracles written independently of the env."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.core import EpisodeStats, TimeStep
from g2p_envs.furnmove import PRESETS, REWARD_STRUCTURES, FurnMove, coordination_type
from g2p_envs.furnmove import env as fm
from g2p_envs.furnmove.rooms import TV_OFFSETS, build_split, ring_offsets, tv_ok_masks
from g2p_envs.testing import check_env

N, E, S, W = range(4)
STEP = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)])


@pytest.fixture(scope="module")
def env() -> FurnMove:
    return FurnMove(PRESETS["test"])


@pytest.fixture(scope="module")
def open_params(env):
    """Room 0 replaced by an empty 10 x 10 room (interior cells 1..10) inside the 12 x 12 grid."""
    p = env.default_params
    g = env.grid
    free = np.zeros((g, g), bool)
    free[1:11, 1:11] = True
    all_free = np.asarray(p.free).copy()
    all_free[0] = free
    tv_ok = np.asarray(p.tv_ok).copy()
    tv_ok[0] = tv_ok_masks(free)
    furniture = np.asarray(p.furniture).copy()
    furniture[0] = False
    return p.replace(free=jnp.asarray(all_free), tv_ok=jnp.asarray(tv_ok),
                     furniture=jnp.asarray(furniture))


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


def state(env, tv, agents, dresser=(10, 10, 0)):
    return env.init_state(0, dresser, tv, agents)


def do(step, s, params, a0, a1):
    return step(jax.random.PRNGKey(0), s, jnp.array([a0, a1], jnp.int32), params)


def indep(ts: TimeStep) -> list[float]:
    return np.round(np.asarray(ts.reward_parts.indep, np.float64), 6).tolist()


# ------------------------------------------------------------------------ coordination
# The ring of a TV at (5, 5), rotation 0 (its cells: y = 6, x 4..6; y = 5 and 4, x 3..7): the
# 16 cells within 3.04 cells of (5, 5) and off the TV.
RING_55 = {(5, 8), (5, 7), (4, 7), (6, 7), (3, 7), (7, 7), (3, 6), (7, 6), (2, 5), (8, 5),
           (5, 3), (4, 3), (6, 3), (3, 3), (7, 3), (5, 2)}


def test_ring_of_a_tv(env):
    g = np.stack(np.meshgrid(np.arange(12), np.arange(12), indexing="ij"), -1)
    ring = np.asarray(env.in_ring(jnp.asarray(g), jnp.array([5, 5, 0])))
    assert {tuple(c) for c in np.argwhere(ring)} == RING_55


def oracle_type(a0: int, a1: int, r0: int, r1: int) -> int:
    """Coordination from the rules' text, independently of the env's vectorised version."""
    individual = {0, 1, 2, 3}
    if a0 in individual and a1 in individual:
        return 0 if 3 in (a0, a1) else -1
    groups = {"with": range(4, 8), "turn": (8,), "tv": range(9, 13)}
    kind = {a: k for k, acts in groups.items() for a in acts}
    if a0 in individual or a1 in individual or kind[a0] != kind[a1]:
        return -1
    if kind[a0] == "turn":
        return 5
    base = 4 if kind[a0] == "with" else 9
    d0, d1 = (a0 - base + r0) % 4, (a1 - base + r1) % 4
    if d0 != d1:
        return -1
    return (1 if kind[a0] == "with" else 6) + d0


def test_coordination_types_match_the_rules_for_every_pair_and_rotation():
    a = np.arange(13)
    for r0, r1 in itertools.product(range(4), range(4)):
        got = np.asarray(coordination_type(jnp.asarray(a[:, None]), jnp.asarray(a[None, :]),
                                           r0, r1))
        want = np.array([[oracle_type(x, y, r0, r1) for y in a] for x in a])
        np.testing.assert_array_equal(got, want)
        # 7 valid individual pairs (at least one Pass) and 9 valid object actions.
        assert (got == 0).sum() == 7 and (got > 0).sum() == 9


def test_coordination_hook_is_the_table_at_the_agents_rotations(env, open_params):
    s = state(env, (5, 5, 0), [(5, 8, E), (1, 5, S)])
    m = np.asarray(env.coordination(s, open_params)).reshape(13, 13)
    assert m[fm.MOVE_WITH_BACK, fm.MOVE_WITH_RIGHT] == 1 + W  # east's back = south's right
    assert m[fm.MOVE_WITH_AHEAD, fm.MOVE_WITH_LEFT] == 1 + E  # east's ahead = south's left
    assert m[fm.MOVE_WITH_AHEAD, fm.MOVE_WITH_AHEAD] == -1


# ------------------------------------------------------------------------ individual actions
def test_pass_pair_moves_and_turns_one_agent(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 8, N), (2, 5, N)])
    s1, ts = do(step, s, open_params, fm.PASS, fm.ROTATE_LEFT)
    assert s1.agents.tolist() == [[5, 8, N], [2, 5, W]]
    assert indep(ts) == [-0.01, -0.01]
    s2, ts = do(step, s1, open_params, fm.ROTATE_RIGHT, fm.PASS)
    assert s2.agents.tolist() == [[5, 8, E], [2, 5, W]]
    # Agent 1 at (4, 3) facing west steps to (3, 3), another ring cell.
    s = state(env, (5, 5, 0), [(5, 8, N), (4, 3, W)])
    s3, ts = do(step, s, open_params, fm.PASS, fm.MOVE_AHEAD)
    assert s3.agents.tolist() == [[5, 8, N], [3, 3, W]]
    assert indep(ts) == [-0.01, -0.01]
    s4, ts = do(step, s, open_params, fm.PASS, fm.PASS)
    assert s4.agents.tolist() == s.agents.tolist() and indep(ts) == [-0.01, -0.01]


def test_move_ahead_blocked_by_the_ring_the_wall_and_the_separation_rule(env, open_params,
                                                                           step):
    # Leaving the ring: agent 0 at (5, 8), 3 cells north of the TV's centre, moves north.
    s = state(env, (5, 5, 0), [(5, 8, N), (2, 5, N)])
    s1, ts = do(step, s, open_params, fm.MOVE_AHEAD, fm.PASS)
    assert s1.agents.tolist() == s.agents.tolist()
    assert indep(ts) == [-0.03, -0.01]
    failed = np.round(np.asarray(ts.reward_parts.terms["failed_action"], np.float64), 6)
    assert failed.tolist() == [-0.02, 0.0]
    # Onto the TV: agent 1 at (3, 3) facing north.
    s = state(env, (5, 5, 0), [(5, 8, N), (3, 3, N)])
    s1, ts = do(step, s, open_params, fm.PASS, fm.MOVE_AHEAD)
    assert s1.agents.tolist() == s.agents.tolist() and indep(ts) == [-0.01, -0.03]
    # A wall: the TV at (3, 5), agent 1 on its ring at (1, 6) facing west (x = 0 is wall).
    s = state(env, (3, 5, 0), [(3, 8, N), (1, 6, W)])
    s1, ts = do(step, s, open_params, fm.PASS, fm.MOVE_AHEAD)
    assert s1.agents.tolist() == s.agents.tolist() and indep(ts) == [-0.01, -0.03]
    # Separation: agent 0 at (4, 7) moving east to (5, 7) would be next to agent 1 at (6, 7).
    s = state(env, (5, 5, 0), [(4, 7, E), (6, 7, N)])
    s1, ts = do(step, s, open_params, fm.MOVE_AHEAD, fm.PASS)
    assert s1.agents.tolist() == s.agents.tolist() and indep(ts) == [-0.03, -0.01]
    # The same move with agent 1 at (7, 6), two cells from (5, 7), succeeds.
    s = state(env, (5, 5, 0), [(4, 7, E), (7, 6, N)])
    s1, ts = do(step, s, open_params, fm.MOVE_AHEAD, fm.PASS)
    assert s1.agents[0].tolist() == [5, 7, E] and indep(ts) == [-0.01, -0.01]


def test_two_non_pass_individual_actions_fail_coordination(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 8, N), (2, 5, N)])
    for a0, a1 in itertools.product((0, 1, 2), repeat=2):
        s1, ts = do(step, s, open_params, a0, a1)
        assert s1.agents.tolist() == s.agents.tolist() and s1.tv.tolist() == s.tv.tolist()
        assert indep(ts) == [-0.11, -0.11]
        assert not bool(s1.visited.any())  # an uncoordinated step marks nothing


# ------------------------------------------------------------------------ object actions
@pytest.mark.parametrize("kind", ["with", "tv"])
def test_object_moves_need_the_same_absolute_direction_for_every_pair_of_rotations(
        env, open_params, step, kind):
    base = fm.MOVE_WITH_AHEAD if kind == "with" else fm.MOVE_TV_AHEAD
    tv = (5, 5, 0)
    for r0, r1, d in itertools.product(range(4), range(4), range(4)):
        s = state(env, tv, [(5, 7, r0), (5, 3, r1)])  # north and south of the TV
        a0, a1 = base + (d - r0) % 4, base + (d - r1) % 4
        s1, ts = do(step, s, open_params, a0, a1)
        new_tv = [5 + STEP[d][0], 5 + STEP[d][1], 0]
        if kind == "with":
            want = [[5 + STEP[d][0], 7 + STEP[d][1], r0], [5 + STEP[d][0], 3 + STEP[d][1], r1]]
        else:
            want = s.agents.tolist()
        # Moving the TV alone north or south puts it on an agent (off its ring).
        if kind == "with" or d in (E, W):
            assert (s1.tv.tolist(), s1.agents.tolist()) == (new_tv, want), (r0, r1, d)
            assert indep(ts) == [-0.01, -0.01]
        else:
            assert (s1.tv.tolist(), s1.agents.tolist()) == (list(tv), want), (r0, r1, d)
            assert indep(ts) == [-0.03, -0.03]
        # A mismatched direction is an uncoordinated pair.
        s2, ts = do(step, s, open_params, a0, base + (d + 1 - r1) % 4)
        assert s2.tv.tolist() == list(tv) and indep(ts) == [-0.11, -0.11]


def test_moving_the_tv_alone_fails_when_an_agent_leaves_its_ring(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 7, N), (5, 3, N)])
    # South: the TV's cells at y = 3 would cover agent 1.
    s1, ts = do(step, s, open_params, fm.MOVE_TV_BACK, fm.MOVE_TV_BACK)
    assert s1.tv.tolist() == [5, 5, 0] and indep(ts) == [-0.03, -0.03]
    assert bool(s1.visited[5, 5])  # a coordinated step, failed, still marks the position
    # East: with the TV's centre at (6, 5) and (7, 5) agent 0 at (5, 7) is 1 and 2 cells west
    # and 2 north (in the ring); at (8, 5) it would be sqrt(9 + 4) cells away (out).
    s1, _ = do(step, s, open_params, fm.MOVE_TV_RIGHT, fm.MOVE_TV_RIGHT)
    s2, _ = do(step, s1, open_params, fm.MOVE_TV_RIGHT, fm.MOVE_TV_RIGHT)
    s3, ts = do(step, s2, open_params, fm.MOVE_TV_RIGHT, fm.MOVE_TV_RIGHT)
    assert [s1.tv[0], s2.tv[0], s3.tv[0]] == [6, 7, 7] and indep(ts) == [-0.03, -0.03]


def test_moving_everything_is_blocked_by_walls_and_by_the_dresser_for_agents(env, open_params,
                                                                             step):
    # TV anchor at x = 3: its 5-cell rows span x = 1..5; one step west puts x = 0 (wall) under it.
    s = state(env, (3, 5, 0), [(3, 7, N), (3, 3, N)])
    s1, ts = do(step, s, open_params, fm.MOVE_WITH_LEFT, fm.MOVE_WITH_LEFT)
    assert s1.tv.tolist() == [3, 5, 0] and indep(ts) == [-0.03, -0.03]
    # Agent 0 would step onto the dresser (centre (3, 9), cells x 1..5, y 8..10).
    s = state(env, (3, 5, 0), [(3, 7, N), (3, 3, N)], dresser=(3, 9, 0))
    s1, ts = do(step, s, open_params, fm.MOVE_WITH_AHEAD, fm.MOVE_WITH_AHEAD)
    assert s1.tv.tolist() == [3, 5, 0] and indep(ts) == [-0.03, -0.03]
    # The dresser never blocks the TV: with the dresser at (3, 2) (cells y 1..3) the TV moves
    # south alone onto it, agents (3, 7) and (1, 6) staying in its ring.
    s = state(env, (3, 5, 0), [(3, 7, N), (1, 6, N)], dresser=(3, 2, 0))
    s1, ts = do(step, s, open_params, fm.MOVE_TV_BACK, fm.MOVE_TV_BACK)
    assert s1.tv.tolist() == [3, 4, 0] and indep(ts) == [-0.01, -0.01]
    assert bool(env.in_tv(jnp.array([3, 3]), s1.tv)) and bool(env.in_dresser(jnp.array([3, 3]),
                                                                             s1.dresser))


def test_turning_the_lifted_tv(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 8, N), (5, 2, N)])
    s1, ts = do(step, s, open_params, fm.ROTATE_TV, fm.ROTATE_TV)
    assert s1.tv.tolist() == [5, 5, 1] and indep(ts) == [-0.01, -0.01]
    # Turned clockwise: the 3-cell row faces east, the 5-cell rows run north-south.
    g = np.stack(np.meshgrid(np.arange(12), np.arange(12), indexing="ij"), -1)
    cells = {tuple(c) for c in np.argwhere(np.asarray(env.in_tv(jnp.asarray(g), s1.tv)))}
    assert cells == {(6, 4), (6, 5), (6, 6)} | {(x, y) for x in (4, 5) for y in range(3, 8)}
    assert cells == {tuple(c) for c in (TV_OFFSETS[1] + [5, 5])}
    # Four turns come back to the start.
    s4 = s1
    for _ in range(3):
        s4, _ = do(step, s4, open_params, fm.ROTATE_TV, fm.ROTATE_TV)
    assert s4.tv.tolist() == [5, 5, 0]
    # An agent at (5, 7), north of the 3-cell row, would be covered after the turn.
    s = state(env, (5, 5, 0), [(5, 7, N), (5, 2, N)])
    s1, ts = do(step, s, open_params, fm.ROTATE_TV, fm.ROTATE_TV)
    assert s1.tv.tolist() == [5, 5, 0] and indep(ts) == [-0.03, -0.03]


def test_a_lone_object_action_beside_a_pass_costs_only_its_agent(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 8, N), (5, 2, N)])
    for a in range(4, 13):
        s1, ts = do(step, s, open_params, a, fm.PASS)
        assert s1.tv.tolist() == [5, 5, 0] and indep(ts) == [-0.03, -0.01]
        s1, ts = do(step, s, open_params, fm.PASS, a)
        assert indep(ts) == [-0.01, -0.03]
        s1, ts = do(step, s, open_params, fm.MOVE_AHEAD, a)  # not Pass: coordination fails
        assert indep(ts) == [-0.11, -0.11]


# ------------------------------------------------------------------------ episode end
def test_success_progress_md_spl_and_the_time_limit(env, open_params, step):
    # TV centre (5, 4), dresser centre (5, 9): S0 = 5 steps; success within 1 (0.25 <= 0.26 m).
    # The agents stand 3 cells west and east of the TV and carry it north.
    start = state(env, (5, 4, 0), [(2, 4, N), (8, 4, N)], dresser=(5, 9, 0))
    assert int(start.start_distance) == 5
    s, progress, done = start, [], []
    # Two failed steps first (agent 1's MoveAhead would leave the ring).
    for a0, a1 in [(fm.PASS, fm.MOVE_AHEAD)] * 2 + [(fm.MOVE_WITH_AHEAD,) * 2] * 4:
        s, ts = do(step, s, open_params, a0, a1)
        progress.append(float(ts.reward_parts.progress[0]))
        done.append(bool(ts.terminated))
    assert s.tv.tolist() == [5, 8, 0] and s.agents[:, :2].tolist() == [[2, 8], [8, 8]]
    assert progress == [0, 0, 1, 1, 1, 1] and done == [False] * 5 + [True]
    assert not bool(ts.truncated) and float(ts.reward_parts.success[0]) == 1.0
    assert float(REWARD_STRUCTURES["shaped"](ts)[0]) == pytest.approx(1.0 + 1.0 - 0.01)
    assert float(REWARD_STRUCTURES["terminal"](ts)[0]) == pytest.approx(1.0 - 0.01)
    # MD-SPL: S0 = 5, P = 6 joint steps; episode length in agent steps.
    m = ts.metrics
    assert float(m["success"]) == 1.0 and float(m["ep_length"]) == 12.0
    assert float(m["md_spl"]) == pytest.approx((5 + 1e-4) / (6 + 1e-4))
    assert float(m["final_distance"]) == pytest.approx(0.25)
    # Visited: the TV's positions after each coordinated step (the failed MoveAheads were
    # coordinated too: the start is marked by them), never others.
    assert {tuple(c) for c in np.argwhere(np.asarray(s.visited))} == {(5, y) for y in range(4, 9)}
    # The time limit truncates.
    short = open_params.replace(max_steps=jnp.asarray(2, jnp.int32))
    s, ts = do(step, start, short, fm.PASS, fm.PASS)
    assert not bool(ts.truncated)
    s, ts = do(step, s, short, fm.PASS, fm.PASS)
    assert bool(ts.truncated) and not bool(ts.terminated) and float(ts.metrics["md_spl"]) == 0.0
    assert float(ts.metrics["final_distance"]) == pytest.approx(1.25)


def test_the_oracle_takes_a_step_that_brings_the_tv_closest(env, open_params, step):
    # From the success test's start: carrying everything north is the only way closer.
    s = state(env, (5, 4, 0), [(2, 4, N), (8, 4, N)], dresser=(5, 9, 0))
    action = env.oracle_action(s, open_params)
    assert action.dtype == jnp.int32 and action.shape == (2,)
    s1, ts = do(step, s, open_params, *[int(a) for a in action])
    assert s1.tv.tolist() == [5, 5, 0] and float(ts.reward_parts.progress[0]) == 1.0
    # Playing it to the end solves the episode in S0 - 1 = 4 joint steps.
    for _ in range(3):
        s1, ts = do(step, s1, open_params, *[int(a) for a in env.oracle_action(s1, open_params)])
    assert bool(ts.terminated) and float(ts.metrics["success"]) == 1.0
    np.testing.assert_array_equal(env.oracle_action(s, open_params), action)  # deterministic


def test_the_appendix_structure_drops_only_the_failed_action_penalty(env, open_params, step):
    s = state(env, (5, 5, 0), [(5, 8, N), (2, 5, N)])
    wrapped = EpisodeStats(env, REWARD_STRUCTURES["terminal_no_failed_action"])
    ws, _ = wrapped.reset(jax.random.PRNGKey(0), open_params)
    ws = ws.replace(env_state=s)
    _, ts = wrapped.step(jax.random.PRNGKey(0), ws, jnp.array([fm.MOVE_AHEAD, fm.PASS]),
                         open_params)
    assert np.round(np.asarray(ts.reward, np.float64), 6).tolist() == [-0.01, -0.01]
    _, ts = wrapped.step(jax.random.PRNGKey(0), ws, jnp.array([fm.MOVE_AHEAD, fm.ROTATE_LEFT]),
                         open_params)
    assert np.round(np.asarray(ts.reward, np.float64), 6).tolist() == [-0.11, -0.11]


# ------------------------------------------------------------------------ views
def test_grid_view_is_egocentric(env, open_params):
    s = state(env, (5, 5, 0), [(5, 8, S), (5, 2, N)], dresser=(8, 9, 1))
    cells = np.asarray(env.grid_view(s, open_params))
    v = 15
    assert cells.shape == (2, v, v, 9)
    # Agent 0 faces south from (5, 8): the TV's centre (5, 5) is 3 rows up the middle column,
    # and the whole TV (y 4..6, x 3..7) is in view.
    assert cells[0, v - 1 - 3, 7, 7] == 1
    assert cells[0, :, :, 7].sum() == 13
    # Facing south, its right is west: the TV's cell (3, 5) is 3 ahead, 2 to the right.
    assert cells[0, v - 1 - 3, 7 + 2, 7] == 1 and cells[0, v - 1 - 3, 7 - 3, 7] == 0
    # Each sees the other 6 cells ahead, turned round: relative rotation 2 (channel 3 + 2).
    for i in range(2):
        assert cells[i, v - 1 - 6, 7, 5] == 1 and cells[i, :, :, 3:7].sum() == 1
    assert cells[1, v - 1, 7, 1] == 1  # its own cell is standable
    # Agent 1 (facing north from (5, 2)) sees all 15 dresser cells (x 7..9, y 7..11).
    assert cells[1, :, :, 8].sum() == 15
    # Channel 0: where the TV's centre may stand at rotation 0 (x 3..8, y 2..9 of the open
    # room), seen by agent 1 over x 0..10 ahead and y 2..16: 6 x 8 cells.
    assert cells[1, :, :, 0].sum() == 48
    s2, _ = env.step(jax.random.PRNGKey(0), s, jnp.array([fm.ROTATE_TV, fm.ROTATE_TV]),
                     open_params)
    assert np.asarray(env.grid_view(s2, open_params))[1, v - 1 - 3, 7, 2] == 1  # visited


def test_pixel_view_shows_the_tv_dresser_and_the_other_agent(env, open_params):
    names = list(fm.MATERIALS) + ["floor", "floor 2", "ceiling"]
    colours = np.array([c for c, _, _ in fm.MATERIALS.values()]
                       + [(95, 95, 100), (80, 80, 85), (235, 235, 235)], float)
    unit = colours / np.linalg.norm(colours, axis=1, keepdims=True)
    cos = unit @ unit.T
    for name in ("tv", "dresser", "agent"):  # each hue apart from every other colour
        i = names.index(name)
        assert (np.delete(cos[i], i) < 0.99).all(), name

    def has(img, name):
        # Shaded by face and fog: the colour's direction, not its exact value.
        colour = np.array(fm.MATERIALS[name][0], float)
        flat = img.reshape(-1, 3).astype(float)
        c = flat @ colour / (np.linalg.norm(flat, axis=1) * np.linalg.norm(colour) + 1e-9)
        return int((c > 0.998).sum())

    s = state(env, (5, 5, 0), [(5, 8, S), (5, 2, N)], dresser=(5, 10, 0))
    rgb = np.asarray(env.images(s, open_params))
    assert rgb.shape == (2, 24, 24, 3) and rgb.dtype == np.uint8
    # Agent 0 looks south at the TV and, over it, agent 1; the dresser is behind it.
    assert has(rgb[0], "tv") > 0 and has(rgb[0], "agent") > 0 and has(rgb[0], "dresser") == 0
    assert has(rgb[1], "tv") > 0 and has(rgb[1], "agent") > 0
    # With the TV moved out from between them, agent 1 sees more of agent 0 and less TV.
    aside = s.replace(tv=jnp.array([8, 5, 0]))
    rgb_aside = np.asarray(env.images(aside, open_params))
    assert has(rgb_aside[1], "agent") > has(rgb[1], "agent")
    assert has(rgb_aside[1], "tv") < has(rgb[1], "tv")


def test_env_contract(env):
    check_env(env, env.default_params.replace(max_steps=jnp.asarray(3, jnp.int32)), num_steps=4)


# ------------------------------------------------------------------------ rooms and episodes
def test_episodes_keep_the_rules_and_splits_differ():
    cfg = PRESETS["test"]
    rooms, ep = build_split(cfg, "train")
    val_rooms, _ = build_split(cfg, "val")
    assert not any(np.array_equal(a, b) for a in rooms.free for b in val_rooms.free)
    ring = ring_offsets(cfg)
    for i in range(len(ep.room)):
        free = rooms.free[ep.room[i]]
        (tx, ty, r), (dx, dy, _) = ep.tv[i], ep.dresser[i]
        assert rooms.tv_ok[ep.room[i], r, tx, ty]
        tv_cells = {tuple(c) for c in TV_OFFSETS[r] + [tx, ty]}
        assert abs(tx - dx) + abs(ty - dy) >= cfg.min_start_distance
        a, b = ep.agents[i]
        assert np.abs(a[:2] - b[:2]).max() >= 2
        for agent in (a, b):
            off = agent[:2] - [tx, ty]
            assert any((off == o).all() for o in ring) and tuple(agent[:2]) not in tv_cells
            assert free[agent[0], agent[1]]
