"""Procedural living rooms and FurnMove's episodes, built once with numpy (not traced).

Grid convention (the ray caster's): cell ``[i, j]`` covers ``x in [i, i + 1)`` and
``y in [j, j + 1)`` cells; rotations count clockwise from north (+y): 0 N, 1 E, 2 S, 3 W.

The TV (13 cells) is placed by its centre cell (the "anchor") and a rotation. At rotation 0 its
3-cell row lies north of its two 5-cell rows (cordial-sync's television points); the footprint
turns clockwise with the rotation. The dresser (5 x 3 cells, or 3 x 5 turned) is placed by its
centre. Agents stand on the ring: free cells off the TV within ``ring_m`` of the TV's centre.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from g2p_envs.furnmove.config import FurnMoveConfig

# Unit steps per rotation: north, east, south, west (x, y).
DIRECTIONS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], np.int32)


def rotate_cw(offsets: np.ndarray, times: int) -> np.ndarray:
    """int[K, 2] (dx, dy) offsets turned ``times`` quarter turns clockwise."""
    out = np.asarray(offsets)
    for _ in range(times % 4):
        out = np.stack([out[:, 1], -out[:, 0]], axis=1)
    return out


TV_ROT0 = np.array([(dx, 1) for dx in (-1, 0, 1)] + [(dx, 0) for dx in range(-2, 3)]
                   + [(dx, -1) for dx in range(-2, 3)], np.int32)
# TV_OFFSETS[r]: int32[13, 2], the TV's cells relative to its anchor at rotation r.
TV_OFFSETS = np.stack([rotate_cw(TV_ROT0, r) for r in range(4)]).astype(np.int32)
# DRESSER_OFFSETS[o]: int32[15, 2]; o = 0: 5 cells along x, 1: 5 cells along y.
DRESSER_OFFSETS = np.stack([
    np.array([(dx, dy) for dx in range(-2, 3) for dy in range(-1, 2)], np.int32),
    np.array([(dx, dy) for dx in range(-1, 2) for dy in range(-2, 3)], np.int32),
])


def ring_offsets(cfg: FurnMoveConfig) -> np.ndarray:
    """int32[K, 2]: offsets from the TV's anchor within ``ring_m`` (the TV's own cells
    included; they are removed per rotation)."""
    r = cfg.ring_m / cfg.cell_m
    span = int(np.floor(r))
    cells = [(dx, dy) for dx in range(-span, span + 1) for dy in range(-span, span + 1)
             if dx * dx + dy * dy <= r * r]
    return np.array(cells, np.int32)


@dataclasses.dataclass(frozen=True)
class Rooms:
    """Rooms of one split, padded to G x G cells.

    Attributes:
        free: bool[R, G, G]; floor not covered by furniture (walls and padding are not free).
        furniture: bool[R, G, G]; cells of furniture.
        tv_ok: bool[R, 4, G, G]; the TV's anchor may stand there at that rotation (all 13 cells
            free; the dresser never blocks the TV).
    """

    free: np.ndarray
    furniture: np.ndarray
    tv_ok: np.ndarray


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Initial states, one row per episode.

    Attributes:
        room: int32[E]; the room's index in its split.
        dresser: int32[E, 3]; dresser centre (x, y) and orientation (0: 5 cells along x).
        tv: int32[E, 3]; TV anchor (x, y) and rotation.
        agents: int32[E, 2, 3]; each agent's cell (x, y) and rotation.
    """

    room: np.ndarray
    dresser: np.ndarray
    tv: np.ndarray
    agents: np.ndarray


def footprint_ok(free: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """bool[G, G]: every cell ``c + offset`` is inside the grid and free."""
    g = free.shape[0]
    ok = np.ones_like(free)
    for dx, dy in offsets:
        shifted = np.zeros_like(free)
        xs = slice(max(0, -dx), min(g, g - dx))
        ys = slice(max(0, -dy), min(g, g - dy))
        shifted[xs, ys] = free[max(0, dx):min(g, g + dx), max(0, dy):min(g, g + dy)]
        ok &= shifted
    return ok


def make_room(rng: np.random.Generator, cfg: FurnMoveConfig) -> tuple[np.ndarray, np.ndarray]:
    """(free, furniture), both bool[G, G]: a rectangular room with furniture along the walls,
    drawn until the TV has room to stand somewhere at every rotation."""
    g = cfg.grid_size
    while True:
        w, h = (int(rng.integers(cfg.room_cells[0], cfg.room_cells[1] + 1)) for _ in range(2))
        x0, y0 = int(rng.integers(1, g - w)), int(rng.integers(1, g - h))
        floor = np.zeros((g, g), bool)
        floor[x0:x0 + w, y0:y0 + h] = True
        furniture = np.zeros((g, g), bool)
        for _ in range(int(rng.integers(cfg.furniture[0], cfg.furniture[1] + 1))):
            lo, hi = cfg.furniture_cells
            long_, short = int(rng.integers(lo, hi + 1)), int(rng.integers(lo, min(hi, 3) + 1))
            side = int(rng.integers(4))  # the wall it stands against: N, E, S, W
            if side in (0, 2):
                fw, fh = long_, short
                fx = x0 + int(rng.integers(0, w - fw + 1))
                fy = y0 + h - fh if side == 0 else y0
            else:
                fw, fh = short, long_
                fy = y0 + int(rng.integers(0, h - fh + 1))
                fx = x0 + w - fw if side == 1 else x0
            furniture[fx:fx + fw, fy:fy + fh] = True
        free = floor & ~furniture
        if all(footprint_ok(free, TV_OFFSETS[r]).sum() >= 4 for r in range(4)):
            return free, furniture


def tv_ok_masks(free: np.ndarray) -> np.ndarray:
    """bool[4, G, G]: where the TV's anchor may be at each rotation."""
    return np.stack([footprint_ok(free, TV_OFFSETS[r]) for r in range(4)])


def _shift(mask: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``out[c] = mask[c + d]`` (False off the grid)."""
    g = mask.shape[-1]
    out = np.zeros_like(mask)
    dx, dy = int(d[0]), int(d[1])
    out[..., max(0, -dx):min(g, g - dx), max(0, -dy):min(g, g - dy)] = \
        mask[..., max(0, dx):min(g, g + dx), max(0, dy):min(g, g + dy)]
    return out


def can_reach(tv_ok: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """bool[4, G, G]: TV states (rotation, anchor) from which the TV alone can reach a ``goal``
    state (bool[4, G, G]) by unit moves and clockwise quarter turns through valid states (the
    agents' own constraints are left out)."""
    reach = goal & tv_ok
    while True:
        new = reach.copy()
        for d in DIRECTIONS:
            new |= tv_ok & _shift(reach, d)
        new |= tv_ok & np.roll(reach, -1, axis=0)  # rotation r -> r + 1
        if (new == reach).all():
            return reach
        reach = new


def goal_mask(cfg: FurnMoveConfig, centre: tuple[int, int]) -> np.ndarray:
    """bool[G, G]: anchors within the success distance (Manhattan) of the dresser centre."""
    g = cfg.grid_size
    x, y = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    return np.abs(x - centre[0]) + np.abs(y - centre[1]) <= cfg.success_m / cfg.cell_m


def _cells(offsets: np.ndarray, anchor) -> np.ndarray:
    return offsets + np.asarray(anchor, np.int32)[None]


def ring_cells(cfg: FurnMoveConfig, standable: np.ndarray, tv: tuple[int, int, int]
               ) -> np.ndarray:
    """int[K, 2]: the cells where an agent may stand around the TV at ``tv`` (x, y, rot)."""
    g = standable.shape[0]
    tv_cells = {tuple(c) for c in _cells(TV_OFFSETS[tv[2]], tv[:2])}
    out = [c for c in _cells(ring_offsets(cfg), tv[:2])
           if tuple(c) not in tv_cells and 0 <= c[0] < g and 0 <= c[1] < g
           and standable[c[0], c[1]]]
    return np.array(out, np.int32).reshape(-1, 2)


def sample_episodes(rng: np.random.Generator, cfg: FurnMoveConfig, room: int, free: np.ndarray,
                    tv_ok: np.ndarray, count: int) -> list[tuple]:
    """``count`` episodes ``(room, dresser, tv, agents)`` in one room, ``dressers_per_room``
    dresser placements sharing them."""
    g = cfg.grid_size
    placements = [(o, x, y) for o in range(2)
                  for x, y in np.argwhere(footprint_ok(free, DRESSER_OFFSETS[o]))]
    order = rng.permutation(len(placements))
    episodes: list[tuple] = []
    per_dresser = -(-count // cfg.dressers_per_room)
    x, y = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    for index in order:
        if len(episodes) >= count:
            break
        o, dx_, dy_ = (int(v) for v in placements[index])
        standable = free.copy()
        cells = _cells(DRESSER_OFFSETS[o], (dx_, dy_))
        standable[cells[:, 0], cells[:, 1]] = False
        goal = np.broadcast_to(goal_mask(cfg, (dx_, dy_)), tv_ok.shape)
        reach = can_reach(tv_ok, goal)
        far = (np.abs(x - dx_) + np.abs(y - dy_)) >= cfg.min_start_distance
        starts = np.argwhere(reach & far[None])
        if len(starts) == 0:
            continue
        made = 0
        for _ in range(20 * per_dresser):
            if made >= per_dresser or len(episodes) >= count:
                break
            r, tx, ty = (int(v) for v in starts[rng.integers(len(starts))])
            ring = ring_cells(cfg, standable, (tx, ty, r))
            if len(ring) < 2:
                continue
            i, j = rng.choice(len(ring), 2, replace=False)
            a, b = ring[i], ring[j]
            if np.abs(a - b).max() < cfg.min_agent_separation:
                continue
            rots = rng.integers(0, 4, 2)
            agents = np.array([(*a, rots[0]), (*b, rots[1])], np.int32)
            episodes.append((room, (dx_, dy_, o), (tx, ty, r), agents))
            made += 1
    if len(episodes) < count:
        raise RuntimeError(f"room {room}: only {len(episodes)} of {count} episodes could be "
                           "placed; the rooms are too cramped for these settings")
    return episodes


def build_split(cfg: FurnMoveConfig, split: str) -> tuple[Rooms, Episodes]:
    """The rooms and episodes of ``split`` ("train", "val" or "test"), seeded by the config's
    seed and the split (so the splits never share a room)."""
    num = {"train": cfg.num_train_rooms, **cfg.num_eval_rooms}[split]
    per_room = cfg.train_episodes_per_room if split == "train" else cfg.eval_episodes_per_room
    rng = np.random.default_rng([cfg.seed, ("train", "val", "test").index(split)])
    free, furniture, tv_ok, episodes = [], [], [], []
    for room in range(num):
        f, furn = make_room(rng, cfg)
        ok = tv_ok_masks(f)
        free.append(f)
        furniture.append(furn)
        tv_ok.append(ok)
        episodes += sample_episodes(rng, cfg, room, f, ok, per_room)
    rooms = Rooms(np.stack(free), np.stack(furniture), np.stack(tv_ok))
    table = Episodes(
        room=np.array([e[0] for e in episodes], np.int32),
        dresser=np.array([e[1] for e in episodes], np.int32),
        tv=np.array([e[2] for e in episodes], np.int32),
        agents=np.stack([e[3] for e in episodes]).astype(np.int32),
    )
    return rooms, table
