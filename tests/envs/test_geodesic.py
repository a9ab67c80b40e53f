"""Geodesic distance fields against an independent oracle (scipy's Dijkstra on the same graph)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from g2p_envs.pointnav import PRESETS, scenes
from g2p_envs.pointnav.geodesic import (
    UNREACHABLE,
    compute_fields,
    geodesic_at,
    geodesic_at_np,
)

CELL = 0.1


def dijkstra_field(nav: np.ndarray, goal: np.ndarray, cell: float) -> np.ndarray:
    """The task's graph built edge by edge: 8-connected, no corner cutting."""
    n, m = nav.shape
    idx = np.arange(n * m).reshape(n, m)
    rows, cols, weights = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i = np.arange(max(0, -di), min(n, n - di))[:, None]
        j = np.arange(max(0, -dj), min(m, m - dj))[None, :]
        i2, j2 = i + di, j + dj
        ok = nav[i, j] & nav[i2, j2]
        if di and dj:
            ok &= nav[i2, j] & nav[i, j2]
        ii, jj = np.broadcast_arrays(i, j)
        rows.append(idx[ii[ok], jj[ok]])
        cols.append(idx[(ii + di)[ok], (jj + dj)[ok]])
        weights.append(np.full(ok.sum(), cell * np.hypot(di, dj)))
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n * m, n * m),
    ).tocsr()
    dist = dijkstra(graph, directed=False, indices=idx[goal[0], goal[1]]).reshape(n, m)
    return np.where(np.isfinite(dist), dist, UNREACHABLE)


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


@pytest.mark.parametrize("shape", [(24, 24), (17, 29)])
def test_fields_match_dijkstra_on_random_maps(shape):
    rng = np.random.default_rng(shape[1])
    navs, goals = random_maps(rng, 24, shape)
    fields = compute_fields(navs, goals, CELL)
    assert fields.shape == navs.shape and fields.dtype == np.float32
    for nav, goal, field in zip(navs, goals, fields, strict=True):
        np.testing.assert_allclose(field, dijkstra_field(nav, goal, CELL), atol=1e-4, rtol=0)


def test_fields_match_dijkstra_on_floorplans():
    cfg = PRESETS["cpu-small"]
    rng = np.random.default_rng(7)
    navs, goals = [], []
    for k in range(6):
        nav = scenes.generate_scene(np.random.default_rng(100 + k), cfg).nav
        cells = np.argwhere(nav)
        navs.append(nav)
        goals.append(cells[rng.integers(len(cells))])
    fields = compute_fields(np.array(navs), np.array(goals), cfg.cell_m)
    for nav, goal, field in zip(navs, goals, fields, strict=True):
        np.testing.assert_allclose(field, dijkstra_field(nav, goal, cfg.cell_m), atol=1e-4)
        # Non-navigable cells are "unreachable", with a finite value.
        assert np.all(field[~nav] == UNREACHABLE)


def test_unreachable_is_large_and_finite():
    nav = np.ones((12, 12), bool)
    nav[:, 6] = False  # splits the map in two
    field = compute_fields(nav[None], np.array([[2, 2]]), CELL)[0]
    assert np.all(np.isfinite(field))
    assert np.all(field[:, 7:] == UNREACHABLE)
    assert field[2, 2] == 0.0


def test_continuous_distance_is_euclidean_near_goal():
    nav = np.ones((30, 30), bool)
    goal = np.array([12, 15])
    field = jnp.asarray(compute_fields(nav[None], goal[None], CELL)[0])
    goal_pos = (goal + 0.5) * CELL
    pts = goal_pos + np.random.default_rng(0).uniform(-0.2, 0.2, (2000, 2))
    pts = pts[np.hypot(*(pts - goal_pos).T) < 0.2].astype(np.float32)
    d = jax.jit(jax.vmap(lambda p: geodesic_at(field, p, CELL)))(jnp.asarray(pts))
    np.testing.assert_allclose(d, np.hypot(*(pts - goal_pos).T), atol=1e-5)


def test_continuous_distance_is_continuous_on_floorplans():
    cfg = PRESETS["cpu-small"]
    rng = np.random.default_rng(3)
    for k in range(3):
        nav = scenes.generate_scene(np.random.default_rng(200 + k), cfg).nav
        cells = np.argwhere(nav)
        goal = cells[rng.integers(len(cells))]
        field = jnp.asarray(compute_fields(nav[None], goal[None], cfg.cell_m)[0])
        fn = jax.jit(jax.vmap(lambda p, f=field: geodesic_at(f, p, cfg.cell_m)))
        # Densely sampled random segments through navigable space.
        a = (cells[rng.integers(len(cells), size=40)] + 0.5) * cfg.cell_m
        b = a + rng.uniform(-0.5, 0.5, a.shape)
        t = np.linspace(0.0, 1.0, 500)[None, :, None]
        pts = (a[:, None] + t * (b - a)[:, None]).reshape(-1, 2).astype(np.float32)
        ij = np.floor(pts / cfg.cell_m).astype(int)
        on_nav = nav[ij[:, 0], ij[:, 1]].reshape(40, 500).all(axis=1)
        d = np.asarray(fn(jnp.asarray(pts))).reshape(40, 500)[on_nav]
        step = np.linalg.norm((b - a)[on_nav], axis=1)[:, None] / 499
        # No jumps: between neighbouring samples the change is bounded by a small multiple of
        # the distance moved (a 3x3-cell minimum without blending jumps by centimetres).
        assert np.all(np.abs(np.diff(d, axis=1)) <= 2.5 * step + 1e-5)
        # The numpy twin used by the episode sampler agrees with the JAX version (on navigable
        # points; inside walls the values blend with the 1e3 of blocked cells).
        twin = geodesic_at_np(np.asarray(field), pts, cfg.cell_m).reshape(40, 500)[on_nav]
        np.testing.assert_allclose(twin, d, atol=1e-4)
