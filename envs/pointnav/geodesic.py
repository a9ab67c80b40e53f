"""Geodesic distance on the navigable occupancy grid, in JAX.

Graph: navigable cells, 8-connected; orthogonal moves cost ``cell``, diagonal moves
``sqrt(2) * cell`` and need both orthogonal neighbours navigable (no cutting corners).

:func:`distance_fields` computes exact single-source distances to many goals at once (vmapped). It
solves the Bellman fixed point ``D = min(D, min_nb(D[nb] + w))`` by Gauss-Seidel *sweeps* rather
than synchronous (Jacobi) relaxation: a sweep scans the rows in order and, inside each row, closes
the 1-D horizontal paths with a min-plus associative scan, so one sweep settles every path that is
monotone in the row index. Four sweeps (down, up, left, right) form a round; rounds repeat until
nothing changes, which takes a handful of rounds instead of the hundreds of Jacobi iterations a
path length in cells would need. Only used at construction (a ``while_loop`` is fine there).

:func:`geodesic_at` reads the distance of a continuous position from a field (one 6x6 gather,
cheap enough for every step).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Value of unreachable cells (and of non-navigable cells) in the stored fields: large but finite,
# so differences of distances never produce inf/nan.
UNREACHABLE = 1e3
# Internal "infinity" of the relaxation, far above any real distance.
_INF = 1e6


def _shift_down(x: jax.Array, fill) -> jax.Array:
    """y[i] = x[i - 1] along axis 0 (y[0] = fill)."""
    return jnp.concatenate([jnp.full_like(x[:1], fill), x[:-1]], axis=0)


def _shift_cols(x: jax.Array, k: int, fill) -> jax.Array:
    """y[..., j] = x[..., j - k] for k = +-1 (out of range -> fill)."""
    pad = jnp.full_like(x[..., :1], fill)
    if k == 1:
        return jnp.concatenate([pad, x[..., :-1]], axis=-1)
    return jnp.concatenate([x[..., 1:], pad], axis=-1)


def _min_plus_prefix(w: jax.Array, d: jax.Array) -> jax.Array:
    """out[j] = min_{k <= j} d[k] + w[k+1] + ... + w[j], by an associative scan.

    Element (w, d) stands for the map x -> min(d, x + w); composing maps is associative, and the
    prefix composition applied to +inf is the prefix closure. w, d: f32[M] -> f32[M].
    """

    def combine(a, b):
        wa, da = a
        wb, db = b
        return wa + wb, jnp.minimum(db, da + wb)

    _, out = jax.lax.associative_scan(combine, (w, d))
    return out


def _close_row(d: jax.Array, h_cost: jax.Array) -> jax.Array:
    """Shortest paths inside one row: left-to-right then right-to-left closure.

    d: f32[M]; h_cost: f32[M], h_cost[j] = cost of the edge (j-1, j) (_INF if absent).
    """
    d = _min_plus_prefix(h_cost, d)
    # Reversed index r = M-1-j; the edge entering r from r-1 is the edge (j, j+1) = h_cost[j+1].
    w_rev = jnp.concatenate([jnp.full_like(h_cost[:1], _INF), h_cost[::-1][:-1]])
    return _min_plus_prefix(w_rev, d[::-1])[::-1]


def _sweep(dist: jax.Array, nav: jax.Array, cell: float) -> jax.Array:
    """One Gauss-Seidel sweep over rows in increasing index. dist f32[N, M], nav bool[N, M]."""
    diag = float(np.sqrt(2.0)) * cell
    up = _shift_down(nav, False)  # nav of the cell one row before
    # Edges into (i, j) from the previous row; diagonals need both orthogonal cells navigable.
    vert = nav & up
    from_left = nav & up & _shift_cols(up, 1, False) & _shift_cols(nav, 1, False)
    from_right = nav & up & _shift_cols(up, -1, False) & _shift_cols(nav, -1, False)
    h_cost = jnp.where(nav & _shift_cols(nav, 1, False), cell, _INF)

    def body(prev, xs):
        d, v, fl, fr, h = xs
        cand = jnp.minimum(d, jnp.where(v, prev + cell, _INF))
        cand = jnp.minimum(cand, jnp.where(fl, _shift_cols(prev, 1, _INF) + diag, _INF))
        cand = jnp.minimum(cand, jnp.where(fr, _shift_cols(prev, -1, _INF) + diag, _INF))
        row = _close_row(cand, h)
        return row, row

    init = jnp.full(dist.shape[1:], _INF, dist.dtype)
    _, out = jax.lax.scan(body, init, (dist, vert, from_left, from_right, h_cost))
    return out


def _round(dist: jax.Array, nav: jax.Array, cell: float) -> jax.Array:
    """Four sweeps, one per direction (rows down, columns, rows up, columns back)."""
    if dist.shape[0] == dist.shape[1]:
        # Square maps: sweep, rotate by 90 degrees, four times; one compiled sweep serves all
        # four directions (a quarter of the compile time of four distinct sweeps).
        def body(_, carry):
            d, v = carry
            d = _sweep(d, v, cell)
            return jnp.rot90(d), jnp.rot90(v)

        dist, _ = jax.lax.fori_loop(0, 4, body, (dist, nav))
        return dist
    dist = _sweep(dist, nav, cell)
    dist = _sweep(dist[::-1], nav[::-1], cell)[::-1]
    dist_t, nav_t = dist.T, nav.T
    dist_t = _sweep(dist_t, nav_t, cell)
    dist_t = _sweep(dist_t[::-1], nav_t[::-1], cell)[::-1]
    return dist_t.T


def distance_field(nav: jax.Array, goal: jax.Array, cell: float) -> jax.Array:
    """Exact geodesic distance from every cell to ``goal``.

    Args:
        nav: bool[N, M]; navigable cells.
        goal: int32[2]; goal cell (i, j). If it is not navigable every cell is unreachable.
        cell: cell size in metres (static).

    Returns:
        f32[N, M]; metres; UNREACHABLE (1e3) on unreachable and non-navigable cells.
    """
    dist = jnp.full(nav.shape, _INF, jnp.float32)
    dist = dist.at[goal[0], goal[1]].set(jnp.where(nav[goal[0], goal[1]], 0.0, _INF))

    def cond(carry):
        return carry[1]

    def body(carry):
        d, _ = carry
        new = _round(d, nav, cell)
        return new, jnp.any(new < d)

    dist, _ = jax.lax.while_loop(cond, body, (dist, jnp.array(True)))
    return jnp.where(dist < UNREACHABLE, dist, UNREACHABLE)


def distance_fields(nav: jax.Array, goals: jax.Array, cell: float) -> jax.Array:
    """Batched :func:`distance_field`. nav bool[F, N, M], goals int32[F, 2] -> f32[F, N, M]."""
    return jax.vmap(distance_field, in_axes=(0, 0, None))(nav, goals, cell)


def compute_fields(
    navs: np.ndarray, goals: np.ndarray, cell: float, chunk: int = 256
) -> np.ndarray:
    """Host helper: fields for many (nav map, goal cell) pairs, jitted in fixed-size chunks.

    Chunks are padded to ``chunk`` so one compilation serves every call of a shape.

    Args:
        navs: bool[F, N, M]; goals: int[F, 2].

    Returns:
        float32[F, N, M] numpy array.
    """
    count = len(goals)
    if count == 0:
        return np.zeros((0,) + navs.shape[1:], np.float32)
    chunk = min(chunk, count)
    fn = jax.jit(distance_fields, static_argnums=2)
    out = []
    for start in range(0, count, chunk):
        nav_c = navs[start : start + chunk]
        goal_c = goals[start : start + chunk]
        real = len(goal_c)
        if real < chunk:
            nav_c = np.concatenate([nav_c, np.repeat(nav_c[:1], chunk - real, axis=0)])
            goal_c = np.concatenate([goal_c, np.repeat(goal_c[:1], chunk - real, axis=0)])
        res = fn(jnp.asarray(nav_c), jnp.asarray(goal_c, jnp.int32), float(cell))
        out.append(np.asarray(res)[:real])
    return np.concatenate(out)


# Half-width (cells) of the neighbourhood searched around each of the four cells surrounding a
# position. Two cells make the distance exactly Euclidean up to 0.15-0.2 m from the goal while the
# search (at most 3 cells from the position's cell) cannot reach across a 0.2 m wall: nav cells on
# its two sides are 5 cells apart (2 wall cells + 1 inflated cell on each side).
_REACH = 2


def _neighbourhood_mins(values: jax.Array) -> jax.Array:
    """Minima of the four (2R+1)^2 sub-blocks of a (2R+2)^2 block, [2, 2]."""
    k = 2 * _REACH + 1
    return jnp.stack(
        [jnp.stack([values[a : a + k, b : b + k].min() for b in (0, 1)]) for a in (0, 1)]
    )


def geodesic_at(field: jax.Array, pos: jax.Array, cell: float) -> jax.Array:
    """Geodesic distance of a continuous position, continuous in ``pos``.

    For each of the four cells whose centres surround ``pos``, m_c = min over the cells c' within
    2 cells of c of ``D[c'] + |pos - centre(c')|`` (continuous, being a minimum over a fixed set);
    the result blends the four m_c bilinearly, so it stays continuous when the set of surrounding
    cells changes (the leaving cells have weight 0 there). Since D >= Euclidean distance and goals
    sit on cell centres, it equals the Euclidean distance to the goal within about 0.15 m of it.

    Args:
        field: f32 or f16[N, M]; a distance field (UNREACHABLE off the navigable cells).
        pos: f32[2]; metres.
        cell: cell size in metres (static).

    Returns:
        f32[]; metres, at most UNREACHABLE.
    """
    n, m = field.shape
    rel = pos / cell - 0.5
    base = jnp.floor(rel).astype(jnp.int32)  # lower-left of the four surrounding cell centres
    offs = jnp.arange(-_REACH, _REACH + 2)
    ii = jnp.clip(base[0] + offs, 0, n - 1)[:, None]
    jj = jnp.clip(base[1] + offs, 0, m - 1)[None, :]
    gap = jnp.sqrt(((ii + 0.5) * cell - pos[0]) ** 2 + ((jj + 0.5) * cell - pos[1]) ** 2)
    mins = _neighbourhood_mins(field[ii, jj].astype(jnp.float32) + gap)
    frac = rel - base
    wx = jnp.stack([1.0 - frac[0], frac[0]])
    wy = jnp.stack([1.0 - frac[1], frac[1]])
    return jnp.minimum(wx @ mins @ wy, UNREACHABLE)


def geodesic_at_np(field: np.ndarray, pos: np.ndarray, cell: float) -> np.ndarray:
    """Numpy twin of :func:`geodesic_at` for many positions: field [N, M], pos f[K, 2] -> f32[K]."""
    n, m = field.shape
    rel = pos / cell - 0.5
    base = np.floor(rel).astype(np.int64)
    frac = rel - base
    k = 2 * _REACH + 1
    offs = np.arange(-_REACH, _REACH + 2)
    ii = np.clip(base[:, :1] + offs, 0, n - 1)[:, :, None]  # [K, B, 1]
    jj = np.clip(base[:, 1:] + offs, 0, m - 1)[:, None, :]  # [K, 1, B]
    gap = np.hypot(
        (ii + 0.5) * cell - pos[:, 0, None, None], (jj + 0.5) * cell - pos[:, 1, None, None]
    )
    values = field[ii, jj].astype(np.float64) + gap
    out = np.zeros(len(pos))
    for a in (0, 1):
        for b in (0, 1):
            block = values[:, a : a + k, b : b + k].min(axis=(1, 2))
            wa = frac[:, 0] if a else 1.0 - frac[:, 0]
            wb = frac[:, 1] if b else 1.0 - frac[:, 1]
            out += wa * wb * block
    return np.minimum(out, UNREACHABLE).astype(np.float32)
