"""Football 3 vs 1 with keeper: scripted plays with exact outcomes for every rule, the
checkpoint reward, sticky actions, the physics through brax, views and the env contract."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.football import PRESETS, REWARD_STRUCTURES, Football, FootballConfig
from g2p_envs.football import config as C
from g2p_envs.football.env import DIRECTIONS, SHADES, ZONE_THRESHOLDS, direction_action
from g2p_envs.football.physics import BALL, DEFENDER, KEEPER
from g2p_envs.testing import check_env

# No spread: kicks go exactly where they are aimed, so outcomes are exact.
EXACT = dataclasses.replace(PRESETS["test"], short_spread=0.0, long_spread=0.0, high_spread=0.0,
                            shot_spread=0.0, shot_spread_per_m=0.0, start_jitter=0.0)
FAR = ((-40.0, 30.0), (-40.0, -30.0))  # the defender and the keeper out of the way


@functools.cache
def env(cfg: FootballConfig = EXACT) -> Football:
    return Football(cfg)


@functools.cache
def step_fn(cfg: FootballConfig = EXACT):
    return jax.jit(env(cfg).step)


def layout(ours, defender, keeper, owner=0, cfg=EXACT):
    """A state at rest with our players, the defender and the keeper at metres positions."""
    e = env(cfg)
    pos = jnp.array([*ours, defender, keeper, (0.0, 0.0)], jnp.float32)
    return e.init_state(pos, owner)


def play(state, actions, cfg=EXACT, params=None, steps=60):
    """Steps with ``actions(t, state)`` (int32[3]) until the episode ends or ``steps`` pass.
    Returns (states, timesteps) lists, the state before each step first."""
    e = env(cfg)
    params = params or e.default_params
    states, stamps = [state], []
    for t in range(steps):
        state, ts = step_fn(cfg)(jax.random.PRNGKey(t), state, jnp.asarray(actions(t, state),
                                                                            jnp.int32), params)
        states.append(state)
        stamps.append(ts)
        if bool(ts.done):
            break
    return states, stamps


def ends(stamps, reason):
    last = stamps[-1]
    assert bool(last.done)
    got = [name for name in C.END_REASONS if float(last.metrics[f"end_{name}"]) == 1.0]
    assert got == [reason], got


def idle(t, s):
    return [C.IDLE] * 3


def test_a_close_shot_at_an_empty_goal_scores():
    L = EXACT.pitch_length
    s = layout([(L - 8.0, 0.0), (L - 20, 10), (L - 20, -10)], *FAR)
    states, stamps = play(s, lambda t, s: [C.SHOT if t == 0 else C.IDLE, 0, 0])
    ends(stamps, "goal")
    assert float(stamps[-1].reward_parts.success[0]) == 1.0
    assert float(stamps[-1].metrics["score"]) == 1.0
    # 7.3 m from the ball to the line at 25 m/s, 2.5 m a step less the decay: 3 or 4 steps.
    assert 3 <= len(stamps) <= 4


def test_a_slow_shot_straight_at_the_keeper_is_caught():
    cfg = dataclasses.replace(EXACT, shot_speed=10.0)
    L = cfg.pitch_length
    s = layout([(L - 15.0, 0.0), (L - 25, 10), (L - 25, -10)], (-40.0, 30.0), (L - 1.0, 0.0),
               cfg=cfg)
    states, stamps = play(s, lambda t, s: [C.SHOT if t == 0 else C.IDLE, 0, 0], cfg=cfg)
    ends(stamps, "lost")
    assert int(states[-1].owner) == KEEPER
    assert sum(float(ts.reward_parts.success[0]) for ts in stamps) == 0.0


def test_a_fast_shot_at_the_keeper_is_blocked_back():
    L = EXACT.pitch_length
    s = layout([(L - 15.0, 0.0), (L - 25, 10), (L - 25, -10)], (-40.0, 30.0), (L - 1.0, 0.0))
    states, stamps = play(s, lambda t, s: [C.SHOT if t == 0 else C.IDLE, 0, 0], steps=8)
    blocked = next(i for i, st in enumerate(states) if float(st.vel[BALL, 0]) < 0.0)
    assert not bool(stamps[blocked - 1].done)
    assert float(states[blocked].vel[BALL, 0]) == pytest.approx(
        -EXACT.keeper_block_keep * float(states[blocked - 1].vel[BALL, 0])
        * math.exp(-EXACT.dt / EXACT.ball_decay), rel=0.05)


def test_a_shot_at_the_far_post_beats_the_keeper():
    # The sticky direction chooses the post: bottom (+y) shoots at the +y post, top at the -y
    # post. The keeper stands at the -y post: the +y shot scores, the -y one is stopped.
    L = EXACT.pitch_length
    for direction, reason in ((C.BOTTOM_RIGHT, "goal"), (C.TOP_RIGHT, "lost")):
        s = layout([(L - 10.0, 3.0), (L - 25, 10), (L - 25, -10)], (-40.0, 30.0),
                   (L - 1.0, -3.0))
        s = s.replace(direction=s.direction.at[0].set(direction))
        states, stamps = play(s, lambda t, s: [C.SHOT if t == 0 else C.IDLE, 0, 0])
        ends(stamps, reason)


def test_dribbling_over_the_touch_line_is_out_of_play():
    W = EXACT.pitch_width
    s = layout([(0.0, W - 3.0), (-20, 0), (-20, 10)], *FAR)
    states, stamps = play(s, lambda t, s: [C.BOTTOM, 0, 0])
    ends(stamps, "out")
    assert abs(float(states[-1].pos[BALL, 1])) > W
    assert abs(float(states[-2].pos[BALL, 1])) <= W


def test_dribbling_into_the_goal_scores():
    L = EXACT.pitch_length
    s = layout([(L - 4.0, 0.0), (L - 25, 10), (L - 25, -10)], *FAR)
    states, stamps = play(s, lambda t, s: [C.RIGHT, 0, 0])
    ends(stamps, "goal")


def test_the_defenders_tackle_wins_the_ball_and_ends_the_episode():
    e = env()
    s = layout([(0.0, 0.0), (-20, 10), (-20, -10)], (1.1, 0.0), FAR[1])
    sure = e.default_params.replace(tackle_prob=jnp.asarray(1.0))
    states, stamps = play(s, idle, params=sure)
    ends(stamps, "lost")
    assert len(stamps) == 1 and int(states[-1].owner) == DEFENDER
    # Never with tackle probability 0: the defender presses but cannot take the ball.
    never = e.default_params.replace(tackle_prob=jnp.asarray(0.0))
    states, stamps = play(s, idle, params=never, steps=10)
    assert not bool(stamps[-1].done) and int(states[-1].owner) == 0


def test_a_short_pass_reaches_the_team_mate_it_faces():
    s = layout([(0.0, 0.0), (15.0, 0.0), (0.0, 15.0)], *FAR)  # facing +x: p1 is in line
    states, stamps = play(s, lambda t, s: [C.SHORT_PASS if t == 0 else C.IDLE, 0, 0], steps=40)
    owners = [int(st.owner) for st in states]
    assert owners[1] == -1 and 1 in owners and 2 not in owners
    arrived = owners.index(1)
    # The pass left at |d| / decay + arrival speed; it reaches him near the arrival speed.
    speed = float(jnp.linalg.norm(states[arrived - 1].vel[BALL]))
    assert speed == pytest.approx(EXACT.short_arrival, abs=1.5)


def test_the_defender_cuts_out_a_short_pass_but_not_a_high_one():
    ours = [(0.0, 0.0), (16.0, 0.0), (0.0, 15.0)]
    for kick, reason_owner in ((C.SHORT_PASS, DEFENDER), (C.HIGH_PASS, 1)):
        s = layout(ours, (8.0, 0.0), FAR[1])
        never = env().default_params.replace(tackle_prob=jnp.asarray(0.0))
        states, stamps = play(s, lambda t, s, k=kick: [k if t == 0 else C.IDLE, 0, 0],
                              params=never, steps=40)
        owners = [int(st.owner) for st in states]
        assert reason_owner in owners, (kick, owners)
        if kick == C.SHORT_PASS:
            ends(stamps, "lost")


def test_the_kicker_cannot_take_his_own_kick_back_at_once():
    s = layout([(0.0, 0.0), (-20, 10), (-20, -10)], *FAR)
    s = s.replace(facing=s.facing.at[0].set(jnp.array([-1.0, 0.0])))
    states, _ = play(s, lambda t, s: [C.SHORT_PASS if t == 0 else C.IDLE, 0, 0], steps=2)
    assert int(states[1].owner) == -1 and int(states[1].kicker) == 0


@pytest.mark.parametrize("scheme, first_step, total", [("paper", 0.0, 0.3), ("grf", 0.7, 1.0)])
def test_the_checkpoint_reward_pays_each_zone_once(scheme, first_step, total):
    cfg = dataclasses.replace(EXACT, checkpoints=scheme)
    L = cfg.pitch_length
    s = layout([(0.6 * L, 0.0), (0.0, 10), (0.0, -10)], *FAR, cfg=cfg)
    s = s.replace(sprint=s.sprint.at[0].set(True))

    # Forward 20 steps, back 10, forward again into the goal.
    def walk(t, s):
        return [C.RIGHT if t < 20 or t >= 30 else C.LEFT, 0, 0]

    states, stamps = play(s, walk, cfg=cfg, steps=80)
    ends(stamps, "goal")
    paid = [float(ts.reward_parts.progress[0]) for ts in stamps]
    assert paid[0] == pytest.approx(first_step)
    assert sum(paid) == pytest.approx(total)
    assert all(p == 0.0 for p in paid[20:30])  # walking back pays nothing
    assert set(np.round(paid, 6)) <= {0.0, 0.1, 0.2, 0.3, 0.7, first_step}
    # Each zone is paid when the ball is first within its threshold.
    thresholds = ZONE_THRESHOLDS[7:] if scheme == "paper" else ZONE_THRESHOLDS
    for ts, st in zip(stamps, states[1:], strict=True):
        d = float(jnp.linalg.norm(env(cfg).grf_units(st.pos[BALL]) - jnp.array([1.0, 0.0])))
        if not bool(ts.done):
            assert int(st.zones) == sum(th >= d for th in thresholds) or int(st.zones) > sum(
                th >= d for th in thresholds)
    # Reward structures: terminal ignores the checkpoints, shaped adds them.
    assert float(REWARD_STRUCTURES["terminal"](stamps[-1])[0]) == 1.0
    shaped = sum(float(REWARD_STRUCTURES["shaped"](ts)[0]) for ts in stamps)
    assert shaped == pytest.approx(1.0 + total)


def test_sticky_direction_sprint_and_dribble():
    s = layout([(0.0, 0.0), (-20, 10), (-20, -10)], *FAR)
    acts = [C.TOP_RIGHT, C.IDLE, C.SPRINT, C.IDLE, C.IDLE, C.IDLE, C.RELEASE_SPRINT,
            C.DRIBBLE, C.IDLE, C.RELEASE_DIRECTION]
    states, _ = play(s, lambda t, s: [acts[t], 0, 0], steps=len(acts))
    direction = [int(st.direction[0]) for st in states[1:]]
    assert direction == [C.TOP_RIGHT] * 9 + [0]
    assert [bool(st.sprint[0]) for st in states[1:]] == [False, False] + [True] * 4 + [False] * 4
    assert [bool(st.dribble[0]) for st in states[1:]] == [False] * 7 + [True] * 3
    np.testing.assert_allclose(states[-1].facing[0], DIRECTIONS[C.TOP_RIGHT], atol=1e-6)
    # Speeds: sprinting for 4 steps approaches 8 m/s; dribbling with the ball slows to 3.5.
    speed = [float(jnp.linalg.norm(st.vel[0])) for st in states]
    assert speed[6] > 7.0 and speed[6] <= EXACT.sprint_speed + 1e-3
    long_dribble, _ = play(states[8], lambda t, s: [C.IDLE, 0, 0], steps=10)
    assert float(jnp.linalg.norm(long_dribble[-1].vel[0])) == pytest.approx(
        EXACT.dribble_speed, rel=0.02)
    # "top" is -y, GRF's convention.
    assert float(states[-1].pos[0, 1]) < 0.0 and float(states[-1].pos[0, 0]) > 0.0


def test_a_free_ball_decays_exponentially_and_players_do_not_overlap():
    e = env()
    pos = jnp.array([[0.0, 0.0], [0.8, 0.0], [-20, 0], [-40, 30], [-40, -30], [10.0, 10.0]])
    s = e.init_state(pos, owner=-1).replace(
        vel=jnp.zeros((6, 2)).at[BALL].set(jnp.array([10.0, 0.0])))
    s = s.replace(pos=pos)
    target = jnp.zeros((5, 2), jnp.float32)
    p, v = s.pos, s.vel
    advance = jax.jit(e.physics.advance)
    for _ in range(10):
        p, v = advance(p, v, target)
    # Implicit damping per MJX step h: v / (1 + h / decay); 20 steps of 0.05 s.
    want = 10.0 / (1 + 0.05 / EXACT.ball_decay) ** 20
    assert float(v[BALL, 0]) == pytest.approx(want, rel=1e-4)
    assert float(v[BALL, 0]) == pytest.approx(10.0 * math.exp(-1.0 / EXACT.ball_decay), rel=0.01)
    # p0 and p1 started overlapping (0.8 m apart, radii 0.5): the contact pushed them apart.
    assert float(jnp.linalg.norm(p[0] - p[1])) > 0.95


def test_brax_drives_the_physics():
    e = env()
    brax_state = e.physics.reset(jax.random.PRNGKey(0))
    np.testing.assert_allclose(brax_state.obs.reshape(6, 2),
                               e.start_positions()[jnp.array([0, 1, 2, 3, 4, 5])], atol=1e-5)
    moved = e.physics.step(brax_state, jnp.ones((10,)))
    assert float(moved.obs[0]) > float(brax_state.obs[0])


def test_direction_action_is_the_nearest_of_the_eight():
    vs = jnp.array([[1.0, 0.0], [1.0, -1.0], [0.0, -1.0], [-1.0, 0.1], [0.0, 0.0]])
    got = direction_action(vs).tolist()
    assert got == [C.RIGHT, C.TOP_RIGHT, C.TOP, C.LEFT, C.RELEASE_DIRECTION]


def test_views():
    e = env()
    s = layout([(30.0, 0.0), (40.0, 10.0), (40.0, -10.0)], (45.0, 0.0), (53.4, 0.0))
    p = e.default_params
    vec = e.view("grid", s, p)["vec"]
    assert vec.shape == (3, 48) and vec.dtype == jnp.float32
    units = e.grf_units
    # Player 1 sees the ball relative to him and that his first team-mate (player 0) owns it.
    np.testing.assert_allclose(vec[1, 22:24], units(s.pos[BALL] - s.pos[1]), atol=1e-6)
    np.testing.assert_allclose(vec[1, 6:8], units(s.pos[0] - s.pos[1]), atol=1e-6)
    np.testing.assert_allclose(vec[1, 28:34], [0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(vec[0, 28:34], [0, 1, 0, 0, 0, 0])
    image = e.view("pixels", s, p)["image"]
    cfg = e.cfg
    assert image.shape == (3, cfg.image_height, cfg.image_width, 1) and image.dtype == jnp.uint8
    for i in (1, 2):  # (player 0's pixel holds the ball he owns)
        x, y = float(s.pos[i, 0]), float(s.pos[i, 1])
        col = int((x / cfg.pitch_length + 1) / 2 * cfg.image_width)
        row = int((y / (0.444 * cfg.y_scale) + 1) / 2 * cfg.image_height)  # row 0: -y
        assert int(image[i, row, col, 0]) == SHADES["self"]
        assert int(image[3 - i, row, col, 0]) == SHADES["ours"]
    # The controlled player is marked by a halo that the ball on his feet does not hide.
    assert int((image[0] == SHADES["self"]).sum()) >= 4
    assert int((image[0] == SHADES["theirs"]).sum()) > 0
    assert int((image[0] == SHADES["ball"]).sum()) > 0


def test_the_scripted_attack_scores_val_episode_0():
    # The episode of results/football/views (the paper preset's val episode 0; the test
    # preset's starts are the same draws): the owner sprints first, and the attack scores.
    cfg = PRESETS["test"]
    e = env(cfg)
    s, _ = e.reset_eval(jnp.int32(0), e.default_params)
    act = jax.jit(e.oracle_action)
    a = act(s, e.default_params)
    assert a.shape == (3,) and a.dtype == jnp.int32 and int(a[0]) == C.SPRINT
    states, stamps = play(s, lambda t, s: act(s, e.default_params), cfg=cfg, steps=60)
    ends(stamps, "goal")
    assert len(stamps) == 31


def test_bad_config():
    with pytest.raises(ValueError, match="checkpoint"):
        FootballConfig(checkpoints="five")
    with pytest.raises(ValueError, match="contact_timeconst"):
        FootballConfig(contact_timeconst=0.01)


def test_check_env():
    e = env(PRESETS["test"])
    check_env(e, e.default_params.replace(max_steps=jnp.asarray(3, jnp.int32)), num_steps=3)
