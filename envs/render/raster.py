"""A jittable top-down rasteriser: filled discs on a square image.

Used by predator-prey (and football later). Pixel (row, col) has its centre at world
``x = -extent + (col + 0.5) * 2 extent / S``, ``y = extent - (row + 0.5) * 2 extent / S``
(x to the right, y up, like a plot). Later discs are drawn over earlier ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def pixel_centres(size: int, extent: float) -> jax.Array:
    """f32[S, S, 2] world (x, y) of every pixel centre."""
    step = 2.0 * extent / size
    coords = -extent + (jnp.arange(size, dtype=jnp.float32) + 0.5) * step
    x = jnp.broadcast_to(coords[None, :], (size, size))
    y = jnp.broadcast_to(-coords[:, None], (size, size))
    return jnp.stack([x, y], axis=-1)


def draw_discs(
    centres: jax.Array, radii: jax.Array, colours: jax.Array, background: jax.Array,
    extent: float,
) -> jax.Array:
    """Rasterise discs over ``background``.

    Args:
        centres: f32[E, 2] world positions.
        radii: f32[E] radii (world units); a disc shows at least its centre pixel's worth.
        colours: uint8[E, 3].
        background: uint8[S, S, 3].
        extent: half-width of the square the image covers.

    Returns:
        uint8[S, S, 3].
    """
    size = background.shape[0]
    pix = pixel_centres(size, extent)  # [S, S, 2]
    # Half a pixel added to every radius, so that small discs never vanish between centres.
    half_pixel = extent / size
    d2 = jnp.sum((pix[None] - centres[:, None, None, :]) ** 2, axis=-1)  # [E, S, S]
    inside = d2 <= (radii[:, None, None] + half_pixel) ** 2
    # The last disc covering a pixel wins: index of the last True along E (-1 where none).
    index = jnp.arange(centres.shape[0])[:, None, None]
    top = jnp.max(jnp.where(inside, index, -1), axis=0)  # [S, S]
    drawn = colours[jnp.clip(top, 0)]
    return jnp.where((top >= 0)[..., None], drawn, background)


def fill_square(background: jax.Array, half: float, colour: jax.Array, extent: float) -> jax.Array:
    """``background`` (uint8[S, S, 3]) with the square |x|, |y| <= ``half`` set to ``colour``."""
    pix = pixel_centres(background.shape[0], extent)
    inside = jnp.all(jnp.abs(pix) <= half, axis=-1)
    return jnp.where(inside[..., None], colour, background)
