"""Facts of the generic first-person ray caster on hand-made grids."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.render import raycast

CELL = 0.1
RED, BLUE, GREEN, GREY = (200, 0, 0), (0, 0, 200), (0, 200, 0), (90, 90, 90)


def box_world(n=40, wall_x=None):
    """n x n grid with an outer wall (material 1) and optionally a full wall at column wall_x."""
    material = np.zeros((n, n), np.int32)
    material[0, :] = material[-1, :] = material[:, 0] = material[:, -1] = 1
    region = np.ones((n, n), np.int32)
    if wall_x is not None:
        material[wall_x, :] = 1
        region[wall_x + 1 :, :] = 2
    region[material > 0] = 0
    return jnp.asarray(material), jnp.asarray(region)


def palette(wall_colours=(RED, RED, RED)):
    solid = np.zeros((2, 3, 3), np.uint8)
    solid[1] = np.array(wall_colours, np.uint8)
    return raycast.Palette(
        solid=jnp.asarray(solid),
        floor=jnp.asarray(np.array([BLUE, BLUE], np.uint8)),
        ceiling=jnp.asarray(np.array(GREEN, np.uint8)),
        stripe_m=jnp.asarray(1e3, jnp.float32),  # one stripe: uniform walls
        tile_m=jnp.asarray(0.5, jnp.float32),
    )


@pytest.mark.parametrize("size", [64, 256])
@pytest.mark.parametrize("distance_cells", [5, 12, 18])
def test_wall_extent_matches_projection(size, distance_cells):
    """A wall straight ahead at depth d spans focal * wall_height / d rows (+- 1 pixel)."""
    material, region = box_world(n=40, wall_x=None)
    camera = raycast.Camera(width=size, height=size, hfov_deg=90.0)
    x0 = 1.05  # camera x; the wall's near face is at x = wall_x * CELL
    wall_x = int(round(x0 / CELL)) + distance_cells
    material = material.at[wall_x, :].set(1)
    pos = jnp.array([x0, 2.0])
    depth = wall_x * CELL - x0
    cast = jax.jit(
        lambda m, p: raycast.cast_columns(
            raycast.grid_lookup(m, region), (40, 40), CELL, p, jnp.array(0.0), camera
        )
    )
    hits = cast(material, pos)
    # Perpendicular depth (no fisheye): the same for every column of a fronto-parallel wall.
    np.testing.assert_allclose(hits.depth, depth, atol=1e-5)
    assert np.all(np.asarray(hits.face) == 0)
    draw = jax.jit(
        lambda m, p: raycast.render(
            raycast.grid_lookup(m, region), (40, 40), CELL, p, jnp.array(0.0), palette(), camera
        )
    )
    img = np.asarray(draw(material, pos))
    focal = (size / 2) / math.tan(math.radians(45.0))
    expected = min(size, focal * camera.wall_height_m / depth)
    for col in (size // 2 - 1, size // 2):
        is_wall = (img[:, col, 0] > 0) & (img[:, col, 1] == 0) & (img[:, col, 2] == 0)
        assert abs(is_wall.sum() - expected) <= 1.0
        # The wall is one contiguous run, centred on the horizon (camera at half wall height).
        rows = np.flatnonzero(is_wall)
        assert rows.max() - rows.min() + 1 == len(rows)
        assert abs((rows.min() + rows.max() + 1) / 2 - size / 2) <= 1.0


def test_oblique_hits_are_exact():
    """Hit depths of every column agree with a brute-force march along each ray."""
    rng = np.random.default_rng(0)
    material = np.asarray(box_world(n=30)[0]).copy()
    material[rng.random((30, 30)) < 0.08] = 1
    material[14:17, 14:17] = 0
    region = np.ones_like(material)
    camera = raycast.Camera(width=32, height=32)
    lookup = raycast.grid_lookup(jnp.asarray(material), jnp.asarray(region))
    cast = jax.jit(lambda p, h: raycast.cast_columns(lookup, (30, 30), CELL, p, h, camera))
    pos = np.array([1.53, 1.57])
    for heading in np.linspace(-3.1, 3.1, 7):
        hits = cast(jnp.asarray(pos, jnp.float32), jnp.asarray(heading, jnp.float32))
        dirs = np.asarray(raycast.ray_directions(jnp.asarray(heading), camera))
        t = np.arange(1, 60000) * 1e-4  # march in steps of 0.1 mm of depth
        for col in range(0, 32, 5):
            p = pos + t[:, None] * dirs[col]
            ij = np.floor(p / CELL).astype(int)
            inside = np.all((ij >= 0) & (ij < 30), axis=1)
            ij = np.clip(ij, 0, 29)
            first = np.argmax(~inside | (material[ij[:, 0], ij[:, 1]] > 0))
            assert abs(float(hits.depth[col]) - t[first]) < 2e-4


def test_colours_differ_between_rooms():
    """The two faces of one wall take the colours of the rooms they face."""
    material, region = box_world(n=40, wall_x=20)
    camera = raycast.Camera(width=16, height=16)
    pal = palette(wall_colours=(GREY, RED, BLUE))
    draw = jax.jit(
        lambda p, h: raycast.render(
            raycast.grid_lookup(material, region), (40, 40), CELL, p, h, pal, camera
        )
    )
    # Room 1 (x < 2.0) looks at the wall along +x; room 2 (x > 2.1) looks back along -x.
    img1 = np.asarray(draw(jnp.array([1.2, 2.0]), jnp.array(0.0)))
    img2 = np.asarray(draw(jnp.array([2.9, 2.0]), jnp.array(math.pi)))
    centre1, centre2 = img1[8, 8], img2[8, 8]
    assert centre1[0] > 0 and centre1[2] == 0  # red
    assert centre2[2] > 0 and centre2[0] == 0  # blue


def test_jit_matches_eager_and_traces_once():
    material, region = box_world(n=40, wall_x=20)
    camera = raycast.Camera(width=32, height=32)
    pal = palette(wall_colours=(GREY, RED, BLUE))

    @chex.assert_max_traces(n=1)
    def draw(material, region, pos, heading):
        lookup = raycast.grid_lookup(material, region)
        return raycast.render(lookup, (40, 40), CELL, pos, heading, pal, camera)

    fast = jax.jit(draw)
    poses = (([1.23, 2.71], 0.3), ([3.1, 1.4], 2.5), ([0.7, 0.9], -1.2))
    for k, (pos, heading) in enumerate(poses):
        pos, heading = jnp.array(pos), jnp.array(heading)
        jitted = np.asarray(fast(material, region, pos, heading))
        assert jitted.shape == (32, 32, 3) and jitted.dtype == np.uint8
        if k == 0:  # eager execution is slow; one pose suffices
            with jax.disable_jit():
                lookup = raycast.grid_lookup(material, region)
                eager = np.asarray(
                    raycast.render(lookup, (40, 40), CELL, pos, heading, pal, camera)
                )
            # Equal up to a rounding flip of one colour level.
            assert np.abs(eager.astype(int) - jitted.astype(int)).max() <= 1


def _blocks_world(n=40):
    """Outer walls (material 1, full height); a low block (2) 1 m ahead of the camera at
    (2.05, 2.05) looking +x, and a raised block (3) in a second layer over the same cells."""
    low = np.zeros((n, n), np.int32)
    low[0, :] = low[-1, :] = low[:, 0] = low[:, -1] = 1
    low[30:32, 18:23] = 2
    raised = np.zeros((n, n), np.int32)
    raised[30:32, 18:23] = 3
    return jnp.asarray(low), jnp.asarray(raised)


def _block_palette():
    solid = np.zeros((4, 1, 3), np.uint8)
    solid[1, 0], solid[2, 0], solid[3, 0] = RED, GREY, (200, 200, 0)
    return raycast.Palette(solid=jnp.asarray(solid), floor=jnp.asarray(np.array([BLUE, BLUE],
                           np.uint8)), ceiling=jnp.asarray(np.array(GREEN, np.uint8)),
                           stripe_m=jnp.asarray(1e3, jnp.float32),
                           tile_m=jnp.asarray(0.5, jnp.float32))


def _hue(img, colour):
    c = np.asarray(colour, float)
    flat = img.astype(float)
    cos = flat @ c / (np.linalg.norm(flat, axis=-1) * np.linalg.norm(c) + 1e-9)
    return cos > 0.999


@pytest.mark.parametrize("max_blocks", [None, 40])
def test_blocks_of_their_own_heights(max_blocks):
    low, raised = _blocks_world()
    heights = jnp.array([[0, 0], [0.0, 2.5], [0.0, 0.6], [1.0, 1.4]], jnp.float32)
    camera = raycast.Camera(width=32, height=32, camera_height_m=1.25, wall_height_m=2.5)
    pos, heading = jnp.array([2.05, 2.05]), jnp.asarray(0.0)
    one = raycast.render_blocks((raycast.grid_lookup(low, low),), (40, 40), CELL, pos, heading,
                                _block_palette(), heights, camera, max_blocks=max_blocks)
    img = np.asarray(one)
    col = img[:, 16]  # the middle column looks straight at the blocks' cells x 3.0..3.2 m
    focal = camera.focal
    rows = np.arange(32)
    v = (16 - rows - 0.5) / focal
    z_front = 1.25 + v * (3.0 - 2.05)  # height seen at the block's front face
    block_rows = (z_front >= 0) & (z_front <= 0.6)
    # Rows seeing the front face below 0.6 m show the block; the rows just above it see over
    # it: its top (its far cell's crossing) or the wall behind; the ceiling above the wall.
    assert _hue(col[block_rows], GREY).all()
    above = rows[(z_front > 0.7) & (1.25 + v * (3.9 - 2.05) <= 2.5)]
    assert _hue(col[above], RED).all() and not _hue(col[above], GREY).any()
    # A second layer: a raised block over the same cells (1.0-1.4 m) shows above the low one,
    # with the wall visible between them and the floor never.
    two = raycast.render_blocks(
        (raycast.grid_lookup(low, low), raycast.grid_lookup(raised, raised)), (40, 40), CELL,
        pos, heading, _block_palette(), heights, camera, max_blocks=max_blocks)
    col2 = np.asarray(two)[:, 16]
    assert _hue(col2[(z_front >= 1.0) & (z_front <= 1.4)], (200, 200, 0)).all()
    assert _hue(col2[block_rows], GREY).all()
    gap = rows[(z_front > 0.75) & (z_front < 0.95)]
    assert len(gap) and not _hue(col2[gap], (200, 200, 0)).any()
