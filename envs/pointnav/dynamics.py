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
    be tunnelled through). A blocked sub-step tries its x-only and y-only components and keeps the
    longer allowed one (habitat-style sliding); if neither is allowed the agent stays.

    Args:
        pos: f32[2]; heading: f32[]; distance: f32[]; num_substeps: static int.

    Returns:
        f32[2].
    """
    delta = (distance / num_substeps) * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    # Candidate displacements: the full sub-step, then its x-only and y-only parts.
    options = jnp.stack([delta, delta * jnp.array([1.0, 0.0]), delta * jnp.array([0.0, 1.0])])
    x_first = jnp.abs(delta[0]) >= jnp.abs(delta[1])

    def sub_step(_, p):
        targets = p + options  # [3, 2]
        ok = can_move(nav_at, shape, cell, jnp.broadcast_to(p, targets.shape), targets)
        slide = jnp.where(ok[1] & (x_first | ~ok[2]), targets[1], jnp.where(ok[2], targets[2], p))
        return jnp.where(ok[0], targets[0], slide)

    return jax.lax.fori_loop(0, num_substeps, sub_step, pos, unroll=True)
