"""PointGoal navigation: the environment (dynamics, metrics, views, oracle).

Conventions (see also :mod:`~g2p_envs.pointnav.scenes` and :mod:`~g2p_envs.pointnav.dynamics`):
positions are (x, y) metres with ``grid[i, j]`` covering ``[i*cell, (i+1)*cell) x [j*cell,
(j+1)*cell)``; heading in radians in [-pi, pi), 0 = +x, counter-clockwise positive, TURN_LEFT
increases it. Actions (habitat order): 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT.

All array data (scenes, distance fields, episode tables of every split, palettes, the task's
scalar constants) lives in :class:`PointNavParams`; the state only holds indices and the pose, so
``step``/``view`` gather the few cells they need from the params.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from g2p_envs.core import Env, RewardParts, TimeStep
from g2p_envs.pointnav import dynamics, episodes, scenes, views
from g2p_envs.pointnav.config import PointNavConfig
from g2p_envs.pointnav.geodesic import UNREACHABLE, blocked_sums, compute_fields, geodesic_at
from g2p_envs.render import raycast

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
SPLITS = ("train", "val", "test")
_SPLIT_CODES = {"train": 1, "val": 2, "test": 3}
# The indep reward part (goal-independent time penalty), per step.
STEP_PENALTY = -0.01
# Spare candidate goals per scene, in case some goal has too few valid starts.
_SPARE_GOALS = 4


class EpisodeTable(struct.PyTreeNode):
    """Fixed episodes of one split; E episodes.

    Attributes:
        scene: int32[E]; index into the scene arrays of :class:`PointNavParams`.
        field: int32[E]; index into ``PointNavParams.fields`` (the goal's distance field).
        start: f32[E, 2]; start position (m).
        heading: f32[E]; start heading (rad).
        goal: f32[E, 2]; goal position (m), a cell centre.
        d0: f32[E]; geodesic start distance (m) as computed by the generator.
    """

    scene: jax.Array
    field: jax.Array
    start: jax.Array
    heading: jax.Array
    goal: jax.Array
    d0: jax.Array

    @property
    def num_episodes(self) -> int:
        return int(self.scene.shape[0])


class PointNavParams(struct.PyTreeNode):
    """All array data of a PointNav world (pass it to jitted functions as an argument).

    S scenes of N x N cells (train, then val, then test scenes), F distance fields.

    Attributes:
        nav: bool[S, N, N]; navigable cells.
        nav_sums: int32[S, N + 1, N + 1]; prefix sums of the blocked cells
            (:func:`g2p_envs.pointnav.geodesic.blocked_sums`), for line-of-sight tests.
        solid: uint8[S, N, N]; 0 free, 1 wall, >= 2 obstacle colour.
        region: uint8[S, N, N]; room id of free cells (0 on solid cells).
        fields: f32 or f16[F, N + 1, N + 1]; geodesic distance (m) from each lattice vertex
            to each field's goal (:mod:`g2p_envs.pointnav.geodesic`), 1e3 where
            unreachable.
        palette: :class:`raycast.Palette` with a leading scene axis on every leaf.
        train, val, test: :class:`EpisodeTable` per split.
        max_steps: int32[]; step limit T.
        success_distance: f32[]; STOP below this geodesic distance (m) succeeds.
        forward_m: f32[]; length of MOVE_FORWARD (m).
        turn_rad: f32[]; TURN_LEFT / TURN_RIGHT angle (rad).
    """

    nav: jax.Array
    nav_sums: jax.Array
    solid: jax.Array
    region: jax.Array
    fields: jax.Array
    palette: raycast.Palette
    train: EpisodeTable
    val: EpisodeTable
    test: EpisodeTable
    max_steps: jax.Array
    success_distance: jax.Array
    forward_m: jax.Array
    turn_rad: jax.Array


class PointNavState(struct.PyTreeNode):
    """State of one episode (small; scene data is gathered from the params by index).

    Attributes:
        scene: int32[]; scene index.
        field: int32[]; distance-field index of the goal.
        episode: int32[]; index of the episode in its split's table (for bookkeeping).
        pos: f32[1, 2]; agent position (m), leading agent axis.
        heading: f32[1]; agent heading (rad).
        goal: f32[2]; goal position (m).
        t: int32[]; steps taken.
        prev_distance: f32[]; geodesic distance to the goal after the previous step (m).
        path_length: f32[]; Euclidean length of the path walked so far (m).
        d0: f32[]; geodesic distance at the start (m).
    """

    scene: jax.Array
    field: jax.Array
    episode: jax.Array
    pos: jax.Array
    heading: jax.Array
    goal: jax.Array
    t: jax.Array
    prev_distance: jax.Array
    path_length: jax.Array
    d0: jax.Array


# Redraws of one val/test scene before giving up on making it differ from the train scenes.
_MAX_REDRAWS = 1000


def split_scenes(cfg: PointNavConfig) -> dict[str, list[tuple[scenes.Scene, np.random.Generator]]]:
    """Every split's scenes (``cfg.num_<split>_scenes`` each), with the generator each was drawn
    from (its episodes are drawn from it next). Scene k of a split draws from the seed stream
    ``[seed, split code, k]``; a val or test scene whose layout is within
    ``cfg.min_layout_difference`` of a train scene's (:func:`scenes.layout_difference`) is
    redrawn from ``[seed, split code, k, attempt]``."""
    out: dict[str, list] = {}
    train_solid = None
    for split in SPLITS:
        count = getattr(cfg, f"num_{split}_scenes")
        out[split] = []
        for k in range(count):
            for attempt in range(_MAX_REDRAWS):
                stream = [cfg.seed, _SPLIT_CODES[split], k] + ([attempt] if attempt else [])
                rng = np.random.default_rng(stream)
                scene = scenes.generate_scene(rng, cfg)
                if train_solid is None or len(train_solid) == 0 or scenes.layout_difference(
                        scene.solid, train_solid).min() >= cfg.min_layout_difference:
                    break
            else:
                raise RuntimeError(f"{split} scene {k}: no layout differs from every train "
                                   f"scene in {cfg.min_layout_difference:.0%} of its cells")
            out[split].append((scene, rng))
        if split == "train":
            train_solid = np.stack([s.solid for s, _ in out["train"]]) if count else None
    return out


def _split_sizes(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (1 if k < extra else 0) for k in range(parts)]


class PointNav(Env[PointNavState, PointNavParams]):
    """PointGoal navigation in procedural multi-room floorplans, with a grid and a pixels view.

    Static attributes besides the protocol's: ``cfg`` (the :class:`PointNavConfig`), ``shape``
    (grid cells per side, (N, N)), ``camera`` (the ray caster's :class:`raycast.Camera`),
    ``max_steps`` and ``num_headings`` (36 reachable headings).

    Construction generates the scenes of all splits, their goal distance fields (JAX) and the
    episode tables (numpy rejection sampling), deterministically from ``cfg.seed``.
    """

    num_agents = 1
    num_actions = 4
    view_names = ("grid", "pixels")

    def __init__(self, cfg: PointNavConfig, params: PointNavParams | None = None):
        self.cfg = cfg
        n = cfg.map_cells
        self.shape = (n, n)
        self.camera = raycast.Camera(
            width=cfg.image_size,
            height=cfg.image_size,
            hfov_deg=cfg.hfov_deg,
            camera_height_m=cfg.camera_height_m,
            wall_height_m=cfg.wall_height_m,
        )
        self.num_headings = int(round(360.0 / cfg.turn_deg))
        # Static step limit (e.g. to bound evaluation loops); ``params.max_steps`` is the leaf
        # that step uses, equal to it unless a caller replaces it.
        self.max_steps = cfg.max_steps
        self._params = self._build() if params is None else params

    # Config fields that only shape the views, not the world that ``_build`` makes.
    VIEW_FIELDS = ("image_size", "grid_size", "grid_cell_m", "hfov_deg", "camera_height_m",
                   "wall_height_m")

    def with_views(self, **changes: Any) -> PointNav:
        """The same world (scenes, episodes, fields: shared, not rebuilt) seen through other
        view settings, e.g. ``with_views(image_size=256)``. Only :attr:`VIEW_FIELDS` may change."""
        bad = sorted(set(changes) - set(self.VIEW_FIELDS))
        if bad:
            raise ValueError(f"with_views changes only {self.VIEW_FIELDS}, not {bad}")
        return PointNav(dataclasses.replace(self.cfg, **changes), params=self._params)

    # ------------------------------------------------------------------ construction
    def _build(self) -> PointNavParams:
        cfg = self.cfg
        plan = [
            (
                "train",
                cfg.num_train_scenes,
                cfg.train_goals_per_scene,
                cfg.train_starts_per_goal,
                [None] * cfg.num_train_scenes,
            ),
        ]
        for split, count, total in (
            ("val", cfg.num_val_scenes, cfg.num_val_episodes),
            ("test", cfg.num_test_scenes, cfg.num_test_episodes),
        ):
            sizes = _split_sizes(total, count) if count else []
            goals = max(1, cfg.eval_goals_per_scene)
            plan.append((split, count, goals, None, sizes))

        # 1) scenes (val and test layouts unlike any train one) and candidate goals.
        drawn = split_scenes(cfg)
        all_scenes, rngs, cand, cand_owner, needed = [], [], [], [], []
        for split, count, goals, _, sizes in plan:
            for k in range(count):
                scene, rng = drawn[split][k]
                want = goals if sizes[k] is None else min(goals, sizes[k])
                goal_cells = episodes.candidate_goals(
                    rng, scene.nav, cfg.cell_m, want + _SPARE_GOALS, cfg.min_island_radius_m
                )
                for r, g in enumerate(goal_cells):
                    cand.append(g)
                    cand_owner.append(len(all_scenes))
                    needed.append(r < want)
                all_scenes.append(scene)
                rngs.append(rng)
        navs = np.stack([s.nav for s in all_scenes])
        cand = np.asarray(cand, np.int64).reshape(-1, 2)
        cand_owner = np.asarray(cand_owner)
        # Spare goals are only computed for a scene whose first goals lack valid starts (rare).
        fields: dict[int, np.ndarray] = {}

        def compute(ids: np.ndarray) -> None:
            out = compute_fields(navs[cand_owner[ids]], cand[ids], cfg.cell_m)
            fields.update(zip(ids.tolist(), out, strict=True))

        compute(np.flatnonzero(needed))

        def field_of(c: int) -> np.ndarray:
            if c not in fields:
                own = np.flatnonzero(cand_owner == cand_owner[c])
                compute(np.asarray([r for r in own.tolist() if r not in fields]))
            return fields[c]

        # 2) episodes per scene, keeping only the fields that some episode uses.
        kept_fields: list[np.ndarray] = []
        tables = {}
        scene_id = 0
        for split, count, goals, starts, sizes in plan:
            rows = []
            for k in range(count):
                rng = rngs[scene_id]
                own = np.flatnonzero(cand_owner == scene_id)
                if sizes[k] is None:
                    n_goals, n_starts, total = goals, starts, None
                else:
                    n_goals = min(goals, sizes[k])
                    n_starts, total = -(-sizes[k] // n_goals), sizes[k]
                accepted, ids = [], []
                full = 0
                for c in own.tolist():
                    acc = episodes.accept_starts(
                        rng,
                        field_of(c),
                        navs[scene_id],
                        cand[c],
                        cfg.cell_m,
                        cfg.min_geodesic_m,
                        cfg.max_geodesic_m,
                        min_ratio=cfg.min_geodesic_ratio,
                    )
                    accepted.append(acc)
                    ids.append(c)
                    full += len(acc[0]) >= n_starts
                    if full >= n_goals:
                        break
                chosen = episodes.pick_episodes(ids, accepted, n_goals, n_starts, total)
                remap = {}
                for c, start, d0 in chosen:
                    if c not in remap:
                        remap[c] = len(kept_fields)
                        kept_fields.append(fields[c])
                    goal = (cand[c] + 0.5) * cfg.cell_m
                    heading = rng.uniform(-np.pi, np.pi)
                    rows.append((scene_id, remap[c], start, heading, goal, d0))
                scene_id += 1
            tables[split] = self._table(rows)

        field_arr = np.stack(kept_fields).astype(np.dtype(cfg.field_dtype))
        palette = raycast.Palette(
            solid=jnp.asarray(np.stack([s.colors for s in all_scenes])),
            floor=jnp.asarray(np.stack([s.floor for s in all_scenes])),
            ceiling=jnp.asarray(np.stack([s.ceiling for s in all_scenes])),
            stripe_m=jnp.asarray([s.stripe_m for s in all_scenes], jnp.float32),
            tile_m=jnp.asarray([s.tile_m for s in all_scenes], jnp.float32),
        )
        return PointNavParams(
            nav=jnp.asarray(navs),
            nav_sums=jnp.asarray(np.stack([blocked_sums(nav) for nav in navs])),
            solid=jnp.asarray(np.stack([s.solid for s in all_scenes])),
            region=jnp.asarray(np.stack([s.region for s in all_scenes])),
            fields=jnp.asarray(field_arr),
            palette=palette,
            train=tables["train"],
            val=tables["val"],
            test=tables["test"],
            max_steps=jnp.asarray(cfg.max_steps, jnp.int32),
            success_distance=jnp.asarray(cfg.success_distance_m, jnp.float32),
            forward_m=jnp.asarray(cfg.forward_m, jnp.float32),
            turn_rad=jnp.asarray(math.radians(cfg.turn_deg), jnp.float32),
        )

    @staticmethod
    def _table(rows: list) -> EpisodeTable:
        if not rows:
            return EpisodeTable(
                scene=jnp.zeros((0,), jnp.int32),
                field=jnp.zeros((0,), jnp.int32),
                start=jnp.zeros((0, 2), jnp.float32),
                heading=jnp.zeros((0,), jnp.float32),
                goal=jnp.zeros((0, 2), jnp.float32),
                d0=jnp.zeros((0,), jnp.float32),
            )
        scene, field, start, heading, goal, d0 = zip(*rows, strict=True)
        return EpisodeTable(
            scene=jnp.asarray(scene, jnp.int32),
            field=jnp.asarray(field, jnp.int32),
            start=jnp.asarray(np.stack(start), jnp.float32),
            heading=jnp.asarray(heading, jnp.float32),
            goal=jnp.asarray(np.stack(goal), jnp.float32),
            d0=jnp.asarray(d0, jnp.float32),
        )

    # ------------------------------------------------------------------ protocol
    @property
    def default_params(self) -> PointNavParams:
        return self._params

    def num_eval_episodes(self, split: str = "val") -> int:
        """Number of fixed episodes of ``split`` ("train", "val" or "test")."""
        return self._table_of(self._params, split).num_episodes

    @staticmethod
    def _table_of(params: PointNavParams, split: str) -> EpisodeTable:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; splits are {SPLITS}")
        return getattr(params, split)

    def distance(self, params: PointNavParams, scene: jax.Array, field: jax.Array,
                 goal: jax.Array, pos: jax.Array) -> jax.Array:
        """Geodesic distance f32[] (m) of pos f32[2] to ``goal`` f32[2], the goal of distance
        field ``field`` in scene ``scene``."""
        return geodesic_at(params.fields[field], params.nav_sums[scene], pos, goal,
                           self.cfg.cell_m)

    def _nav_at(self, params: PointNavParams, scene: jax.Array):
        return lambda ix, iy: params.nav[scene, ix, iy]

    def init_state(
        self,
        params: PointNavParams,
        scene: jax.Array,
        field: jax.Array,
        pos: jax.Array,
        heading: jax.Array,
        goal: jax.Array,
        episode: jax.Array | int = -1,
    ) -> tuple[PointNavState, TimeStep]:
        """A fresh episode at an explicit pose (scripted tests, demos).

        Args:
            scene: int32[] scene index; field: int32[] distance-field index of the goal;
            pos: f32[2] (m); heading: f32[] (rad); goal: f32[2] (m), the field's goal.

        Returns:
            (state, TimeStep with zero rewards, not done).
        """
        pos = jnp.asarray(pos, jnp.float32)
        field = jnp.asarray(field, jnp.int32)
        # d0 and the running distance come from the same function step uses, so the first
        # progress reward is exact.
        goal = jnp.asarray(goal, jnp.float32)
        d0 = self.distance(params, scene, field, goal, pos)
        state = PointNavState(
            scene=jnp.asarray(scene, jnp.int32),
            field=field,
            episode=jnp.asarray(episode, jnp.int32),
            pos=pos[None, :],
            heading=jnp.asarray(heading, jnp.float32).reshape(1),
            goal=jnp.asarray(goal, jnp.float32),
            t=jnp.zeros((), jnp.int32),
            prev_distance=d0,
            path_length=jnp.zeros((), jnp.float32),
            d0=d0,
        )
        zero = jnp.zeros((), jnp.float32)
        metrics = {
            "success": zero,
            "spl": zero,
            "distance_to_goal": d0,
            "path_length": zero,
            "episode_steps": zero,
        }
        ts = TimeStep(
            reward_parts=RewardParts.zeros(self.num_agents),
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            time_frac=zero,
            metrics=metrics,
            reward=jnp.zeros((self.num_agents,), jnp.float32),
        )
        return state, ts

    def _start(
        self, table: EpisodeTable, index: jax.Array, params: PointNavParams
    ) -> tuple[PointNavState, TimeStep]:
        index = jnp.asarray(index, jnp.int32)
        return self.init_state(
            params,
            table.scene[index],
            table.field[index],
            table.start[index],
            table.heading[index],
            table.goal[index],
            index,
        )

    def reset(self, key: jax.Array, params: PointNavParams) -> tuple[PointNavState, TimeStep]:
        """Uniformly random episode of the train table."""
        index = jax.random.randint(key, (), 0, params.train.scene.shape[0])
        return self._start(params.train, index, params)

    def reset_eval(
        self, index: jax.Array, params: PointNavParams, split: str = "val"
    ) -> tuple[PointNavState, TimeStep]:
        """Fixed episode ``index`` (int32[], may be traced) of ``split`` (static string)."""
        return self._start(self._table_of(params, split), index, params)

    def step(
        self, key: jax.Array, state: PointNavState, action: jax.Array, params: PointNavParams
    ) -> tuple[PointNavState, TimeStep]:
        """One step; ``action`` int32[1]. The dynamics are deterministic (key unused)."""
        del key
        cfg = self.cfg
        a = jnp.asarray(action).reshape(-1)[0]
        pos, heading = state.pos[0], state.heading[0]
        moved = dynamics.move_forward(
            self._nav_at(params, state.scene),
            self.shape,
            cfg.cell_m,
            pos,
            heading,
            params.forward_m,
            cfg.num_substeps,
        )
        new_pos = jnp.where(a == MOVE_FORWARD, moved, pos)
        turn = jnp.where(a == TURN_LEFT, 1.0, jnp.where(a == TURN_RIGHT, -1.0, 0.0))
        new_heading = dynamics.wrap_angle(heading + turn * params.turn_rad)

        dist = self.distance(params, state.scene, state.field, state.goal, new_pos)
        stop = a == STOP
        success = stop & (dist < params.success_distance)
        t = state.t + 1
        path_length = state.path_length + jnp.linalg.norm(new_pos - pos)
        success_f = success.astype(jnp.float32)
        spl = success_f * state.d0 / jnp.maximum(jnp.maximum(state.d0, path_length), 1e-6)

        new_state = state.replace(
            pos=new_pos[None, :],
            heading=new_heading[None],
            t=t,
            prev_distance=dist,
            path_length=path_length,
        )
        parts = RewardParts(
            success=success_f[None],
            progress=(state.prev_distance - dist)[None],
            indep=jnp.full((self.num_agents,), STEP_PENALTY, jnp.float32),
        )
        metrics = {
            "success": success_f,
            "spl": spl,
            "distance_to_goal": dist,
            "path_length": path_length,
            "episode_steps": t.astype(jnp.float32),
        }
        ts = TimeStep(
            reward_parts=parts,
            terminated=stop,
            truncated=(t >= params.max_steps) & ~stop,
            time_frac=t.astype(jnp.float32) / params.max_steps.astype(jnp.float32),
            metrics=metrics,
            reward=jnp.zeros((self.num_agents,), jnp.float32),
        )
        return new_state, ts

    def view(self, name: str, state: PointNavState, params: PointNavParams) -> dict:
        """``"grid"``: {"map": f32[1, G, G, 2], "goal": f32[1, 2]};
        ``"pixels"``: {"rgb": uint8[1, S, S, 3], "goal": f32[1, 2]}.

        goal = (rho, phi): metres, radians in (-pi, pi], 0 ahead, positive to the left.
        """
        self.check_view_name(name)
        cfg = self.cfg
        pos, heading = state.pos[0], state.heading[0]
        goal = views.goal_polar(pos, heading, state.goal)[None, :]
        scene = state.scene
        if name == "grid":
            grid = views.grid_map(
                lambda ix, iy: params.solid[scene, ix, iy] > 0,
                self.shape,
                cfg.cell_m,
                pos,
                heading,
                state.goal,
                cfg.grid_size,
                cfg.grid_cell_m,
            )
            return {"map": grid[None], "goal": goal}
        palette = jax.tree.map(lambda x: x[scene], params.palette)

        def lookup(ix, iy):
            return (
                params.solid[scene, ix, iy].astype(jnp.int32),
                params.region[scene, ix, iy].astype(jnp.int32),
            )

        rgb = views.first_person(lookup, self.shape, cfg.cell_m, pos, heading, palette, self.camera)
        return {"rgb": rgb[None], "goal": goal}

    # ------------------------------------------------------------------ expert
    def oracle_action(self, state: PointNavState, params: PointNavParams) -> jax.Array:
        """Shortest-path follower, int32[1].

        STOP once the geodesic distance is below ``success_distance - 0.05`` m. Otherwise it
        looks one MOVE_FORWARD ahead along every heading the agent can reach by turning (the
        current one plus multiples of the turn angle), keeps the headings whose straight move is
        collision-free (every sub-step point navigable), and picks the one whose end point is
        closest to the goal along the distance field, with a tiny penalty per turn so that ties
        keep the current heading: MOVE_FORWARD if that is the current heading, else a turn
        towards it the short way round. Because the candidates are exactly the reachable
        headings, the follower never oscillates around a desired direction.
        """
        cfg = self.cfg
        pos, heading = state.pos[0], state.heading[0]
        k = jnp.arange(self.num_headings)
        headings = heading + k.astype(jnp.float32) * params.turn_rad
        dirs = jnp.stack([jnp.cos(headings), jnp.sin(headings)], axis=-1)  # [H, 2]
        frac = jnp.arange(1, cfg.num_substeps + 1, dtype=jnp.float32) / cfg.num_substeps
        pts = pos + (params.forward_m * frac)[None, :, None] * dirs[:, None, :]  # [H, n, 2]
        ij = jnp.floor(pts / cfg.cell_m).astype(jnp.int32)
        limit = jnp.array(self.shape)
        inside = jnp.all((ij >= 0) & (ij < limit), axis=-1)
        ij = jnp.clip(ij, 0, limit - 1)
        free = inside & params.nav[state.scene, ij[..., 0], ij[..., 1]]
        clear = jnp.all(free, axis=1)  # [H]
        ends = pts[:, -1]
        reach = jax.vmap(lambda q: self.distance(params, state.scene, state.field, state.goal,
                                                 q))(ends)
        turns = jnp.minimum(k, self.num_headings - k)
        cost = jnp.where(clear, reach, 2 * UNREACHABLE) + 1e-3 * turns
        best = jnp.argmin(cost)
        here = self.distance(params, state.scene, state.field, state.goal, pos)
        turn_action = jnp.where(best <= self.num_headings // 2, TURN_LEFT, TURN_RIGHT)
        move = jnp.where(best == 0, MOVE_FORWARD, turn_action)
        action = jnp.where(here < params.success_distance - 0.05, STOP, move)
        return action.astype(jnp.int32)[None]
