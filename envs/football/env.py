"""Football "3 vs 1 with keeper": three learning players against a scripted defender and keeper.

The agent axis is our three players (the paper controls all three, one action each). Physics
(bodies on the plane, damping, player contacts) is MJX through brax
(:mod:`g2p_envs.football.physics`); the game is rules on top, applied every 0.1 s step in this
order:

1. **Sticky actions** (GRF's): a direction (actions 1-8) holds until another direction or
   ``release_direction``; ``sprint`` and ``dribble`` hold until released. ``idle`` changes
   nothing. A player faces his last direction (at the start: the attacked goal, +x).
2. **Kicks**, by the ball's owner only: ``short_pass``, ``long_pass`` and ``high_pass`` go to the
   team-mate best in line with the passer's facing, aimed at where he will be in 0.5 s, at the
   speed that brings the ball to him at ``*_arrival`` m/s (the free ball's speed decays as
   exp(-t / ball_decay)), with Gaussian spread; a high pass flies over the defender for
   ``high_flight`` s. ``shot``: towards the goal at ``shot_speed``, aimed at the post side of
   the passer's sticky direction (top: -y post, bottom: +y post, otherwise the centre), spread
   growing with the distance. The kicker cannot take the ball back for ``kick_cooldown`` steps.
   ``sliding`` (a tackle by a player without the ball) has no use here: an opponent who wins
   the ball ends the episode at once, so there is nothing to slide for; it moves like
   ``idle``.
3. **Movement**: our players servo to their sticky direction at 8 m/s sprinting, 3.5 m/s
   dribbling with the ball, 5 m/s otherwise (0 without a direction). The defender runs at the
   ball's owner (or the free ball) at ``defender_speed``. The keeper stands 1 m before his goal
   line at the ball's y (within the posts) and runs at the ball once it is within
   ``keeper_out_distance`` of the goal centre.
4. **Physics**: ``substeps`` MJX steps. An owned ball sits ``ball_offset`` ahead of its owner.
5. **The free ball** moves along the segment from its last to its new position. The first of
   these events along it happens: a goal (it crosses x = +1 between the posts); the keeper
   (it passes within ``keeper_reach``: slower than ``keeper_catch_speed`` he catches it, which
   ends the episode as lost possession; faster, he blocks it: it bounces back with
   ``keeper_block_keep`` of its speed); the defender (within ``intercept_radius``, unless in
   high flight: lost possession); one of our players (within ``control_radius``: he owns it).
   Otherwise, past a touch line or the goal line outside the posts it is out of play.
6. **Tackles**: an opponent within ``tackle_radius`` of our owner wins the ball with
   probability ``tackle_prob`` per step (lost possession).

Episodes end on a goal, the ball out of play, lost possession or after ``max_steps`` (GRF's
400). Rewards (shared by the three players): ``success`` 1 for a goal; ``progress`` the
checkpoint reward, 0.1 per zone of the ball's distance d (GRF units) to the goal centre that
our side first enters with the ball owned, zone k entered at d <= 0.99 - 0.0889 k (GRF's
wrapper; on a goal the remaining zones are paid). ``checkpoints="grf"`` pays GRF's ten zones
(the start, at d = 0.38, is inside seven, paid on the first step); ``"paper"`` pays the three
between the start and the goal (k = 7, 8, 9), which is the paper's "three zones". Metrics:
``score`` (goals in the episode), ``end_goal``/``end_out``/``end_lost``/``end_time`` (why it
ended) and ``checkpoints`` (zones paid), valid on the last step.

Views of one state:

- ``grid``: per player a vector f32[48] (:meth:`Football.vector_obs`): his position, velocity
  and facing; every other body's position and velocity relative to him (team-mates, defender,
  keeper, ball); the goal relative to him; who owns the ball; his sticky direction, sprint and
  dribble; the high-flight and kick-cooldown states; the time.
- ``pixels``: per player a grayscale top-down frame uint8[H, W, 1] (GRF's super mini map's
  area, x in [-1, 1], y in [-0.444, 0.444], 96 x 72 by default, row 0 at GRF's top, -y): our
  players 120, theirs 200, the ball 255, the player the agent controls 60 (with a halo one
  pixel wider than him, so that the ball at his feet never hides him).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env, RewardParts, TimeStep, eval_episode_key
from g2p_envs.football import config as C
from g2p_envs.football.config import FootballConfig
from g2p_envs.football.physics import BALL, DEFENDER, KEEPER, NUM_PLAYERS, FootballPhysics
from g2p_envs.render import raster

NUM_OURS = 3
NO_OWNER = -1

# Unit vectors of GRF's directions 1..8 (index 0: none); "top" is -y.
_DIAG = 0.5 ** 0.5
DIRECTIONS = jnp.array([
    [0.0, 0.0], [-1.0, 0.0], [-_DIAG, -_DIAG], [0.0, -1.0], [_DIAG, -_DIAG],
    [1.0, 0.0], [_DIAG, _DIAG], [0.0, 1.0], [-_DIAG, _DIAG],
], jnp.float32)
# GRF's checkpoint thresholds on the ball's distance to the goal centre (GRF units).
ZONE_THRESHOLDS = tuple(0.99 - 0.8 * k / 9 for k in range(10))
ZONE_REWARD = 0.1
SHADES = {"ours": 120, "theirs": 200, "ball": 255, "self": 60}
OBS_SIZE = 48
# Each of our players' two team-mates, in index order: MATES[i] = the others of 0, 1, 2.
MATES = jnp.array([[1, 2], [0, 2], [0, 1]], jnp.int32)


class FootballState(struct.PyTreeNode):
    """pos, vel: f32[6, 2] metres and m/s of p0-p2 (ours), the defender, the keeper, the ball;
    owner: int32[] the ball's owner (0-4, or -1); direction: int32[3] sticky direction (0: none,
    1-8); sprint, dribble: bool[3]; facing: f32[3, 2] unit vectors; kicker: int32[] the last
    kicker (-1 none) and cooldown: int32[] steps before he may own the ball again; flight:
    int32[] steps of high flight left; zones: int32[] checkpoint zones paid; t: int32[]."""

    pos: jax.Array
    vel: jax.Array
    owner: jax.Array
    direction: jax.Array
    sprint: jax.Array
    dribble: jax.Array
    facing: jax.Array
    kicker: jax.Array
    cooldown: jax.Array
    flight: jax.Array
    zones: jax.Array
    t: jax.Array


class FootballParams(struct.PyTreeNode):
    max_steps: jax.Array  # int32[]
    tackle_prob: jax.Array  # f32[]


def _unit(v: jax.Array) -> jax.Array:
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return jnp.where(n > 1e-9, v / jnp.maximum(n, 1e-9), 0.0)


def segment_closest(p0: jax.Array, p1: jax.Array, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Closest approach of the segment p0 -> p1 (f32[2] each) to points q f32[..., 2]:
    (fraction s in [0, 1] along the segment, distance), f32[...] each."""
    d = p1 - p0
    s = jnp.clip(((q - p0) @ d) / jnp.maximum(d @ d, 1e-12), 0.0, 1.0)
    closest = p0 + s[..., None] * d
    return s, jnp.linalg.norm(q - closest, axis=-1)


def direction_action(v: jax.Array) -> jax.Array:
    """int32[...]: GRF's direction action (1-8) nearest the vectors v f32[..., 2];
    ``release_direction`` where v is (nearly) zero."""
    cos = _unit(v) @ DIRECTIONS[1:].T  # [..., 8]
    best = jnp.argmax(cos, axis=-1) + 1
    return jnp.where(jnp.linalg.norm(v, axis=-1) > 1e-6, best,
                     C.RELEASE_DIRECTION).astype(jnp.int32)


class Football(Env):
    """GRF's academy scenario "3 vs 1 with keeper" on MJX physics with rules on top."""

    view_names = ("grid", "pixels")
    num_agents = NUM_OURS
    num_actions = C.NUM_ACTIONS
    eval_block_size = 64

    def __init__(self, cfg: FootballConfig):
        self.cfg = cfg
        self.physics = FootballPhysics(cfg)
        self.max_steps = cfg.max_steps
        first = 0 if cfg.checkpoints == "grf" else 7
        self.zone_thresholds = jnp.array(ZONE_THRESHOLDS[first:], jnp.float32)

    @property
    def default_params(self) -> FootballParams:
        return FootballParams(max_steps=jnp.asarray(self.cfg.max_steps, jnp.int32),
                              tackle_prob=jnp.asarray(self.cfg.tackle_prob, jnp.float32))

    # ------------------------------------------------------------------ episodes
    def metres(self, xy) -> jax.Array:
        """GRF units -> metres: f32[..., 2]."""
        return jnp.asarray(xy, jnp.float32) * jnp.array([self.cfg.x_scale, self.cfg.y_scale])

    def grf_units(self, xy: jax.Array) -> jax.Array:
        """Metres -> GRF units: f32[..., 2]."""
        return xy / jnp.array([self.cfg.x_scale, self.cfg.y_scale], jnp.float32)

    def start_positions(self) -> jax.Array:
        """f32[6, 2] metres: the scenario's bodies (ours, defender, keeper, ball), unjittered."""
        cfg = self.cfg
        return self.metres([*cfg.our_start, cfg.defender_start, cfg.keeper_start,
                            cfg.ball_start])

    def init_state(self, pos: jax.Array, owner: int = 0) -> FootballState:
        """A state at rest with bodies at ``pos`` f32[6, 2] (the ball is moved to ``owner``'s
        feet when he is one of ours), everyone facing +x, nothing sticky."""
        facing = jnp.tile(jnp.array([[1.0, 0.0]], jnp.float32), (NUM_OURS, 1))
        owner = jnp.asarray(owner, jnp.int32)
        ours = (owner >= 0) & (owner < NUM_OURS)
        ball = jnp.where(ours, pos[jnp.clip(owner, 0, NUM_OURS - 1)] + jnp.array(
            [self.cfg.ball_offset, 0.0]), pos[BALL])
        pos = pos.at[BALL].set(ball)
        i32 = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731
        return FootballState(
            pos=pos, vel=jnp.zeros_like(pos), owner=owner,
            direction=jnp.zeros((NUM_OURS,), jnp.int32), sprint=jnp.zeros((NUM_OURS,), bool),
            dribble=jnp.zeros((NUM_OURS,), bool), facing=facing, kicker=i32(NO_OWNER),
            cooldown=i32(0), flight=i32(0), zones=i32(0), t=i32(0))

    def _metrics(self, state: FootballState, reason: jax.Array) -> dict[str, jax.Array]:
        """reason: int32[] index into END_REASONS, or -1 while the episode runs."""
        m = {f"end_{name}": (reason == k).astype(jnp.float32)
             for k, name in enumerate(C.END_REASONS)}
        m["score"] = m["end_goal"]
        m["checkpoints"] = state.zones.astype(jnp.float32)
        return m

    def reset(self, key: jax.Array, params: FootballParams) -> tuple[FootballState, TimeStep]:
        jitter = jax.random.uniform(key, (NUM_PLAYERS + 1, 2), jnp.float32,
                                    -self.cfg.start_jitter, self.cfg.start_jitter)
        state = self.init_state(self.start_positions() + jitter)
        ts = TimeStep(reward_parts=RewardParts.zeros(NUM_OURS), terminated=jnp.asarray(False),
                      truncated=jnp.asarray(False), time_frac=jnp.asarray(0.0, jnp.float32),
                      metrics=self._metrics(state, jnp.asarray(-1, jnp.int32)),
                      reward=jnp.zeros((NUM_OURS,), jnp.float32))
        return state, ts

    def num_eval_episodes(self, split: str = "val") -> int:
        return self.cfg.num_eval_episodes

    def reset_eval(self, index: jax.Array, params: FootballParams, split: str = "val"
                   ) -> tuple[FootballState, TimeStep]:
        """Fixed evaluation episode ``index``: its start jitter is seeded by the index."""
        return self.reset(eval_episode_key(self.cfg.eval_seed, index, split), params)

    # ------------------------------------------------------------------ rules
    def sticky(self, state: FootballState, action: jax.Array) -> FootballState:
        """Step 1: the sticky direction, sprint and dribble after ``action`` int32[3]."""
        is_dir = (action >= C.LEFT) & (action <= C.BOTTOM_LEFT)
        direction = jnp.where(is_dir, action, jnp.where(action == C.RELEASE_DIRECTION, 0,
                                                        state.direction))
        sprint = jnp.where(action == C.SPRINT, True,
                           jnp.where(action == C.RELEASE_SPRINT, False, state.sprint))
        dribble = jnp.where(action == C.DRIBBLE, True,
                            jnp.where(action == C.RELEASE_DRIBBLE, False, state.dribble))
        facing = jnp.where((direction > 0)[:, None], DIRECTIONS[direction], state.facing)
        return state.replace(direction=direction.astype(jnp.int32), sprint=sprint,
                             dribble=dribble, facing=facing)

    def kick(self, key: jax.Array, state: FootballState, action: jax.Array) -> FootballState:
        """Step 2: the owner's pass or shot, if he chose one (others' kicks do nothing)."""
        cfg = self.cfg
        mine = (state.owner >= 0) & (state.owner < NUM_OURS)
        i = jnp.clip(state.owner, 0, NUM_OURS - 1)
        a = action[i]
        kicks = mine & ((a == C.LONG_PASS) | (a == C.HIGH_PASS) | (a == C.SHORT_PASS)
                        | (a == C.SHOT))
        ball = state.pos[BALL]
        # The receiver: the team-mate best in line with the passer's facing.
        mates = MATES[i]
        aim = state.pos[mates] + 0.5 * state.vel[mates] - ball  # [2, 2]
        j = jnp.argmax(_unit(aim) @ state.facing[i])
        to_mate = aim[j]
        arrival = jnp.select([a == C.LONG_PASS, a == C.HIGH_PASS],
                             [cfg.long_arrival, cfg.high_arrival], cfg.short_arrival)
        spread_pass = jnp.select([a == C.LONG_PASS, a == C.HIGH_PASS],
                                 [cfg.long_spread, cfg.high_spread], cfg.short_spread)
        pass_speed = jnp.linalg.norm(to_mate) / cfg.ball_decay + arrival
        # The shot: at the post on the side of the sticky direction's y.
        side = jnp.sign(DIRECTIONS[state.direction[i]][1])
        target = jnp.array([cfg.pitch_length, 0.0]) + jnp.array([0.0, 0.6 * cfg.goal_width]) * side
        to_goal = target - ball
        spread_shot = cfg.shot_spread + cfg.shot_spread_per_m * jnp.linalg.norm(to_goal)
        shot = a == C.SHOT
        heading = jnp.where(shot, to_goal, to_mate)
        speed = jnp.where(shot, cfg.shot_speed, pass_speed)
        spread = jnp.where(shot, spread_shot, spread_pass)
        angle = jnp.arctan2(heading[1], heading[0]) + spread * jax.random.normal(key)
        vel = speed * jnp.array([jnp.cos(angle), jnp.sin(angle)])
        flight = jnp.where(a == C.HIGH_PASS, round(cfg.high_flight / cfg.dt), 0)
        return state.replace(
            vel=jnp.where(kicks, state.vel.at[BALL].set(vel), state.vel),
            owner=jnp.where(kicks, NO_OWNER, state.owner).astype(jnp.int32),
            kicker=jnp.where(kicks, i, state.kicker).astype(jnp.int32),
            cooldown=jnp.where(kicks, cfg.kick_cooldown, state.cooldown).astype(jnp.int32),
            flight=jnp.where(kicks, flight, state.flight).astype(jnp.int32))

    def targets(self, state: FootballState) -> jax.Array:
        """Step 3: target velocities f32[5, 2] of the players (ours, defender, keeper)."""
        cfg = self.cfg
        owns = state.owner == jnp.arange(NUM_OURS)
        speed = jnp.where(state.sprint, cfg.sprint_speed,
                          jnp.where(state.dribble & owns, cfg.dribble_speed, cfg.walk_speed))
        ours = DIRECTIONS[state.direction] * speed[:, None]
        ball = state.pos[BALL]

        def run_at(me: jax.Array, target: jax.Array, top: float) -> jax.Array:
            gap = target - me
            dist = jnp.linalg.norm(gap)
            return _unit(gap) * jnp.minimum(top, dist / cfg.dt)

        defender = run_at(state.pos[DEFENDER], ball, cfg.defender_speed)
        goal = jnp.array([cfg.pitch_length, 0.0])
        guard = jnp.array([cfg.pitch_length - 1.0,
                           jnp.clip(ball[1], -cfg.goal_width, cfg.goal_width)])
        near = jnp.linalg.norm(ball - goal) < cfg.keeper_out_distance
        keeper = run_at(state.pos[KEEPER], jnp.where(near, ball, guard), cfg.keeper_speed)
        return jnp.concatenate([ours, defender[None], keeper[None]])

    def carry_ball(self, state: FootballState) -> FootballState:
        """The owned ball at its owner's feet, with his velocity."""
        owned = state.owner >= 0
        o = jnp.maximum(state.owner, 0)
        facing = jnp.where(state.owner < NUM_OURS,
                           state.facing[jnp.clip(state.owner, 0, NUM_OURS - 1)],
                           jnp.array([-1.0, 0.0]))
        ball = state.pos[o] + self.cfg.ball_offset * facing
        return state.replace(
            pos=jnp.where(owned, state.pos.at[BALL].set(ball), state.pos),
            vel=jnp.where(owned, state.vel.at[BALL].set(state.vel[o]), state.vel))

    def goal_crossing(self, p0: jax.Array, p1: jax.Array) -> jax.Array:
        """f32[]: the fraction along the ball's move p0 -> p1 (f32[2] each) at which it
        crosses the goal line between the posts (x = +1, |y| < the goal's half-width), inf if
        it does not."""
        cfg = self.cfg
        dx = p1[0] - p0[0]
        moving = dx > 1e-9
        s = (cfg.pitch_length - p0[0]) / jnp.where(moving, dx, 1.0)
        y = p0[1] + s * (p1[1] - p0[1])
        crosses = moving & (s >= 0.0) & (s <= 1.0) & (jnp.abs(y) < cfg.goal_width)
        return jnp.where(crosses, s, jnp.inf)

    def free_ball(self, state: FootballState, before: jax.Array
                  ) -> tuple[FootballState, jax.Array, jax.Array]:
        """Step 5 for a ball that moved freely from ``before`` f32[2] to ``state.pos[BALL]``.
        Returns (state, goal bool[], lost bool[])."""
        cfg = self.cfg
        p0, p1 = before, state.pos[BALL]
        inf = jnp.float32(jnp.inf)
        s_goal = self.goal_crossing(p0, p1)
        s_keep, d_keep = segment_closest(p0, p1, state.pos[KEEPER])
        s_keep = jnp.where(d_keep < cfg.keeper_reach, s_keep, inf)
        s_def, d_def = segment_closest(p0, p1, state.pos[DEFENDER])
        s_def = jnp.where((d_def < cfg.intercept_radius) & (state.flight <= 0), s_def, inf)
        s_ours, d_ours = segment_closest(p0, p1, state.pos[:NUM_OURS])
        barred = (jnp.arange(NUM_OURS) == state.kicker) & (state.cooldown > 0)
        eligible = (d_ours < cfg.control_radius) & ~barred
        # Nearest eligible player of ours first, among those the ball reaches first.
        s_ours = jnp.where(eligible, s_ours, inf)
        taker = jnp.argmin(s_ours + 1e-3 * d_ours)
        events = jnp.stack([s_goal, s_keep, s_def, s_ours[taker]])
        first = jnp.where(jnp.isfinite(events.min()), jnp.argmin(events), -1)
        goal = first == 0
        speed = jnp.linalg.norm(state.vel[BALL])
        catch = (first == 1) & (speed < cfg.keeper_catch_speed)
        block = (first == 1) & ~catch
        lost = catch | (first == 2)
        # A block: the ball bounces back off the keeper where it reached him.
        at_keeper = p0 + jnp.where(jnp.isfinite(s_keep), s_keep, 0.0) * (p1 - p0)
        bounced = state.vel[BALL] * jnp.array([-1.0, 1.0]) * cfg.keeper_block_keep
        bounced = bounced.at[0].set(-jnp.abs(bounced[0]))
        pos = jnp.where(block, state.pos.at[BALL].set(at_keeper), state.pos)
        vel = jnp.where(block, state.vel.at[BALL].set(bounced), state.vel)
        owner = jnp.select([first == 3, catch, first == 2], [taker, KEEPER, DEFENDER],
                           state.owner).astype(jnp.int32)
        return state.replace(pos=pos, vel=vel, owner=owner), goal, lost

    def step(self, key: jax.Array, state: FootballState, action: jax.Array,
             params: FootballParams) -> tuple[FootballState, TimeStep]:
        """``action``: int32[3], one GRF action per player of ours."""
        cfg = self.cfg
        key_kick, key_tackle = jax.random.split(key)
        action = action.astype(jnp.int32)
        state = self.sticky(state, action)
        state = self.kick(key_kick, state, action)
        target = self.targets(state)
        state = self.carry_ball(state)
        before = state.pos[BALL]
        was_free = state.owner < 0
        pos, vel = self.physics.advance(state.pos, state.vel, target)
        state = state.replace(pos=pos, vel=vel)
        state = self.carry_ball(state)
        freed, goal, lost_free = self.free_ball(state, before)
        state = jax.tree.map(lambda f, s: jnp.where(was_free, f, s), freed, state)
        # A ball carried over the goal line between the posts is a goal too.
        carried = ~was_free & (state.owner >= 0) & (state.owner < NUM_OURS)
        goal = jnp.where(was_free, goal,
                         carried & jnp.isfinite(self.goal_crossing(before, state.pos[BALL])))
        lost_free = lost_free & was_free
        state = self.carry_ball(state)
        # Tackles on our owner.
        ours_own = (state.owner >= 0) & (state.owner < NUM_OURS)
        owner_pos = state.pos[jnp.clip(state.owner, 0, NUM_OURS - 1)]
        near = jnp.linalg.norm(state.pos[DEFENDER:KEEPER + 1] - owner_pos, axis=-1)
        tackled = ours_own & (near.min() < cfg.tackle_radius) & (
            jax.random.uniform(key_tackle) < params.tackle_prob)
        state = state.replace(owner=jnp.where(tackled, DEFENDER + jnp.argmin(near),
                                              state.owner).astype(jnp.int32))
        lost = lost_free | tackled
        ball = state.pos[BALL]
        out = ~goal & ((jnp.abs(ball[0]) > cfg.pitch_length) | (jnp.abs(ball[1]) > cfg.pitch_width))
        # Checkpoints: zones entered with the ball ours; on a goal, all of them.
        ours_own = (state.owner >= 0) & (state.owner < NUM_OURS)
        dist = jnp.linalg.norm(self.grf_units(ball - jnp.array([cfg.pitch_length, 0.0])))
        entered = jnp.sum(self.zone_thresholds >= dist).astype(jnp.int32)
        reached = jnp.where(goal, self.zone_thresholds.shape[0],
                            jnp.where(ours_own, entered, 0))
        zones = jnp.maximum(state.zones, reached).astype(jnp.int32)
        paid = (zones - state.zones).astype(jnp.float32) * ZONE_REWARD
        t = state.t + 1
        state = state.replace(zones=zones, t=t, cooldown=jnp.maximum(state.cooldown - 1, 0),
                              flight=jnp.maximum(state.flight - 1, 0))
        terminated = goal | out | lost
        truncated = ~terminated & (t >= params.max_steps)
        reason = jnp.select([goal, out, lost, truncated], [0, 1, 2, 3], -1).astype(jnp.int32)
        ones = jnp.ones((NUM_OURS,), jnp.float32)
        parts = RewardParts(success=goal.astype(jnp.float32) * ones, progress=paid * ones,
                            indep=0.0 * ones)
        ts = TimeStep(reward_parts=parts, terminated=terminated, truncated=truncated,
                      time_frac=(t / params.max_steps).astype(jnp.float32),
                      metrics=self._metrics(state, reason),
                      reward=jnp.zeros((NUM_OURS,), jnp.float32))
        return state, ts

    # ------------------------------------------------------------------ scripted play
    def oracle_action(self, state: FootballState, params: FootballParams) -> jax.Array:
        """int32[3]: a scripted attack (the task's reference policy). The owner sprints at the
        goal's far post from the keeper, shoots within 14 m of the goal and passes (short)
        when the defender is within 4 m ahead of him; without the ball a player runs at a
        free ball, or keeps 8 m ahead of the owner on his own side."""
        cfg = self.cfg
        me = state.pos[:NUM_OURS]
        goal = jnp.array([cfg.pitch_length, 0.0])
        post_side = jnp.where(state.pos[KEEPER, 1] >= 0.0, -1.0, 1.0)
        aim = goal + jnp.array([0.0, 0.6 * cfg.goal_width]) * post_side
        owns = state.owner == jnp.arange(NUM_OURS)
        gap = state.pos[DEFENDER] - me
        pressed = (jnp.linalg.norm(gap, axis=-1) < 4.0) & (gap[:, 0] > 0.0)
        in_range = jnp.linalg.norm(goal - me, axis=-1) < 14.0
        run = direction_action(aim - me)
        with_ball = jnp.select([in_range, pressed, ~state.sprint], [C.SHOT, C.SHORT_PASS,
                                                                     C.SPRINT], run)
        o = jnp.clip(state.owner, 0, NUM_OURS - 1)
        lane = jnp.where(me[:, 1] >= state.pos[o, 1], 1.0, -1.0) * 8.0
        support = jnp.stack([jnp.broadcast_to(state.pos[o, 0] + 8.0, (NUM_OURS,)),
                             jnp.clip(state.pos[o, 1] + lane, -cfg.pitch_width + 2.0,
                                      cfg.pitch_width - 2.0)], axis=-1)
        gap_support = support - me
        to_support = jnp.where(jnp.linalg.norm(gap_support, axis=-1) < 1.0, C.RELEASE_DIRECTION,
                               direction_action(gap_support))
        free = state.owner < 0
        chase = direction_action(state.pos[BALL] - me)
        off_ball = jnp.where(free, chase, to_support)
        return jnp.where(owns, with_ball, off_ball).astype(jnp.int32)

    # ------------------------------------------------------------------ views
    def view(self, name: str, state: FootballState, params: FootballParams) -> dict:
        self.check_view_name(name)
        if name == "grid":
            return {"vec": self.vector_obs(state, params)}
        return {"image": self.images(state)}

    def vector_obs(self, state: FootballState, params: FootballParams) -> jax.Array:
        """f32[3, 48] per player: own position (GRF units), velocity (m/s / 8), facing (2 + 2
        + 2); per other body (the two team-mates in index order, defender, keeper, ball) its
        position relative to him (GRF units) and velocity (m/s / 8) (5 x 4); the goal centre
        relative to him (2); the ball's owner, one-hot over (none, him, first team-mate,
        second, defender, keeper) (6); his sticky direction one-hot (9), sprint, dribble
        (2); high flight left (fraction), he is the kicker in cooldown, t / max_steps (3)."""
        pos = self.grf_units(state.pos)
        vel = state.vel / self.cfg.sprint_speed
        goal = jnp.array([1.0, 0.0], jnp.float32)
        mates = MATES
        flight = state.flight / max(round(self.cfg.high_flight / self.cfg.dt), 1)

        def one(i):
            others = jnp.concatenate([mates[i], jnp.array([DEFENDER, KEEPER, BALL])])
            rel = jnp.concatenate([pos[others] - pos[i], vel[others]], axis=-1).reshape(-1)
            owner_slot = jnp.select(
                [state.owner < 0, state.owner == i, state.owner == mates[i, 0],
                 state.owner == mates[i, 1], state.owner == DEFENDER], [0, 1, 2, 3, 4], 5)
            flags = jnp.stack([flight, ((state.kicker == i) & (state.cooldown > 0)),
                               state.t / params.max_steps]).astype(jnp.float32)
            return jnp.concatenate([
                pos[i], vel[i], state.facing[i], rel, goal - pos[i],
                jax.nn.one_hot(owner_slot, 6), jax.nn.one_hot(state.direction[i], 9),
                jnp.stack([state.sprint[i], state.dribble[i]]).astype(jnp.float32), flags,
            ])

        return jax.vmap(one)(jnp.arange(NUM_OURS))

    def images(self, state: FootballState) -> jax.Array:
        """uint8[3, H, W, 1]: one grayscale frame per player (he is drawn in SHADES["self"])."""
        cfg = self.cfg
        extent = (cfg.pitch_length, 0.444 * cfg.y_scale)
        background = jnp.zeros((cfg.image_height, cfg.image_width, 1), jnp.uint8)
        # The rasteriser's rows run from +y down; GRF's top (row 0) is -y: draw y mirrored.
        centres = state.pos * jnp.array([1.0, -1.0])
        radii = jnp.array([cfg.player_radius] * NUM_PLAYERS + [cfg.ball_radius], jnp.float32)
        base = jnp.array([[SHADES["ours"]]] * NUM_OURS + [[SHADES["theirs"]]] * 2
                         + [[SHADES["ball"]]], jnp.uint8)
        # The controlled player: a halo a pixel wider than him, under everyone (the ball at
        # his feet would hide a plain disc).
        halo = cfg.player_radius + 2.0 * cfg.pitch_length / cfg.image_width

        def one(i):
            shades = base.at[i].set(SHADES["self"])
            marked = raster.draw_discs(centres[i][None], jnp.array([halo]),
                                       jnp.array([[SHADES["self"]]], jnp.uint8), background,
                                       extent)
            return raster.draw_discs(centres, radii, shades, marked, extent)

        return jax.vmap(one)(jnp.arange(NUM_OURS))
