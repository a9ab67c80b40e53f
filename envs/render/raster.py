"""A jittable top-down rasteriser: filled discs on a square or rectangular image.

Used by predator-prey (square, S x S over [-extent, extent]^2) and football (H x W over
[-ex, ex] x [-ey, ey]). Pixel (row, col) has its centre at world
``x = -ex + (col + 0.5) * 2 ex / W``, ``y = ey - (row + 0.5) * 2 ey / H`` (x to the right, y
up, like a plot). Later discs are drawn over earlier ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def pixel_centres(size: int | tuple[int, int], extent: float | tuple[float, float]
                  ) -> jax.Array:
    """f32[H, W, 2] world (x, y) of every pixel centre: ``size`` is S (square) or (H, W),
    ``extent`` the half-width of the covered area, or (x half-width, y half-height)."""
    height, width = (size, size) if isinstance(size, int) else size
    ex, ey = (extent, extent) if isinstance(extent, int | float) else extent
    xs = -ex + (jnp.arange(width, dtype=jnp.float32) + 0.5) * (2.0 * ex / width)
    ys = ey - (jnp.arange(height, dtype=jnp.float32) + 0.5) * (2.0 * ey / height)
    x = jnp.broadcast_to(xs[None, :], (height, width))
    y = jnp.broadcast_to(ys[:, None], (height, width))
    return jnp.stack([x, y], axis=-1)


def draw_discs(
    centres: jax.Array, radii: jax.Array, colours: jax.Array, background: jax.Array,
    extent: float | tuple[float, float],
) -> jax.Array:
    """Rasterise discs over ``background``.

    Args:
        centres: f32[E, 2] world positions.
        radii: f32[E] radii (world units); a disc shows at least its centre pixel's worth.
        colours: uint8[E, C].
        background: uint8[H, W, C] (square images: H = W = S).
        extent: half-width of the square the image covers, or (x, y) half-extents of a
            rectangle.

    Returns:
        uint8[H, W, C].
    """
    height, width = background.shape[:2]
    pix = pixel_centres((height, width), extent)  # [H, W, 2]
    ex, ey = (extent, extent) if isinstance(extent, int | float) else extent
    # Half a pixel added to every radius, so that small discs never vanish between centres.
    half_pixel = max(ex / width, ey / height)
    d2 = jnp.sum((pix[None] - centres[:, None, None, :]) ** 2, axis=-1)  # [E, H, W]
    inside = d2 <= (radii[:, None, None] + half_pixel) ** 2
    # The last disc covering a pixel wins: index of the last True along E (-1 where none).
    index = jnp.arange(centres.shape[0])[:, None, None]
    top = jnp.max(jnp.where(inside, index, -1), axis=0)  # [H, W]
    drawn = colours[jnp.clip(top, 0)]
    return jnp.where((top >= 0)[..., None], drawn, background)


def fill_square(background: jax.Array, half: float, colour: jax.Array, extent: float) -> jax.Array:
    """``background`` (uint8[S, S, 3]) with the square |x|, |y| <= ``half`` set to ``colour``."""
    pix = pixel_centres(background.shape[:2], extent)
    inside = jnp.all(jnp.abs(pix) <= half, axis=-1)
    return jnp.where(inside[..., None], colour, background)
