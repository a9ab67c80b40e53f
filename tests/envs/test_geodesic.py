"""Geodesic distance against an independent oracle: the exact shortest path of a point through
the navigable cells (tests/exact_geodesic.py, a visibility graph of the region's corners)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from exact_geodesic import exact_geodesic

from g2p_envs.pointnav import PRESETS, scenes
from g2p_envs.pointnav.geodesic import (
    UNREACHABLE,
    blocked_sums,
    compute_fields,
    geodesic_at,
    geodesic_at_np,
)

CELL = 0.1


def inside_points(rng, nav, count):
    """Random points strictly inside random navigable cells, f64[count, 2] metres."""
    cells = np.argwhere(nav)
    pick = cells[rng.integers(len(cells), size=count)]
    return (pick + rng.uniform(0.01, 0.99, pick.shape)) * CELL


def against_exact(nav, goal_cell, field, pos, cell):
    """Ratios of the continuous distance to the exact shortest path at ``pos``, checking on
    the way that it is never shorter (no corner is cut, no wall crossed) and is unreachable
    exactly where the oracle is."""
    goal = (goal_cell + 0.5) * cell
    d = geodesic_at_np(field, blocked_sums(nav), pos, goal, cell)
    exact = exact_geodesic(nav, cell, pos, goal)
    reach = np.isfinite(exact)
    assert np.array_equal(d < UNREACHABLE, reach)
    assert np.all(d[reach] >= exact[reach] - 1e-5)
    return d[reach] / exact[reach]


def assert_close_to_exact(ratios, median, p99, worst):
    r = np.concatenate(ratios)
    assert np.median(r) <= 1 + median and np.percentile(r, 99) <= 1 + p99
    assert r.max() <= 1 + worst


def random_maps(rng, count, shape):
    navs, goals = [], []
    for _ in range(count):
        # Mixtures of random clutter and long walls give many reversals of the shortest paths.
        nav = rng.random(shape) > rng.uniform(0.05, 0.4)
        for _ in range(rng.integers(0, 4)):
            if rng.random() < 0.5:
                nav[rng.integers(shape[0]), : rng.integers(shape[1])] = False
            else:
                nav[: rng.integers(shape[0]), rng.integers(shape[1])] = False
        cells = np.argwhere(nav)
        navs.append(nav)
        goals.append(cells[rng.integers(len(cells))])
    return np.array(navs), np.array(goals)


@pytest.mark.parametrize("shape", [(24, 24), pytest.param((17, 29), marks=pytest.mark.slow)])
def test_fields_are_shortest_paths_on_random_maps(shape):
    rng = np.random.default_rng(shape[1])
    navs, goals = random_maps(rng, 8, shape)
    fields = compute_fields(navs, goals, CELL)
    assert fields.shape == (8, shape[0] + 1, shape[1] + 1) and fields.dtype == np.float32
    ratios = [against_exact(nav, goal, field, inside_points(rng, nav, 30), CELL)
              for nav, goal, field in zip(navs, goals, fields, strict=True)]
    # Random clutter makes narrow passages that the lattice steps cannot follow straight.
    assert_close_to_exact(ratios, median=0.002, p99=0.03, worst=0.1)


def test_fields_are_shortest_paths_on_floorplans():
    cfg = PRESETS["cpu-small"]
    rng = np.random.default_rng(7)
    ratios = []
    for k in range(4):
        nav = scenes.generate_scene(np.random.default_rng(100 + k), cfg).nav
        cells = np.argwhere(nav)
        goal = cells[rng.integers(len(cells))]
        field = compute_fields(nav[None], goal[None], cfg.cell_m)[0]
        ratios.append(against_exact(nav, goal, field, inside_points(rng, nav, 150),
                                    cfg.cell_m))
    # The grid graph this replaced (8-connected cells) was 6% long on average.
    assert_close_to_exact(ratios, median=0.001, p99=0.01, worst=0.06)


def test_an_open_room_is_euclidean_within_the_direction_bound():
    nav = np.ones((40, 40), bool)
    goal = np.array([11, 17])
    field = compute_fields(nav[None], goal[None], CELL)[0]
    i, j = np.meshgrid(np.arange(41), np.arange(41), indexing="ij")
    euclid = np.hypot(i - 11.5, j - 17.5) * CELL
    # Every vertex sees the goal in an open room: the straight line itself.
    np.testing.assert_allclose(field, euclid, rtol=1e-6)
    # Behind a wall: between vertices the lattice steps' directions bound the error by
    # 1 / cos(7 deg) - 1 = 0.76%; the last stretch from a position to a vertex adds a little.
    nav[20:22, 5:35] = False
    field = compute_fields(nav[None], goal[None], CELL)[0]
    pos = inside_points(np.random.default_rng(0), nav, 300)
    ratio = against_exact(nav, goal, field, pos, CELL)
    assert_close_to_exact([ratio], median=0.002, p99=0.0076, worst=0.02)


def test_unreachable_is_large_and_finite():
    nav = np.ones((12, 12), bool)
    nav[:, 6] = False  # splits the map in two
    field = compute_fields(nav[None], np.array([[2, 2]]), CELL)[0]
    assert np.all(np.isfinite(field))
    # Vertices j >= 7 touch only cells beyond the wall (or the wall).
    assert np.all(field[:, 7:] == UNREACHABLE) and np.all(field[:, :7] < UNREACHABLE)
    np.testing.assert_allclose(field[2, 2], np.sqrt(0.5) * CELL)  # a corner of the goal cell


def test_a_pinch_between_diagonal_cells_is_not_a_passage():
    # Two rooms that touch only at one vertex: the agent's moves never cut that corner.
    nav = np.zeros((10, 10), bool)
    nav[:5, :5] = True
    nav[5:, 5:] = True
    field = compute_fields(nav[None], np.array([[1, 1]]), CELL)[0]
    assert np.all(field[6:, 6:] == UNREACHABLE) and np.all(field[:5, :5] < UNREACHABLE)
    assert field[5, 5] == UNREACHABLE  # no path bends at the pinch


def test_continuous_distance_is_euclidean_near_goal():
    nav = np.ones((30, 30), bool)
    goal = np.array([12, 15])
    field = jnp.asarray(compute_fields(nav[None], goal[None], CELL)[0])
    goal_pos = (goal + 0.5) * CELL
    pts = goal_pos + np.random.default_rng(0).uniform(-0.2, 0.2, (2000, 2))
    pts = pts[np.hypot(*(pts - goal_pos).T) < 0.2].astype(np.float32)
    d = jax.jit(jax.vmap(lambda p: geodesic_at(field, blocked_sums(jnp.asarray(nav)), p,
                                               jnp.asarray(goal_pos, jnp.float32), CELL)))(
        jnp.asarray(pts))
    np.testing.assert_allclose(d, np.hypot(*(pts - goal_pos).T), atol=1e-5)


def test_continuous_distance_has_no_jumps_and_its_twin_agrees_on_floorplans():
    cfg = PRESETS["cpu-small"]
    rng = np.random.default_rng(3)
    for k in range(3):
        nav = scenes.generate_scene(np.random.default_rng(200 + k), cfg).nav
        cells = np.argwhere(nav)
        goal = cells[rng.integers(len(cells))]
        goal_pos = ((goal + 0.5) * cfg.cell_m).astype(np.float32)
        field = jnp.asarray(compute_fields(nav[None], goal[None], cfg.cell_m)[0])
        fn = jax.jit(jax.vmap(functools.partial(
            lambda p, f, n, g: geodesic_at(f, n, p, g, cfg.cell_m), f=field,
            n=blocked_sums(jnp.asarray(nav)), g=jnp.asarray(goal_pos))))
        # Densely sampled random segments through navigable space.
        a = (cells[rng.integers(len(cells), size=40)] + 0.5) * cfg.cell_m
        b = a + rng.uniform(-0.5, 0.5, a.shape)
        t = np.linspace(0.0, 1.0, 500)[None, :, None]
        pts = (a[:, None] + t * (b - a)[:, None]).reshape(-1, 2).astype(np.float32)
        ij = np.floor(pts / cfg.cell_m).astype(int)
        on_nav = nav[ij[:, 0], ij[:, 1]].reshape(40, 500).all(axis=1)
        d = np.asarray(fn(jnp.asarray(pts))).reshape(40, 500)[on_nav]
        step = np.linalg.norm((b - a)[on_nav], axis=1)[:, None] / 499
        # A distance changes at most as fast as the agent moves, plus where the vertices a
        # position sees change (crossing a cell edge): then by under 2 cm.
        assert np.all(np.abs(np.diff(d, axis=1)) <= step + 0.02)
        # The numpy twin used by the episode sampler agrees with the JAX version.
        twin = geodesic_at_np(np.asarray(field), blocked_sums(nav), pts, goal_pos, cfg.cell_m)
        np.testing.assert_allclose(twin.reshape(40, 500)[on_nav], d, atol=1e-4)
