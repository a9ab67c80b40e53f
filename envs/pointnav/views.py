"""The two views of a PointNav state: an egocentric top-down grid and first-person RGB.

Both views share the goal sensor (rho, phi): the goal in polar coordinates in the agent's frame,
rho the Euclidean distance in metres, phi in (-pi, pi] with 0 straight ahead and positive to the
agent's LEFT (counter-clockwise, like the heading).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from g2p_envs.render import raycast


def goal_polar(pos: jax.Array, heading: jax.Array, goal: jax.Array) -> jax.Array:
    """Goal sensor f32[2] = (rho, phi) for pos f32[2], heading f32[], goal f32[2]."""
    rel = goal - pos
    fwd = rel[0] * jnp.cos(heading) + rel[1] * jnp.sin(heading)
    left = -rel[0] * jnp.sin(heading) + rel[1] * jnp.cos(heading)
    rho = jnp.sqrt(fwd**2 + left**2)
    # atan2 returns (-pi, pi]; at rho = 0 it returns 0.
    return jnp.stack([rho, jnp.arctan2(left, fwd)])


def egocentric_points(
    pos: jax.Array, heading: jax.Array, grid_size: int, grid_cell: float
) -> jax.Array:
    """World coordinates f32[G, G, 2] of the egocentric map's cell centres.

    Row 0 is the far edge, row G-1 holds the agent (forward offset 0); the agent sits on the
    vertical centre line (between two columns for even G); column 0 is the agent's left.
    """
    idx = jnp.arange(grid_size, dtype=jnp.float32)
    fwd = (grid_size - 1 - idx) * grid_cell  # [G] metres ahead, by row
    left = (grid_size / 2 - 0.5 - idx) * grid_cell  # [G] metres to the left, by column
    f = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    lv = jnp.stack([-jnp.sin(heading), jnp.cos(heading)])
    return pos + fwd[:, None, None] * f + left[None, :, None] * lv


def grid_map(
    solid_at,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    goal: jax.Array,
    grid_size: int,
    grid_cell: float,
) -> jax.Array:
    """Egocentric map f32[G, G, 2]: channel 0 occupancy (1 = obstacle or outside the map),
    channel 1 goal (1 on cells whose centre is within one grid cell of the goal).

    Nearest-neighbour sampling: each map cell centre is rotated into the world frame and the
    occupancy cell under it is read with ``solid_at(ix, iy) -> bool`` (in-range int32 indices).
    """
    pts = egocentric_points(pos, heading, grid_size, grid_cell)
    ij = jnp.floor(pts / cell).astype(jnp.int32)
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < shape[0]) & (ij[..., 1] >= 0)
    inside &= ij[..., 1] < shape[1]
    ix = jnp.clip(ij[..., 0], 0, shape[0] - 1)
    iy = jnp.clip(ij[..., 1], 0, shape[1] - 1)
    occupied = jnp.where(inside, solid_at(ix, iy), True)
    # A disc of one grid cell radius always contains at least one cell centre.
    near_goal = jnp.sum((pts - goal) ** 2, axis=-1) <= grid_cell**2 * (1 + 1e-4)
    return jnp.stack([occupied, near_goal], axis=-1).astype(jnp.float32)


def grid_to_rgb(grid: np.ndarray) -> np.ndarray:
    """A grid view's map f32[G, G, 2] (from :func:`grid_map`) as a picture uint8[G, G, 3]:
    free white, obstacle grey, goal red. Host-side (numpy), for plots and animations."""
    grid = np.asarray(grid)
    rgb = np.full(grid.shape[:2] + (3,), 255, np.uint8)
    rgb[grid[..., 0] > 0.5] = (70, 70, 70)
    rgb[grid[..., 1] > 0.5] = (220, 30, 30)
    return rgb


def first_person(
    lookup: raycast.Lookup,
    shape: tuple[int, int],
    cell: float,
    pos: jax.Array,
    heading: jax.Array,
    palette: raycast.Palette,
    camera: raycast.Camera,
) -> jax.Array:
    """First-person RGB uint8[S, S, 3] from the shared ray caster."""
    return raycast.render(lookup, shape, cell, pos, heading, palette, camera)
