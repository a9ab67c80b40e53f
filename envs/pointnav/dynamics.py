"""Agent motion on the navigable grid: collision checks, sub-stepped forward moves with sliding.

World frame: x, y in metres (grid convention of :mod:`g2p_envs.pointnav.scenes`); heading in
radians, 0 = +x, counter-clockwise positive, kept in [-pi, pi); TURN_LEFT increases it. The agent
is a disc of radius r whose centre must stay in a navigable cell (obstacles inflated by r).

Cells are read through ``nav_at(ix, iy) -> bool`` on in-range int32 indices, so a caller can read
one scene of a batch (``params.nav[scene, ix, iy]``) without slicing its map.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

NavLookup = Callable[[jax.Array, jax.Array], jax.Array]


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Angle(s) wrapped to [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def cell_of(pos: jax.Array, cell: float) -> jax.Array:
    """int32[..., 2] cell index of positions f32[..., 2]."""
    return jnp.floor(pos / cell).astype(jnp.int32)


def is_free(nav_at: NavLookup, shape: tuple[int, int], cell: float, pos: jax.Array) -> jax.Array:
    """bool[...]: positions ``pos`` (f32[..., 2]) lie inside the map in a navigable cell."""
    ij = cell_of(pos, cell)
    limit = jnp.array(shape, jnp.int32)
    inside = jnp.all((ij >= 0) & (ij < limit), axis=-1)
    safe = jnp.clip(ij, 0, limit - 1)
    return inside & nav_at(safe[..., 0], safe[..., 1])


def can_move(
    nav_at: NavLookup, shape: tuple[int, int], cell: float, src: jax.Array, dst: jax.Array
) -> jax.Array:
    """bool[...]: short moves src -> dst (f32[..., 2], at most one cell apart) are allowed.

    The destination must be free; a move into a diagonal cell also needs both orthogonal cells
    free, as in the geodesic graph, so the centre never slips between two blocked cells' corners.
    """
    a = cell_of(src, cell)
    b = cell_of(dst, cell)
    diagonal = jnp.all(a != b, axis=-1)
    # The destination and the two corner cells, looked up in one gather.
    corner1 = jnp.stack([dst[..., 0], src[..., 1]], axis=-1)
    corner2 = jnp.stack([src[..., 0], dst[..., 1]], axis=-1)
    free = is_free(nav_at, shape, cell, jnp.stack([dst, corner1, corner2], axis=-2))
    return free[..., 0] & (~diagonal | (free[..., 1] & free[..., 2]))


# How far short of a blocked cell's edge a move along one axis stops (m): inside its own cell,
# with room for float32 rounding at map coordinates of up to tens of metres.
WALL_GAP_M = 1e-4


def _advance_axis(nav_at: NavLookup, shape: tuple[int, int], cell: float, pos: jax.Array,
                  delta: jax.Array, axis: jax.Array) -> jax.Array:
    """``pos`` moved by ``delta``'s component along ``axis`` (0: x, 1: y; traced), or, when the
    cell it would enter is blocked, up to :data:`WALL_GAP_M` short of that cell's edge."""
    unit = jax.nn.one_hot(axis, 2, dtype=pos.dtype)
    d = (delta * unit).sum()
    target = pos + d * unit
    here = (pos * unit).sum()
    edge = (jnp.floor(here / cell) + (d > 0)) * cell
    stop = jnp.where(d > 0, jnp.maximum(here, edge - WALL_GAP_M),
                     jnp.minimum(here, edge + WALL_GAP_M))
    clamped = pos + (stop - here) * unit
    return jnp.where(is_free(nav_at, shape, cell, target), target, clamped)


def move_forward(
    nav_at: NavLookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    distance: jax.Array,
    num_substeps: int,
) -> jax.Array:
    """Position after a forward move of ``distance`` metres, sliding along walls.

    The move is split into ``num_substeps`` equal sub-steps (shorter than a cell, so nothing can
    be tunnelled through). A sub-step that would end in a blocked cell (or cut a corner) moves
    along each axis as far as the cells allow instead, the larger component first: the agent
    stops at the wall (:data:`WALL_GAP_M` short of it) and slides along it with the
    component parallel to the wall, as habitat's navmesh does.

    Args:
        pos: f32[2]; heading: f32[]; distance: f32[]; num_substeps: static int.

    Returns:
        f32[2].
    """
    delta = (distance / num_substeps) * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    first = jnp.where(jnp.abs(delta[0]) >= jnp.abs(delta[1]), 0, 1)

    def sub_step(_, p):
        target = p + delta
        slid = _advance_axis(nav_at, shape, cell, p, delta, first)
        slid = _advance_axis(nav_at, shape, cell, slid, delta, 1 - first)
        return jnp.where(can_move(nav_at, shape, cell, p, target), target, slid)

    return jax.lax.fori_loop(0, num_substeps, sub_step, pos, unroll=True)
