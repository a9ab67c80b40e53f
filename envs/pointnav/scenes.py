"""Procedural multi-room floorplans (numpy, run once at construction).

A scene is a square occupancy grid of ``N x N`` cells of ``cell_m`` metres. Grid convention, used
by the whole task: ``grid[i, j]`` is the cell covering ``x in [i*cell, (i+1)*cell)`` and
``y in [j*cell, (j+1)*cell)``, so the first index is x and the second y (plot with ``grid.T`` and
``origin="lower"``).

Generation: an outer wall; rooms by recursive binary partitioning of the interior with interior
walls (>= 0.2 m thick); one doorway (0.8-1.2 m) through every partition wall, so all rooms connect
(each wall joins the two halves of the split that made it); random rectangular obstacles
("furniture") inside rooms, kept out of a zone in front of every doorway and rejected when they
would split the navigable space, so the whole navigable space stays one connected region.
"""

from __future__ import annotations

import colorsys
import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

if TYPE_CHECKING:
    from g2p_envs.pointnav.config import PointNavConfig

# Materials of the ``solid`` grid: 0 free, 1 wall, 2.. obstacle colours.
FREE = 0
WALL = 1
NUM_OBSTACLE_COLOURS = 6
NUM_MATERIALS = 2 + NUM_OBSTACLE_COLOURS


@dataclasses.dataclass
class Scene:
    """One floorplan and its palette (all numpy).

    Attributes:
        solid: uint8[N, N]; 0 free, 1 wall, >= 2 obstacle (the value picks its colour).
        region: uint8[N, N]; room id (1..num_rooms) of free cells, 0 on solid cells.
        nav: bool[N, N]; navigable cells: free and with the cell centre farther than the agent
            radius from every solid cell (and from the map border).
        colors: uint8[NUM_MATERIALS, max_rooms + 1, 3]; colour of a solid cell of material m seen
            from a free cell of region r is ``colors[m, r]`` (walls vary by room, obstacles not).
        floor: uint8[2, 3]; the two colours of the floor checker.
        ceiling: uint8[3].
        stripe_m: float; period of the wall stripe pattern along a wall.
        tile_m: float; floor tile size.
        num_rooms: int.
    """

    solid: np.ndarray
    region: np.ndarray
    nav: np.ndarray
    colors: np.ndarray
    floor: np.ndarray
    ceiling: np.ndarray
    stripe_m: float
    tile_m: float
    num_rooms: int


def inflate(solid: np.ndarray, cell_m: float, radius_m: float) -> np.ndarray:
    """Navigable mask: free cells whose centre is farther than ``radius_m`` from any solid cell.

    Args:
        solid: bool[N, M]; True where a cell is an obstacle. Outside the grid counts as solid.
        cell_m: cell size in metres.
        radius_m: agent radius in metres.

    Returns:
        bool[N, M].
    """
    reach = int(np.ceil(radius_m / cell_m + 0.5))
    padded = np.pad(solid, reach, constant_values=True)
    blocked = solid.copy()
    n, m = solid.shape
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            # Distance from a cell centre to the nearest point of the cell at offset (di, dj).
            ex = max(abs(di) - 0.5, 0.0) * cell_m
            ey = max(abs(dj) - 0.5, 0.0) * cell_m
            if np.hypot(ex, ey) <= radius_m + 1e-9:
                blocked |= padded[reach + di : reach + di + n, reach + dj : reach + dj + m]
    return ~blocked


def components(nav: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected components of the navigable mask.

    The geodesic graph is 8-connected but forbids cutting corners, so its connectivity is exactly
    4-connectivity. Returns (labels int32[N, M] with 0 off the mask, number of components).
    """
    labels, count = ndimage.label(nav, structure=ndimage.generate_binary_structure(2, 1))
    return labels.astype(np.int32), int(count)


def _room_colours(rng: np.random.Generator, max_rooms: int) -> np.ndarray:
    colors = np.zeros((NUM_MATERIALS, max_rooms + 1, 3), np.uint8)
    base_hue = rng.random()
    for r in range(max_rooms + 1):
        # Golden-ratio hue steps keep neighbouring room ids visibly different.
        hue = (base_hue + 0.618034 * r + 0.05 * rng.standard_normal()) % 1.0
        sat = rng.uniform(0.25, 0.6)
        val = rng.uniform(0.6, 0.9)
        colors[WALL, r] = np.round(np.array(colorsys.hsv_to_rgb(hue, sat, val)) * 255)
    for k in range(NUM_OBSTACLE_COLOURS):
        hue = rng.random()
        rgb = colorsys.hsv_to_rgb(hue, rng.uniform(0.5, 0.85), rng.uniform(0.35, 0.75))
        colors[2 + k, :] = np.round(np.array(rgb) * 255)
    return colors


def _floor_ceiling(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    hue = rng.random()
    sat = rng.uniform(0.1, 0.45)
    val = rng.uniform(0.35, 0.6)
    floor0 = np.array(colorsys.hsv_to_rgb(hue, sat, val))
    floor1 = np.array(colorsys.hsv_to_rgb(hue, sat, val * rng.uniform(0.75, 0.9)))
    ceiling = np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.15), 0.9))
    floor = np.round(np.stack([floor0, floor1]) * 255).astype(np.uint8)
    return floor, np.round(ceiling * 255).astype(np.uint8)


def _partition(
    rng: np.random.Generator, lo: int, hi: int, target: int, min_room: int, wt_range: tuple
) -> tuple[list, list]:
    """Recursive binary partition of the square [lo, hi)^2 into up to ``target`` rooms.

    Returns (rooms, walls): rooms as (x0, x1, y0, y1) half-open cell ranges; walls as
    (axis, s, e, a, b): cells [s, e) along ``axis`` (0 = x), spanning [a, b) along the other.
    """
    rooms = [(lo, hi, lo, hi)]
    walls = []
    wt_min, wt_max = wt_range
    while len(rooms) < target:
        options = []
        for idx, (x0, x1, y0, y1) in enumerate(rooms):
            for axis, size in ((0, x1 - x0), (1, y1 - y0)):
                if size >= 2 * min_room + wt_max:
                    # Prefer splitting the longer side of big rooms.
                    other = (y1 - y0) if axis == 0 else (x1 - x0)
                    options.append((idx, axis, size * other * (1.5 if size >= other else 1.0)))
        if not options:
            break
        weights = np.array([o[2] for o in options], np.float64)
        idx, axis, _ = options[rng.choice(len(options), p=weights / weights.sum())]
        x0, x1, y0, y1 = rooms.pop(idx)
        wt = int(rng.integers(wt_min, wt_max + 1))
        a0, a1 = (x0, x1) if axis == 0 else (y0, y1)
        s = int(rng.integers(a0 + min_room, a1 - min_room - wt + 1))
        if axis == 0:
            rooms += [(x0, s, y0, y1), (s + wt, x1, y0, y1)]
            walls.append((0, s, s + wt, y0, y1))
        else:
            rooms += [(x0, x1, y0, s), (x0, x1, s + wt, y1)]
            walls.append((1, s, s + wt, x0, x1))
    return rooms, walls


def _cells(axis: int, s: int, e: int, a: int, b: int) -> tuple[slice, slice]:
    """Index of the block [s, e) along ``axis`` x [a, b) along the other axis."""
    return (slice(s, e), slice(a, b)) if axis == 0 else (slice(a, b), slice(s, e))


def layout_difference(solid: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Share of cells f64[K] in which the solid layout ``solid`` ([N, N]) differs from each of
    ``others`` ([K, N, N]) (solid vs free; furniture colours do not count)."""
    return ((solid > 0)[None] != (others > 0)).mean(axis=(1, 2))


def generate_scene(rng: np.random.Generator, cfg: PointNavConfig) -> Scene:
    """One random floorplan for ``cfg``; deterministic given ``rng`` (retries until connected)."""
    for _ in range(100):
        scene = _try_generate(rng, cfg)
        if scene is not None:
            return scene
    raise RuntimeError("could not generate a connected floorplan; check the room settings")


def _try_generate(rng: np.random.Generator, cfg: PointNavConfig) -> Scene | None:
    n = cfg.map_cells
    c = cfg.cell_m
    wall_out = max(1, int(round(0.2 / c)))
    wt_range = tuple(max(1, int(round(w / c))) for w in cfg.wall_thickness_m)
    min_room = int(round(cfg.min_room_m / c))
    solid = np.zeros((n, n), np.uint8)
    solid[:wall_out, :] = WALL
    solid[-wall_out:, :] = WALL
    solid[:, :wall_out] = WALL
    solid[:, -wall_out:] = WALL

    target = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))
    rooms, walls = _partition(rng, wall_out, n - wall_out, target, min_room, wt_range)
    region = np.zeros((n, n), np.uint8)
    for r, (x0, x1, y0, y1) in enumerate(rooms):
        region[x0:x1, y0:y1] = r + 1
    for axis, s, e, a, b in walls:
        solid[_cells(axis, s, e, a, b)] = WALL

    # Doorways: the cells just beyond both faces of the wall must be free over the door and a
    # margin, so no perpendicular wall meets the wall inside the doorway.
    margin = max(1, int(round(0.3 / c)))
    keep_out = np.zeros((n, n), bool)
    depth = int(round(0.6 / c))
    for axis, s, e, a, b in walls:
        width = int(round(rng.uniform(*cfg.door_width_m) / c))
        candidates = []
        for d0 in range(a + margin, b - margin - width + 1):
            lo_face = solid[_cells(axis, s - 1, s, d0 - margin, d0 + width + margin)]
            hi_face = solid[_cells(axis, e, e + 1, d0 - margin, d0 + width + margin)]
            if not lo_face.any() and not hi_face.any():
                candidates.append(d0)
        if not candidates:
            return None
        d0 = int(rng.choice(candidates))
        door = _cells(axis, s, e, d0, d0 + width)
        solid[door] = FREE
        # The doorway belongs to the room on its low side (for wall colours seen from inside it).
        side = region[_cells(axis, s - 1, s, d0, d0 + width)]
        region[door] = side.reshape(-1)[0]
        keep_out[_cells(axis, max(0, s - depth), min(n, e + depth), d0 - 2, d0 + width + 2)] = True

    nav = inflate(solid > 0, c, cfg.agent_radius_m)
    if components(nav)[1] != 1:
        return None

    # Furniture: rejected where it would touch a doorway's keep-out zone or split the free space.
    size_lo, size_hi = (max(1, int(round(v / c))) for v in cfg.obstacle_size_m)
    for x0, x1, y0, y1 in rooms:
        count = int(rng.integers(cfg.min_obstacles_per_room, cfg.max_obstacles_per_room + 1))
        for _ in range(count):
            for _attempt in range(20):
                w = int(rng.integers(size_lo, size_hi + 1))
                h = int(rng.integers(size_lo, size_hi + 1))
                if w > x1 - x0 - 2 or h > y1 - y0 - 2:
                    continue
                ox = int(rng.integers(x0, x1 - w + 1))
                oy = int(rng.integers(y0, y1 - h + 1))
                block = (slice(ox, ox + w), slice(oy, oy + h))
                if keep_out[block].any() or solid[block].any():
                    continue
                trial = solid.copy()
                trial[block] = 2 + int(rng.integers(NUM_OBSTACLE_COLOURS))
                trial_nav = inflate(trial > 0, c, cfg.agent_radius_m)
                if components(trial_nav)[1] != 1:
                    continue
                solid, nav = trial, trial_nav
                break
    region[solid > 0] = 0

    colors = _room_colours(rng, cfg.max_rooms)
    floor, ceiling = _floor_ceiling(rng)
    return Scene(
        solid=solid,
        region=region,
        nav=nav,
        colors=colors,
        floor=floor,
        ceiling=ceiling,
        stripe_m=float(rng.uniform(0.25, 0.8)),
        tile_m=float(rng.choice([0.4, 0.5, 0.6])),
        num_rooms=len(rooms),
    )
