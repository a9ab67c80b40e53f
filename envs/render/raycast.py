"""Jittable first-person ray caster over a 2-D grid of solid cells (task-agnostic).

World: the grid convention of the tasks, ``grid[i, j]`` covers ``x in [i*cell, (i+1)*cell)`` and
``y in [j*cell, (j+1)*cell)``. A camera at ``pos`` (x, y) with ``heading`` (radians, 0 = +x,
counter-clockwise positive) looks along ``(cos h, sin h)``; image column 0 is the left edge,
row 0 the top.

Cells are looked up through a callable ``lookup(ix, iy) -> (material, region)`` on in-range int32
index arrays of any shape: ``material`` > 0 marks a solid cell (its value picks a colour),
``region`` labels free cells (e.g. rooms). A wall's colour is ``palette.solid[material, region]``
with the region of the free cell the ray was in just before the hit, so one wall can look
different from the two rooms it separates. Passing a callable instead of arrays lets a caller
index a batch of scenes (``params.solid[scene, ix, iy]``) without slicing a whole map per env.

Per column the first hit is found by an exact grid traversal written in vectorised form: the ray
crosses the vertical grid lines at ``t_k = (x_k - px) / dx`` and the horizontal ones at
``t_k = (y_k - py) / dy``; the cell entered at each crossing is known in closed form, so all
crossings are looked up at once and the first solid one of each family is an ``argmax``. This is
the same set of cells a DDA loop visits, without a sequential loop. The ray direction has unit
component along the view axis, so the hit parameter ``t`` is already the perpendicular depth
(no fisheye). Rows then follow by comparison with the projected wall top and bottom.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

Lookup = Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
# Material reported for rays that leave the grid.
OUTSIDE_MATERIAL = 1


@dataclasses.dataclass(frozen=True)
class Camera:
    """Static camera and world settings (shape-deciding, so plain Python values).

    Attributes:
        width, height: image size in pixels (square pixels).
        hfov_deg: horizontal field of view; the focal length in pixels is
            ``(width / 2) / tan(hfov / 2)``, vertical and horizontal.
        camera_height_m: height of the optical centre above the floor.
        wall_height_m: height of every solid cell.
        fog_m: distance scale of the shading ``1 / (1 + depth / fog_m)``.
        max_crossings: grid lines examined per axis and ray; ``None`` = the grid size along that
            axis, which is exact for any camera inside the grid.
    """

    width: int = 64
    height: int = 64
    hfov_deg: float = 90.0
    camera_height_m: float = 1.25
    wall_height_m: float = 2.5
    fog_m: float = 12.0
    max_crossings: int | None = None

    @property
    def focal(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)


class Palette(struct.PyTreeNode):
    """Colours and texture scales (pytree leaves, so they can vary per scene).

    Attributes:
        solid: uint8[M, R, 3]; colour of a solid cell of material m seen from region r.
        floor: uint8[2, 3]; the two colours of the floor checker.
        ceiling: uint8[3].
        stripe_m: f32[]; period (m) of the vertical stripes along walls.
        tile_m: f32[]; floor checker tile size (m).
    """

    solid: jax.Array
    floor: jax.Array
    ceiling: jax.Array
    stripe_m: jax.Array
    tile_m: jax.Array


class ColumnHits(NamedTuple):
    """First hit of each column's ray. All arrays have shape [W].

    Attributes:
        depth: f32; perpendicular distance (m) to the hit, +inf if nothing was hit.
        material: int32; material of the hit cell (OUTSIDE_MATERIAL when leaving the grid).
        region: int32; region of the free cell the ray was in just before the hit.
        face: int32; 0 = hit a face of constant x, 1 = a face of constant y.
        along: f32; world coordinate along the hit face (y for x-faces, x for y-faces), metres.
        hit: bool; a solid cell was found within max_crossings.
    """

    depth: jax.Array
    material: jax.Array
    region: jax.Array
    face: jax.Array
    along: jax.Array
    hit: jax.Array


def grid_lookup(material: jax.Array, region: jax.Array) -> Lookup:
    """Lookup over explicit arrays: material int[NX, NY] (> 0 solid), region int[NX, NY]."""

    def lookup(ix: jax.Array, iy: jax.Array) -> tuple[jax.Array, jax.Array]:
        return material[ix, iy].astype(jnp.int32), region[ix, iy].astype(jnp.int32)

    return lookup


def ray_directions(heading: jax.Array, camera: Camera) -> jax.Array:
    """Per-column ray directions f32[W, 2], with unit component along the view axis."""
    forward = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    right = jnp.stack([jnp.sin(heading), -jnp.cos(heading)])
    cols = jnp.arange(camera.width, dtype=jnp.float32) + 0.5
    x_cam = (cols - camera.width / 2) / camera.focal
    return forward[None, :] + x_cam[:, None] * right[None, :]


def _crossings(
    lookup: Lookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    dirs: jax.Array,
    axis: int,
    count: int,
):
    """Every cell entered across the first ``count`` grid lines of constant coordinate ``axis``.

    Returns ``(t, material, entered_a, cb, b_coord, inside, moving)``: the ray parameter
    f32[W, K] of each crossing, the entered cell's material int32[W, K] (OUTSIDE_MATERIAL off
    the grid), its index along ``axis`` int32[W, K] and across it (clipped) int32[W, K], the
    coordinate along the face f32[W, K], whether the cell is inside the grid bool[W, K], and
    whether the ray moves along ``axis`` at all bool[W].
    """
    other = 1 - axis
    p_a, p_b = pos[axis], pos[other]
    d_a, d_b = dirs[:, axis], dirs[:, other]
    n_a, n_b = shape[axis], shape[other]
    positive = d_a > 0
    moving = d_a != 0
    safe_d = jnp.where(moving, d_a, 1.0)
    start = jnp.floor(p_a / cell).astype(jnp.int32)
    k = jnp.arange(count, dtype=jnp.int32)[None, :]
    line = jnp.where(positive[:, None], start + 1 + k, start - k)  # [W, K] grid-line index
    t = (line.astype(jnp.float32) * cell - p_a) / safe_d[:, None]
    entered_a = jnp.where(positive[:, None], line, line - 1)
    b_coord = p_b + t * d_b[:, None]
    entered_b = jnp.floor(b_coord / cell).astype(jnp.int32)
    inside = (entered_a >= 0) & (entered_a < n_a) & (entered_b >= 0) & (entered_b < n_b)
    ca = jnp.clip(entered_a, 0, n_a - 1)
    cb = jnp.clip(entered_b, 0, n_b - 1)
    ix, iy = (ca, cb) if axis == 0 else (cb, ca)
    material, _ = lookup(ix, iy)
    material = jnp.where(inside, material, OUTSIDE_MATERIAL)
    return t, material, entered_a, cb, b_coord, inside, moving


def _first_crossing_hit(
    lookup: Lookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    dirs: jax.Array,
    axis: int,
    count: int,
):
    """First solid cell entered across grid lines of constant coordinate ``axis``.

    Returns (t f32[W] (+inf if none), material int32[W], prev cell (ia, ib) int32[W] each,
    the coordinate along the face f32[W]).
    """
    t, material, entered_a, cb, b_coord, _, moving = _crossings(
        lookup, shape, cell, pos, dirs, axis, count)
    n_a = shape[axis]
    positive = dirs[:, axis] > 0
    solid = (material > 0) & moving[:, None]
    first = jnp.argmax(solid, axis=1)
    found = jnp.any(solid, axis=1)
    take = lambda x: jnp.take_along_axis(x, first[:, None], axis=1)[:, 0]  # noqa: E731
    t_hit = jnp.where(found, take(t), jnp.inf)
    step = jnp.where(positive, 1, -1)
    prev_a = jnp.clip(take(entered_a) - step, 0, n_a - 1)
    prev_b = take(cb)
    return t_hit, take(material), prev_a, prev_b, take(b_coord)


def cast_columns(
    lookup: Lookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    camera: Camera,
) -> ColumnHits:
    """First hit of every column's ray.

    Args:
        lookup: cell lookup (see module docstring).
        shape: (NX, NY) grid size (static).
        cell: cell size in metres (static).
        pos: f32[2] camera position (m); heading: f32[] radians.
        camera: static :class:`Camera`.

    Returns:
        :class:`ColumnHits` with arrays of shape [camera.width].
    """
    dirs = ray_directions(heading, camera)
    counts = [camera.max_crossings or shape[a] for a in (0, 1)]
    tx, mx, ax_, bx, ux = _first_crossing_hit(lookup, shape, cell, pos, dirs, 0, counts[0])
    ty, my, ay, by, uy = _first_crossing_hit(lookup, shape, cell, pos, dirs, 1, counts[1])
    use_x = tx <= ty
    # Region of the free cell in front of the hit face: for x-crossings prev = (a, b) = (ix, iy);
    # for y-crossings prev = (a, b) = (iy, ix).
    prev_ix = jnp.where(use_x, ax_, by)
    prev_iy = jnp.where(use_x, bx, ay)
    _, region = lookup(prev_ix, prev_iy)
    depth = jnp.minimum(tx, ty)
    return ColumnHits(
        depth=depth,
        material=jnp.where(use_x, mx, my),
        region=region,
        face=jnp.where(use_x, 0, 1).astype(jnp.int32),
        along=jnp.where(use_x, ux, uy),
        hit=jnp.isfinite(depth),
    )


def _floor_and_ceiling(v: jax.Array, dirs: jax.Array, pos: jax.Array, palette: Palette,
                       camera: Camera) -> tuple[jax.Array, jax.Array]:
    """The floor's checker f32[H, W, 3] and the ceiling's colour f32[H, 1, 3], fogged by
    distance, for rows at heights ``v`` f32[H] (above the horizon per focal length) and
    column rays ``dirs`` f32[W, 2]. Each pixel's ray meets the floor z = 0 at depth
    ``camera_height / -v`` (exact for v < 0) and the ceiling at ``(wall - camera) / v``."""
    cam_h, wall_h = camera.camera_height_m, camera.wall_height_m
    fog = lambda z: 1.0 / (1.0 + z / camera.fog_m)  # noqa: E731
    floor_depth = cam_h / jnp.maximum(-v, 1e-6)  # [H]
    points = pos[None, None, :] + floor_depth[:, None, None] * dirs[None, :, :]  # [H, W, 2]
    tiles = jnp.floor(points / palette.tile_m).astype(jnp.int32)
    checker = (tiles[..., 0] + tiles[..., 1]) % 2
    floor_rgb = palette.floor.astype(jnp.float32)[checker] * fog(floor_depth)[:, None, None]
    ceil_depth = (wall_h - cam_h) / jnp.maximum(v, 1e-6)
    ceil_rgb = palette.ceiling.astype(jnp.float32)[None, None, :] * fog(ceil_depth)[:, None, None]
    return floor_rgb, ceil_rgb


def shade(
    hits: ColumnHits, palette: Palette, camera: Camera, pos: jax.Array, heading: jax.Array
) -> jax.Array:
    """Image uint8[H, W, 3] from per-column hits: walls, a checkered floor and a ceiling.

    A row r (pixel centre at ``v = (H/2 - r - 0.5) / focal`` above the horizon) shows the wall of
    its column where ``0 <= camera_height + v * depth <= wall_height``, so a wall at depth d spans
    ``focal * wall_height / d`` rows; below it the floor (cast per pixel for the checker) and
    above it the ceiling.
    """
    height = camera.height
    focal = camera.focal
    cam_h, wall_h = camera.camera_height_m, camera.wall_height_m
    fog = lambda z: 1.0 / (1.0 + z / camera.fog_m)  # noqa: E731
    v = (height / 2 - jnp.arange(height, dtype=jnp.float32) - 0.5) / focal  # [H]
    depth = jnp.where(hits.hit, hits.depth, 1e6)

    # Wall colour per column: base colour, darker y-faces, stripes along the wall, distance fog.
    base = palette.solid[hits.material, hits.region].astype(jnp.float32)  # [W, 3]
    face = jnp.where(hits.face == 0, 1.0, 0.75)
    stripe = 1.0 - 0.14 * (jnp.floor(hits.along / palette.stripe_m) % 2)
    wall_rgb = base * (face * stripe * fog(depth))[:, None]

    floor_rgb, ceil_rgb = _floor_and_ceiling(v, ray_directions(heading, camera), pos, palette,
                                             camera)

    world_h = cam_h + v[:, None] * depth[None, :]  # [H, W] height seen at the wall's depth
    is_floor = world_h < 0.0
    is_ceiling = world_h > wall_h
    img = jnp.where(
        is_floor[..., None],
        floor_rgb,
        jnp.where(is_ceiling[..., None], jnp.broadcast_to(ceil_rgb, floor_rgb.shape), wall_rgb),
    )
    return jnp.clip(jnp.round(img), 0, 255).astype(jnp.uint8)


def render(
    lookup: Lookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    palette: Palette,
    camera: Camera,
) -> jax.Array:
    """First-person RGB image uint8[camera.height, camera.width, 3] of a grid world.

    Args:
        lookup: cell lookup (see module docstring); shape: (NX, NY); cell: metres (static).
        pos: f32[2] camera position (m); heading: f32[] radians (0 = +x, counter-clockwise).
        palette: :class:`Palette`; camera: static :class:`Camera`.
    """
    hits = cast_columns(lookup, shape, cell, pos, heading, camera)
    return shade(hits, palette, camera, pos, heading)


def render_blocks(
    layers: tuple[Lookup, ...],
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    palette: Palette,
    heights: jax.Array,
    camera: Camera,
    max_blocks: int | None = None,
) -> jax.Array:
    """First-person RGB image uint8[H, W, 3] of coloured blocks of their own heights.

    Unlike :func:`render`, where every solid cell is a wall from the floor to
    ``wall_height_m``, a cell of material m here is a block from ``heights[m, 0]`` to
    ``heights[m, 1]`` metres, so the camera sees over low blocks (a dresser) and under raised
    ones (a lifted TV). ``layers`` are lookups over the same grid whose blocks can share a cell
    (one block per layer and cell): a TV held above a dresser.

    A pixel shows the nearest crossing into a block whose height range contains the height of
    the pixel's ray at that crossing's depth. Crossings into a block's further cells fill in
    its top as seen from above, at cell resolution. Colours: ``palette.solid[m, 0]`` with the
    faces of constant y darker and distance fog, floor and ceiling as in :func:`shade`.

    Args:
        layers: lookups ``(ix, iy) -> (material, region)`` (region unused; 0 = no block).
        shape, cell: the grid's (NX, NY) and cell size in metres (static).
        pos: f32[2] camera position (m); heading: f32[] radians (0 = +x, counter-clockwise).
        palette: colours, ``solid`` uint8[M, R, 3]; heights: f32[M, 2] (bottom, top) in metres.
        camera: static :class:`Camera`.
        max_blocks: per column, only the nearest this many block crossings are drawn (None:
            all); pixels whose ray meets none of them show floor or ceiling.
    """
    dirs = ray_directions(heading, camera)
    ts, mats, faces, alongs = [], [], [], []
    for lookup in layers:
        for axis in (0, 1):
            count = camera.max_crossings or shape[axis]
            t, material, _, _, b_coord, inside, moving = _crossings(
                lookup, shape, cell, pos, dirs, axis, count)
            solid = (material > 0) & inside & moving[:, None]
            ts.append(jnp.where(solid, t, jnp.inf))
            mats.append(jnp.where(solid, material, 0))
            faces.append(jnp.full(t.shape, axis, jnp.int32))
            alongs.append(b_coord)
    t = jnp.concatenate(ts, axis=1)  # [W, N]
    material = jnp.concatenate(mats, axis=1)
    face = jnp.concatenate(faces, axis=1)
    along = jnp.concatenate(alongs, axis=1)
    height, focal = camera.height, camera.focal
    cam_h = camera.camera_height_m
    # Only the nearest ``max_blocks`` crossings can show: nothing behind a block that spans
    # the whole view (from the floor to above the ceiling) is visible, and in a room few
    # blocks stand in front of the walls. Pixels past them fall back to floor or ceiling.
    if max_blocks is not None and max_blocks < t.shape[1]:
        _, keep = jax.lax.top_k(-t, max_blocks)  # [W, K], nearest first
        t, material, face, along = (jnp.take_along_axis(x, keep, axis=1)
                                    for x in (t, material, face, along))

    v = (height / 2 - jnp.arange(height, dtype=jnp.float32) - 0.5) / focal  # [H]
    z = cam_h + v[:, None, None] * jnp.where(jnp.isfinite(t), t, 0.0)[None]  # [H, W, K]
    lo, hi = heights[material, 0], heights[material, 1]  # [W, K]
    covered = jnp.isfinite(t)[None] & (z >= lo[None]) & (z <= hi[None])
    depth_all = jnp.where(covered, t[None], jnp.inf)
    nearest = jnp.argmin(depth_all, axis=-1)  # [H, W]
    depth = jnp.min(depth_all, axis=-1)
    hit = jnp.isfinite(depth)
    cols = jnp.arange(t.shape[0])[None, :]
    pick = lambda x: x[cols, nearest]  # noqa: E731  [W, K] -> [H, W]
    fog = lambda d: 1.0 / (1.0 + d / camera.fog_m)  # noqa: E731
    base = palette.solid[pick(material), 0].astype(jnp.float32)  # [H, W, 3]
    shade_ = jnp.where(pick(face) == 0, 1.0, 0.75)
    stripe = 1.0 - 0.14 * (jnp.floor(pick(along) / palette.stripe_m) % 2)
    block_rgb = base * (shade_ * stripe * fog(jnp.where(hit, depth, 0.0)))[..., None]

    floor_rgb, ceil_rgb = _floor_and_ceiling(v, dirs, pos, palette, camera)
    empty = jnp.where((v < 0)[:, None, None], floor_rgb, jnp.broadcast_to(ceil_rgb,
                                                                           floor_rgb.shape))
    img = jnp.where(hit[..., None], block_rgb, empty)
    return jnp.clip(jnp.round(img), 0, 255).astype(jnp.uint8)
