"""FurnMove: two agents lift a TV and carry it onto a dresser (cordial-sync's rules).

Rules (``../shared/TASKS.md`` section 2; grid conventions in :mod:`g2p_envs.furnmove.rooms`):

- 13 egocentric actions per agent: 0 MoveAhead, 1 RotateLeft, 2 RotateRight, 3 Pass,
  4-7 MoveAgentsWithObject{Ahead,Right,Back,Left}, 8 RotateLiftedObjectRight,
  9-12 MoveLiftedObject{Ahead,Right,Back,Left}; 169 joint actions (agent 0's action major).
- Coordination is pass-conditioned. A pair of individual actions (0-3) is valid when at least
  one of them is Pass: the other agent's action is then carried out. A pair of object actions
  (4-12) is valid when both are of the same type and name the same absolute direction
  (relative direction + the agent's rotation, mod 4): the TV moves once. Every other pair is
  uncoordinated and changes nothing: an object action beside a Pass costs its agent the
  failed-action penalty (cordial-sync's rule), any other uncoordinated pair costs each agent
  the failed-coordination penalty (the paper's table A.1; cordial-sync's code charges the
  failed-action one).
- Valid actions may still fail (and change nothing, at the failed-action penalty for each
  agent that took part): an agent's MoveAhead must end on a standable cell (free, not under
  the dresser) of the TV's ring, at least ``min_agent_separation`` cells (Chebyshev) from the
  other agent; moving everything with the TV needs the TV's new cells free and both agents'
  new cells standable; moving or turning the TV alone needs its new cells free and both agents
  in its new ring (which excludes the TV's own cells). The separation rule applies to an
  agent's own MoveAhead only.
- Success: the TV's centre within ``success_m`` (Manhattan) of the dresser's centre, which
  ends the episode; else it is truncated after ``max_steps`` joint steps. After every
  coordinated step (failed or not) the TV's position is marked visited; the start is not.

Rewards (per agent, :class:`~g2p_envs.core.RewardParts`): success 1 on the solving step;
progress = the grid steps by which the TV beats its closest distance to the dresser so far;
indep = -0.01 per step, -0.02 per failed action (also reported as the term
``"failed_action"``), -0.1 per failed coordination.

Metrics (the episode's, final on its last step): ``success``; ``md_spl`` =
success * (S0 + 1e-4) / (max(S0, P) + 1e-4) with S0 the initial Manhattan distance in grid
steps and P the joint steps taken; ``ep_length`` in agent steps (2 per joint step);
``final_distance`` in metres. The policy's invalid probability mass and its distance from a
product of marginals are scored by the evaluation from :meth:`FurnMove.coordination`.

Views (one state): ``grid`` = ``{"cells": uint8[2, V, V, 9]}`` per agent, egocentric with the
agent at the bottom row's middle facing up (V = 15: 14 cells ahead, 7 to each side); channels:
0 the TV's anchor may stand there at its current rotation, 1 standable, 2 visited TV positions,
3-6 the other agent one-hot over its rotation relative to this agent's, 7 TV cells, 8 dresser
cells. ``pixels`` = ``{"rgb": uint8[2, S, S, 3]}``, each agent's first-person view from
:func:`g2p_envs.render.raycast.render_blocks`: walls, furniture, the dresser, the lifted TV and
the other agent as blocks of their own colour and height (where the TV is held over the
dresser the TV is drawn).

The privileged expert (:meth:`FurnMove.oracle_action`) is a one-step lookahead over the 169
joint actions on the true state.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from g2p_envs.core import Env, RewardParts, TimeStep
from g2p_envs.furnmove.config import FurnMoveConfig
from g2p_envs.furnmove.rooms import DIRECTIONS, build_split
from g2p_envs.render import raycast

(MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, PASS, MOVE_WITH_AHEAD, MOVE_WITH_RIGHT, MOVE_WITH_BACK,
 MOVE_WITH_LEFT, ROTATE_TV, MOVE_TV_AHEAD, MOVE_TV_RIGHT, MOVE_TV_BACK, MOVE_TV_LEFT) = range(13)
NUM_ACTIONS = 13
# Coordination types of a joint action (FurnMove.coordination): -1 uncoordinated, 0 a valid
# pair of individual actions, 1-4 moving everything N/E/S/W, 5 turning the TV clockwise,
# 6-9 moving the TV alone N/E/S/W.
UNCOORDINATED, INDIVIDUAL = -1, 0
MOVE_WITH_TYPES = (1, 2, 3, 4)
ROTATE_TV_TYPE = 5
MOVE_TV_TYPES = (6, 7, 8, 9)

STEP_PENALTY = -0.01
FAILED_ACTION_PENALTY = -0.02
FAILED_COORDINATION_PENALTY = -0.1

# Materials of the pixel view: (colour, bottom m, top m). The TV is held at cordial-sync's
# pick-up height (1 m).
MATERIALS = {
    "wall": ((200, 190, 170), 0.0, 2.5),
    "furniture": ((110, 70, 40), 0.0, 0.8),
    "dresser": ((240, 170, 30), 0.0, 0.6),
    "tv": ((20, 40, 120), 0.8, 1.2),
    "agent": ((210, 40, 40), 0.0, 1.6),
}
MATERIAL_ID = {name: i + 1 for i, name in enumerate(MATERIALS)}


class FurnMoveState(struct.PyTreeNode):
    """room: int32[] (index into all rooms: train, then val, then test); tv: int32[3] anchor
    (x, y) and rotation; agents: int32[2, 3] cells and rotations; dresser: int32[3] centre
    and orientation; visited: bool[G, G] TV anchors visited; t: int32[] joint steps taken;
    best: int32[] the closest Manhattan distance (grid steps) of the TV to the dresser so far;
    start_distance: int32[] the initial one."""

    room: jax.Array
    tv: jax.Array
    agents: jax.Array
    dresser: jax.Array
    visited: jax.Array
    t: jax.Array
    best: jax.Array
    start_distance: jax.Array


class EpisodeTable(struct.PyTreeNode):
    """Initial states (see :class:`g2p_envs.furnmove.rooms.Episodes`), room indices global."""

    room: jax.Array
    dresser: jax.Array
    tv: jax.Array
    agents: jax.Array


class FurnMoveParams(struct.PyTreeNode):
    """free, furniture: bool[R, G, G] of all rooms (train, val, test); tv_ok: bool[R, 4, G, G];
    train/val/test: the splits' episodes; max_steps: int32[]."""

    free: jax.Array
    furniture: jax.Array
    tv_ok: jax.Array
    train: EpisodeTable
    val: EpisodeTable
    test: EpisodeTable
    max_steps: jax.Array


def _table(episodes, offset: int) -> EpisodeTable:
    return EpisodeTable(room=jnp.asarray(episodes.room + offset),
                        dresser=jnp.asarray(episodes.dresser), tv=jnp.asarray(episodes.tv),
                        agents=jnp.asarray(episodes.agents))


def _action_kind(a: jax.Array) -> jax.Array:
    """0 individual, 1 move with the TV, 2 turn the TV, 3 move the TV alone."""
    return jnp.where(a < 4, 0, jnp.where(a < 8, 1, jnp.where(a == ROTATE_TV, 2, 3)))


def coordination_type(a0: jax.Array, a1: jax.Array, rot0: jax.Array, rot1: jax.Array
                      ) -> jax.Array:
    """int32[...]: the coordination type (module constants) of the pair (a0, a1) for agents
    facing rot0, rot1 (broadcasting)."""
    k0, k1 = _action_kind(a0), _action_kind(a1)
    d0 = ((a0 - jnp.where(k0 == 1, 4, 9)) % 4 + rot0) % 4
    d1 = ((a1 - jnp.where(k1 == 1, 4, 9)) % 4 + rot1) % 4
    individual = (k0 == 0) & (k1 == 0)
    passing = (a0 == PASS) | (a1 == PASS)
    same = (k0 == k1) & (k0 > 0) & ((k0 == 2) | (d0 == d1))
    joint_type = jnp.where(k0 == 1, 1 + d0, jnp.where(k0 == 2, ROTATE_TV_TYPE, 6 + d0))
    return jnp.where(individual, jnp.where(passing, INDIVIDUAL, UNCOORDINATED),
                     jnp.where(same, joint_type, UNCOORDINATED)).astype(jnp.int32)


class FurnMove(Env):
    """Two agents, one TV, one dresser, in procedural living rooms."""

    num_agents = 2
    num_actions = NUM_ACTIONS
    view_names = ("grid", "pixels")

    def __init__(self, cfg: FurnMoveConfig):
        self.cfg = cfg
        self.max_steps = cfg.max_steps
        self.grid = cfg.grid_size
        ring = cfg.ring_m / cfg.cell_m
        self.ring_sq = ring * ring
        self.success_cells = int(math.floor(cfg.success_m / cfg.cell_m + 1e-9))
        splits = {name: build_split(cfg, name) for name in ("train", "val", "test")}
        offsets, total = {}, 0
        for name, (rooms, _) in splits.items():
            offsets[name] = total
            total += rooms.free.shape[0]
        self.room_offsets = offsets
        self._params = FurnMoveParams(
            free=jnp.asarray(np.concatenate([r.free for r, _ in splits.values()])),
            furniture=jnp.asarray(np.concatenate([r.furniture for r, _ in splits.values()])),
            tv_ok=jnp.asarray(np.concatenate([r.tv_ok for r, _ in splits.values()])),
            train=_table(splits["train"][1], offsets["train"]),
            val=_table(splits["val"][1], offsets["val"]),
            test=_table(splits["test"][1], offsets["test"]),
            max_steps=jnp.asarray(cfg.max_steps, jnp.int32),
        )
        self.num_train_episodes = int(splits["train"][1].room.shape[0])
        self._num_eval = {s: int(splits[s][1].room.shape[0]) for s in ("val", "test")}
        self.camera = raycast.Camera(width=cfg.image_size, height=cfg.image_size,
                                     hfov_deg=cfg.hfov_deg,
                                     camera_height_m=cfg.camera_height_m, wall_height_m=2.5,
                                     fog_m=8.0)
        colours = np.zeros((len(MATERIALS) + 1, 1, 3), np.uint8)
        heights = np.zeros((len(MATERIALS) + 1, 2), np.float32)
        for name, (colour, lo, hi) in MATERIALS.items():
            colours[MATERIAL_ID[name], 0] = colour
            heights[MATERIAL_ID[name]] = (lo, hi)
        self.palette = raycast.Palette(
            solid=jnp.asarray(colours), floor=jnp.array([[95, 95, 100], [80, 80, 85]], jnp.uint8),
            ceiling=jnp.array([235, 235, 235], jnp.uint8), stripe_m=jnp.float32(1e6),
            tile_m=jnp.float32(cfg.cell_m))
        self.heights = jnp.asarray(heights)

    @property
    def default_params(self) -> FurnMoveParams:
        return self._params

    # ------------------------------------------------------------------ geometry
    def _in_grid(self, c: jax.Array) -> jax.Array:
        return jnp.all((c >= 0) & (c < self.grid), axis=-1)

    def _at(self, grid: jax.Array, c: jax.Array) -> jax.Array:
        """grid[..., x, y] at cells c int[..., 2]; False (0) off the grid."""
        cc = jnp.clip(c, 0, self.grid - 1)
        return jnp.where(self._in_grid(c), grid[cc[..., 0], cc[..., 1]], False)

    def in_dresser(self, c: jax.Array, dresser: jax.Array) -> jax.Array:
        """bool[...]: cells c int[..., 2] under the dresser (centre, orientation)."""
        d = jnp.abs(c - dresser[:2])
        half = jnp.where(dresser[2] == 0, jnp.array([2, 1]), jnp.array([1, 2]))
        return jnp.all(d <= half, axis=-1)

    def in_tv(self, c: jax.Array, tv: jax.Array) -> jax.Array:
        """bool[...]: cells c int[..., 2] covered by the TV at ``tv`` (anchor, rotation)."""
        off = c - tv[:2]
        # Undo the clockwise turns: (dx, dy) -> (-dy, dx) once per quarter turn.
        for r in range(4):
            if r:
                off = jnp.where(tv[2] >= r, jnp.stack([-off[..., 1], off[..., 0]], -1), off)
        dx, dy = off[..., 0], off[..., 1]
        return ((dy == 1) & (jnp.abs(dx) <= 1)) | (((dy == 0) | (dy == -1)) & (jnp.abs(dx) <= 2))

    def standable(self, state: FurnMoveState, c: jax.Array, params: FurnMoveParams
                  ) -> jax.Array:
        """bool[...]: an agent may stand on cells c (free floor, not under the dresser)."""
        return self._at(params.free[state.room], c) & ~self.in_dresser(c, state.dresser)

    def in_ring(self, c: jax.Array, tv: jax.Array) -> jax.Array:
        """bool[...]: cells c are in the ring of the TV at ``tv`` (off the TV, within
        ``ring_m`` of its centre)."""
        d = c - tv[:2]
        return ((d * d).sum(-1) <= self.ring_sq) & ~self.in_tv(c, tv)

    def tv_valid(self, state: FurnMoveState, tv: jax.Array, params: FurnMoveParams
                 ) -> jax.Array:
        """bool[]: the TV's 13 cells are free with its anchor and rotation at ``tv``."""
        return self._at(params.tv_ok[state.room, tv[2] % 4], tv[:2])

    def distance(self, tv: jax.Array, dresser: jax.Array) -> jax.Array:
        """int32[]: Manhattan grid steps from the TV's centre to the dresser's."""
        return jnp.abs(tv[:2] - dresser[:2]).sum().astype(jnp.int32)

    # ------------------------------------------------------------------ episodes
    def init_state(self, room, dresser, tv, agents) -> FurnMoveState:
        """The state at the start of an episode (arguments as in :class:`EpisodeTable`)."""
        tv, dresser = jnp.asarray(tv, jnp.int32), jnp.asarray(dresser, jnp.int32)
        d0 = self.distance(tv, dresser)
        return FurnMoveState(
            room=jnp.asarray(room, jnp.int32), tv=tv, agents=jnp.asarray(agents, jnp.int32),
            dresser=dresser, visited=jnp.zeros((self.grid, self.grid), bool),
            t=jnp.zeros((), jnp.int32), best=d0, start_distance=d0)

    def _metrics(self, state: FurnMoveState, success: jax.Array) -> dict[str, jax.Array]:
        s = success.astype(jnp.float32)
        s0 = state.start_distance.astype(jnp.float32)
        p = state.t.astype(jnp.float32)
        dist = self.distance(state.tv, state.dresser).astype(jnp.float32)
        return {"success": s, "md_spl": s * (s0 + 1e-4) / (jnp.maximum(s0, p) + 1e-4),
                "ep_length": 2.0 * p, "final_distance": dist * self.cfg.cell_m}

    def _first(self, state: FurnMoveState) -> tuple[FurnMoveState, TimeStep]:
        parts = RewardParts.zeros(2, ("failed_action",))
        ts = TimeStep(reward_parts=parts, terminated=jnp.asarray(False),
                      truncated=jnp.asarray(False), time_frac=jnp.zeros((), jnp.float32),
                      metrics=self._metrics(state, jnp.asarray(False)),
                      reward=jnp.zeros((2,), jnp.float32))
        return state, ts

    def _from_table(self, table: EpisodeTable, i: jax.Array) -> FurnMoveState:
        return self.init_state(table.room[i], table.dresser[i], table.tv[i], table.agents[i])

    def reset(self, key: jax.Array, params: FurnMoveParams) -> tuple[FurnMoveState, TimeStep]:
        """A training episode drawn uniformly from the train rooms' bank."""
        i = jax.random.randint(key, (), 0, params.train.room.shape[0])
        return self._first(self._from_table(params.train, i))

    def num_eval_episodes(self, split: str = "val") -> int:
        return self._num_eval[split]

    def reset_eval(self, index: jax.Array, params: FurnMoveParams, split: str = "val"
                   ) -> tuple[FurnMoveState, TimeStep]:
        table = {"val": params.val, "test": params.test}[split]
        return self._first(self._from_table(table, index))

    # ------------------------------------------------------------------ dynamics
    def coordination(self, state: FurnMoveState, params: FurnMoveParams) -> jax.Array:
        """int32[169]: the coordination type of every joint action in ``state`` (index
        ``13 * a0 + a1``; -1 uncoordinated, 0 a valid individual pair, > 0 a valid object
        action)."""
        a = jnp.arange(NUM_ACTIONS)
        m = coordination_type(a[:, None], a[None, :], state.agents[0, 2], state.agents[1, 2])
        return m.reshape(-1)

    def step(self, key: jax.Array, state: FurnMoveState, action: jax.Array,
             params: FurnMoveParams) -> tuple[FurnMoveState, TimeStep]:
        """``action``: int32[2], one egocentric action per agent."""
        action = action.astype(jnp.int32)
        agents, tv = state.agents, state.tv
        rots = agents[:, 2]
        m = coordination_type(action[0], action[1], rots[0], rots[1])

        # A valid individual pair: the agent that did not pass acts (if either).
        actor = jnp.where(action[0] == PASS, 1, 0)
        act = action[actor]
        me, other = agents[actor], agents[1 - actor]
        ahead = me[:2] + jnp.asarray(DIRECTIONS)[me[2]]
        far = jnp.abs(ahead - other[:2]).max() >= self.cfg.min_agent_separation
        move_ok = self.standable(state, ahead, params) & self.in_ring(ahead, tv) & far
        turned = jnp.where(act == ROTATE_LEFT, (me[2] + 3) % 4, (me[2] + 1) % 4)
        moved_me = jnp.where(act == MOVE_AHEAD, jnp.concatenate([ahead, me[2:]]),
                             jnp.where(act == PASS, me, me.at[2].set(turned)))
        individual_ok = (act != MOVE_AHEAD) | move_ok
        solo_agents = agents.at[actor].set(jnp.where(individual_ok, moved_me, me))

        # A valid object action (types 1-9).
        direction = jnp.asarray(DIRECTIONS)[jnp.where(m <= 4, m - 1, m - 6) % 4]
        is_with = (m >= 1) & (m <= 4)
        is_turn = m == ROTATE_TV_TYPE
        new_tv = jnp.where(is_turn, tv.at[2].set((tv[2] + 1) % 4),
                           tv.at[:2].set(tv[:2] + direction))
        with_agents = agents.at[:, :2].add(direction[None])
        joint_agents = jnp.where(is_with, with_agents, agents)
        keeps_ring = jnp.all(self.in_ring(agents[:, :2], new_tv))
        agents_ok = jnp.where(is_with, jnp.all(self.standable(state, with_agents[:, :2], params)),
                              keeps_ring)
        joint_ok = self.tv_valid(state, new_tv, params) & agents_ok

        individual, joint = m == INDIVIDUAL, m > 0
        next_agents = jnp.where(individual, solo_agents, jnp.where(joint & joint_ok,
                                                                   joint_agents, agents))
        next_tv = jnp.where(joint & joint_ok, new_tv, tv)

        # Penalties per agent.
        kinds = _action_kind(action)
        lone = (m == UNCOORDINATED) & (((kinds[0] > 0) & (action[1] == PASS))
                                       | ((kinds[1] > 0) & (action[0] == PASS)))
        agent_ids = jnp.arange(2)
        failed = jnp.where(individual, (agent_ids == actor) & ~individual_ok,
                           jnp.where(joint, ~joint_ok, lone & (kinds > 0)))
        miscoordinated = (m == UNCOORDINATED) & ~lone
        failed_action = FAILED_ACTION_PENALTY * failed.astype(jnp.float32)
        indep = (STEP_PENALTY + failed_action
                 + FAILED_COORDINATION_PENALTY * miscoordinated.astype(jnp.float32))

        coordinated = m >= 0
        visited = jnp.where(coordinated,
                            state.visited.at[next_tv[0], next_tv[1]].set(True), state.visited)
        dist = self.distance(next_tv, state.dresser)
        progress = jnp.maximum(state.best - dist, 0).astype(jnp.float32)
        success = dist <= self.success_cells
        t = state.t + 1
        new_state = state.replace(tv=next_tv, agents=next_agents, visited=visited, t=t,
                                  best=jnp.minimum(state.best, dist))
        ones = jnp.ones((2,), jnp.float32)
        parts = RewardParts(success=success.astype(jnp.float32) * ones, progress=progress * ones,
                            indep=indep, terms={"failed_action": failed_action})
        ts = TimeStep(reward_parts=parts, terminated=success,
                      truncated=~success & (t >= params.max_steps),
                      time_frac=t.astype(jnp.float32) / self.max_steps,
                      metrics=self._metrics(new_state, success),
                      reward=jnp.zeros((2,), jnp.float32))
        return new_state, ts

    # ------------------------------------------------------------------ privileged expert
    def oracle_action(self, state: FurnMoveState, params: FurnMoveParams) -> jax.Array:
        """int32[2]: a one-step lookahead with the privileged state. All 169 joint actions are
        tried on the state; among those that change it, one that brings the TV closest to the
        dresser is taken (ties: moving everything first, then a pseudo-random order seeded by
        the state), else a pseudo-random state-changing one. Deterministic; it solves 90.7% of
        the ``cpu`` world's val episodes (results/furnmove/README.md)."""
        joint = jnp.arange(NUM_ACTIONS**2)
        actions = jnp.stack([joint // NUM_ACTIONS, joint % NUM_ACTIONS], -1).astype(jnp.int32)
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), state.t)
        key = jax.random.fold_in(key, (state.tv * jnp.array([1, 97, 9409])).sum())
        nxt, _ = jax.vmap(self.step, in_axes=(None, None, 0, None))(key, state, actions, params)
        dist = jax.vmap(self.distance, in_axes=(0, None))(nxt.tv, state.dresser)
        changed = (jnp.any(nxt.tv != state.tv, -1)
                   | jnp.any(nxt.agents != state.agents, (-1, -2)))
        with_tv = (actions[:, 0] >= MOVE_WITH_AHEAD) & (actions[:, 0] <= MOVE_WITH_LEFT)
        noise = jax.random.uniform(key, dist.shape)
        closer = dist < self.distance(state.tv, state.dresser)
        score = jnp.where(closer, -dist - 0.5 * with_tv + 0.1 * noise, 10.0 + noise)
        return actions[jnp.argmin(jnp.where(changed, score, 1e3))]

    # ------------------------------------------------------------------ views
    def view(self, name: str, state: FurnMoveState, params: FurnMoveParams) -> dict:
        self.check_view_name(name)
        if name == "grid":
            return {"cells": self.grid_view(state, params)}
        return {"rgb": self.images(state, params)}

    def _cells_xy(self) -> jax.Array:
        g = jnp.arange(self.grid)
        return jnp.stack(jnp.meshgrid(g, g, indexing="ij"), -1)  # [G, G, 2]

    def grid_view(self, state: FurnMoveState, params: FurnMoveParams) -> jax.Array:
        """uint8[2, V, V, 9]: each agent's egocentric grid (channels in the module doc)."""
        v = self.cfg.grid_view
        xy = self._cells_xy()
        shared = jnp.stack([
            params.tv_ok[state.room, state.tv[2]],
            self.standable(state, xy, params),
            state.visited,
            self.in_tv(xy, state.tv),
            self.in_dresser(xy, state.dresser),
        ], -1)  # [G, G, 5]
        rows = jnp.arange(v)
        forward = (v - 1 - rows)[:, None]  # [V, 1]
        side = (jnp.arange(v) - v // 2)[None, :]  # [1, V]
        dirs = jnp.asarray(DIRECTIONS)

        def one(i):
            me, other = state.agents[i], state.agents[1 - i]
            cells = (me[:2] + forward[..., None] * dirs[me[2]]
                     + side[..., None] * dirs[(me[2] + 1) % 4])  # [V, V, 2]
            inside = self._in_grid(cells)[..., None]
            cc = jnp.clip(cells, 0, self.grid - 1)
            base = jnp.where(inside, shared[cc[..., 0], cc[..., 1]], False)
            rel = (other[2] - me[2]) % 4
            at_other = jnp.all(cells == other[:2], -1)[..., None]
            other_ch = at_other & (jnp.arange(4) == rel)
            return jnp.concatenate([base[..., :3], other_ch, base[..., 3:]], -1)

        return jax.vmap(one)(jnp.arange(2)).astype(jnp.uint8)

    def images(self, state: FurnMoveState, params: FurnMoveParams) -> jax.Array:
        """uint8[2, S, S, 3]: each agent's first-person view from the centre of its cell."""
        free, furniture = params.free[state.room], params.furniture[state.room]
        xy = self._cells_xy()
        base = jnp.where(furniture, MATERIAL_ID["furniture"],
                         jnp.where(free, 0, MATERIAL_ID["wall"]))
        base = jnp.where(self.in_dresser(xy, state.dresser), MATERIAL_ID["dresser"], base)
        # One layer, the TV drawn instead of the dresser where it is held over it (only near
        # the end of an episode): two layers cost twice the crossings.
        base = jnp.where(self.in_tv(xy, state.tv), MATERIAL_ID["tv"], base)
        cell = self.cfg.cell_m
        shape = (self.grid, self.grid)

        def one(i):
            me, other = state.agents[i], state.agents[1 - i]
            layer = base.at[other[0], other[1]].set(MATERIAL_ID["agent"]).astype(jnp.int32)
            lookups = (raycast.grid_lookup(layer, jnp.zeros_like(layer)),)
            pos = (me[:2].astype(jnp.float32) + 0.5) * cell
            # Rotation 0 faces +y (heading pi/2); each clockwise turn is -pi/2.
            heading = jnp.pi / 2 - me[2].astype(jnp.float32) * (jnp.pi / 2)
            return raycast.render_blocks(lookups, shape, cell, pos, heading, self.palette,
                                         self.heights, self.camera)

        return jax.vmap(one)(jnp.arange(2))
