"""Geodesic distance on the navigable cells, in JAX: the continuous shortest path of the agent's
centre through the union of navigable cells (squares), to within a fraction of a percent.

A shortest path in a union of squares is straight except where it bends round a corner of the
region, and every corner is a vertex of the cell lattice. So distances live on the lattice
*vertices* (a field is f32[N + 1, M + 1] for N x M cells): :func:`distance_field` solves
``D[v] = min(D[v], D[v + o] + |o| cell)`` to its fixed point (Bellman-Ford, vectorised over
vertices) for the lattice offsets ``o`` of every direction (dx, dy) with gcd 1 and
max(|dx|, |dy|) <= :data:`SEGMENT_REACH`, where the segment from v to v + o stays in the region
(every cell whose interior it crosses navigable; along a cell edge, a cell on either side). The
directions are at most 14 degrees apart, so a straight stretch is overestimated by at most
1 / cos(7 deg) - 1 = 0.75% (an 8-connected cell graph overestimates by up to 8.2%, 6% on
average). Only used at construction (a ``while_loop`` is fine there).

:func:`geodesic_at` reads the distance of a continuous position: the straight line to the goal
when the position sees it, else the best of the nearby vertices it sees (one small gather, cheap
enough for every step). "Sees" is a conservative test: the rectangle of cells between the
position's cell and the other point's is all navigable, so no distance ever cuts a corner.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Value of unreachable vertices (and of vertices touching no navigable cell) in the stored
# fields: large but finite, so differences of distances never produce inf/nan.
UNREACHABLE = 1e3
# Internal "infinity" of the relaxation, far above any real distance.
_INF = 1e6
# Longest lattice step (cells along each axis) of the relaxation; see the module docstring.
SEGMENT_REACH = 4


def _segments(reach: int) -> list[tuple[tuple[int, int], list[tuple[int, int]], bool]]:
    """``[(offset, cells, along_edge)]`` for every primitive lattice offset with max(|dx|,
    |dy|) <= reach: the cells (offsets of their lower-left vertex from the segment's start) whose
    interior the segment crosses, all of which must be navigable; for an axis step
    (``along_edge``) the two cells on either side of the edge, one of which must be."""
    out = []
    t = np.linspace(0.0, 1.0, 4001)[1:-1]
    for dx in range(-reach, reach + 1):
        for dy in range(-reach, reach + 1):
            if (dx, dy) == (0, 0) or np.gcd(abs(dx), abs(dy)) != 1:
                continue
            if dx == 0 or dy == 0:
                cells = ([(min(dx, 0), 0), (min(dx, 0), -1)] if dy == 0
                         else [(0, min(dy, 0)), (-1, min(dy, 0))])
                out.append(((dx, dy), cells, True))
                continue
            pts = np.outer(t, [dx, dy])
            # Samples on a lattice line belong to no cell interior (the segment only crosses it).
            interior = (np.abs(pts - np.round(pts)) > 1e-9).all(-1)
            cells = sorted(set(map(tuple, np.floor(pts[interior]).astype(int).tolist())))
            out.append(((dx, dy), cells, False))
    return out


_SEGMENTS = _segments(SEGMENT_REACH)


def _flat(shape: tuple[int, int], offsets, pad: int, width: int) -> np.ndarray:
    """int32[K, (N + 1) * (M + 1)]: for every vertex v = (i, j) of an N x M cell map and offset
    o, the flat index of (i, j) + o in a padded array of row length ``width`` whose
    ``[pad:, pad:]`` corner is the unpadded one (vertices: ``width = M + 1 + 2 pad``; cells,
    indexed by their lower-left vertex: ``M + 2 pad``; indices stay inside for |o| <= pad)."""
    n, m = shape[0] + 1, shape[1] + 1
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    return np.stack([((i + pad + di) * width + j + pad + dj).reshape(-1)
                     for di, dj in offsets]).astype(np.int32)


def distance_field(nav: jax.Array, goal: jax.Array, cell: float) -> jax.Array:
    """Geodesic distance from every lattice vertex to the centre of cell ``goal``.

    Args:
        nav: bool[N, M]; navigable cells.
        goal: int32[2]; goal cell (i, j). If it is not navigable every vertex is unreachable.
        cell: cell size in metres (static).

    Returns:
        f32[N + 1, M + 1]; metres (vertex (i, j) is the point (i, j) * cell);
        UNREACHABLE on unreachable vertices and on those touching no navigable cell.
    """
    n, m = nav.shape
    pad = SEGMENT_REACH + 1
    nav_pad = jnp.pad(nav, pad, constant_values=False).reshape(-1)  # cells, padded

    def cells_at(offsets):
        """Cell (i, j) + o for every vertex (i, j) and offset o, in ``nav_pad``."""
        return jnp.asarray(_flat((n, m), offsets, pad, m + 2 * pad))

    corners = nav_pad[cells_at([(0, 0), (-1, 0), (0, -1), (-1, -1)])]  # [4, V]
    # A vertex where only two diagonal cells are navigable is a pinch the agent cannot pass
    # (its moves never cut a corner): no path may bend there.
    pinch = (corners[0] & corners[3] & ~corners[1] & ~corners[2]) | (
        corners[1] & corners[2] & ~corners[0] & ~corners[3])
    node = corners.any(axis=0) & ~pinch
    # The far end of a segment must be a vertex of the map touching a navigable cell, too.
    far = jnp.pad(node.reshape(n + 1, m + 1), pad, constant_values=False).reshape(-1)
    ends = jnp.asarray(_flat((n, m), [o for o, _, _ in _SEGMENTS], pad, m + 1 + 2 * pad))
    ok = []
    for k, (_, cells, along_edge) in enumerate(_SEGMENTS):
        free = nav_pad[cells_at(cells)]
        seg = free.any(axis=0) if along_edge else free.all(axis=0)
        ok.append(seg & node & far[ends[k]])
    ok = jnp.stack(ok)  # [O, V]
    costs = jnp.asarray([float(np.hypot(*o)) * cell for o, _, _ in _SEGMENTS], jnp.float32)

    # Start: the straight line from the goal (its cell's centre) to every vertex it sees, i.e.
    # whose rectangle of cells with the goal cell is all navigable (the segment stays inside).
    goal = goal.astype(jnp.int32)
    vert = jnp.stack(jnp.meshgrid(jnp.arange(n + 1), jnp.arange(m + 1), indexing="ij"), -1)
    near = jnp.clip(vert - (vert > goal), 0, jnp.array([n - 1, m - 1]))
    sees = _rect_free(blocked_sums(nav), goal, near)
    straight = jnp.sqrt((((vert - goal - 0.5) * cell) ** 2).sum(-1))
    start = jnp.where(sees & nav[goal[0], goal[1]], straight, _INF).astype(jnp.float32)

    def body(carry):
        d, _ = carry
        padded = jnp.pad(d.reshape(n + 1, m + 1), pad, constant_values=_INF).reshape(-1)
        cand = jnp.where(ok, padded[ends] + costs[:, None], _INF).min(axis=0)
        new = jnp.minimum(d, cand)
        return new, jnp.any(new < d - 1e-6)

    dist, _ = jax.lax.while_loop(lambda c: c[1], body, (start.reshape(-1), jnp.array(True)))
    dist = jnp.where(node, dist, _INF).reshape(n + 1, m + 1)
    return jnp.where(dist < UNREACHABLE, dist, UNREACHABLE)


def distance_fields(nav: jax.Array, goals: jax.Array, cell: float) -> jax.Array:
    """Batched :func:`distance_field`. nav bool[F, N, M], goals int32[F, 2] ->
    f32[F, N + 1, M + 1]."""
    return jax.vmap(distance_field, in_axes=(0, 0, None))(nav, goals, cell)


def compute_fields(
    navs: np.ndarray, goals: np.ndarray, cell: float, chunk: int = 256
) -> np.ndarray:
    """Host helper: fields for many (nav map, goal cell) pairs, jitted in fixed-size chunks.

    Chunks are padded to ``chunk`` so one compilation serves every call of a shape.

    Args:
        navs: bool[F, N, M]; goals: int[F, 2].

    Returns:
        float32[F, N + 1, M + 1] numpy array.
    """
    count = len(goals)
    vertices = (navs.shape[1] + 1, navs.shape[2] + 1)
    if count == 0:
        return np.zeros((0, *vertices), np.float32)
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


# The vertices a position reads: those of the cells within this many cells of its own.
_REACH = 2


def blocked_sums(nav):
    """int32[N + 1, M + 1]: 2-D prefix sums of the blocked cells of ``nav`` (bool[N, M], numpy
    or jax), so that any rectangle of cells is tested for walls with four lookups."""
    xp = jnp if isinstance(nav, jax.Array) else np
    sums = (~nav).astype(xp.int32).cumsum(0).cumsum(1)
    return xp.pad(sums, ((1, 0), (1, 0)))


def _rect_free(sums, a, b):
    """bool[...]: the rectangle of cells between cells ``a`` and ``b`` (int[..., 2], inside
    the map) holds no blocked cell, so a straight segment between any points of the two cells
    stays on navigable cells (the rectangle is convex)."""
    xp = jnp if isinstance(sums, jax.Array) else np
    lo, hi = xp.minimum(a, b), xp.maximum(a, b) + 1
    total = (sums[hi[..., 0], hi[..., 1]] - sums[lo[..., 0], hi[..., 1]]
             - sums[hi[..., 0], lo[..., 1]] + sums[lo[..., 0], lo[..., 1]])
    return total == 0


def _geodesic(xp, field, sums, pos, goal, cell):
    """The body of :func:`geodesic_at` and its numpy twin (array module ``xp``), for
    positions ``pos`` [..., 2] and goals ``goal`` [..., 2]."""
    n, m = field.shape[0] - 1, field.shape[1] - 1
    own = xp.clip(xp.floor(pos / cell).astype(xp.int32), 0, xp.asarray([n - 1, m - 1]))
    offs = xp.arange(-_REACH, _REACH + 2)
    rel = xp.stack(xp.broadcast_arrays(offs[:, None], offs[None, :]), -1).reshape(-1, 2)
    vert = xp.clip(own[..., None, :] + rel, 0, xp.asarray([n, m]))  # [..., 36, 2]
    # Beside each vertex, the cell nearest to the position's own: the segment from the
    # position to the vertex stays in the rectangle between the two cells.
    near = xp.clip(vert - (vert > own[..., None, :]), 0, xp.asarray([n - 1, m - 1]))
    seen = _rect_free(sums, own[..., None, :], near)
    d = field[vert[..., 0], vert[..., 1]].astype(xp.float32)
    gap = xp.sqrt(((vert * cell - pos[..., None, :]) ** 2).sum(-1))
    via = xp.where(seen & (d < UNREACHABLE), d + gap, UNREACHABLE).min(-1)
    goal_cell = xp.clip(xp.floor(goal / cell).astype(xp.int32), 0, xp.asarray([n - 1, m - 1]))
    straight = xp.sqrt(((pos - goal) ** 2).sum(-1))
    sees_goal = _rect_free(sums, own, goal_cell)
    return xp.minimum(xp.where(sees_goal, straight, UNREACHABLE), via)


def geodesic_at(field: jax.Array, sums: jax.Array, pos: jax.Array, goal: jax.Array,
                cell: float) -> jax.Array:
    """Geodesic distance from a continuous position to the goal.

    Args:
        field: f32 or f16[N + 1, M + 1]; the goal's distance field (:func:`distance_field`).
        sums: int32[N + 1, M + 1]; :func:`blocked_sums` of the cells it was computed on.
        pos: f32[2]; metres, in a navigable cell.
        goal: f32[2]; the goal (the centre of the field's goal cell), metres.
        cell: cell size in metres (static).

    Returns:
        f32[]; metres, at most UNREACHABLE: ``|pos - goal|`` when the position sees the goal
        (the rectangle of cells between theirs is free), else the minimum over the vertices of
        the cells within 2 of its own that it sees of ``D[v] + |pos - v|``.
    """
    return _geodesic(jnp, field, sums, pos, goal, cell)


def geodesic_at_np(field: np.ndarray, sums: np.ndarray, pos: np.ndarray, goal: np.ndarray,
                   cell: float) -> np.ndarray:
    """Numpy twin of :func:`geodesic_at` for many positions: field [N + 1, M + 1], sums
    [N + 1, M + 1], pos f[K, 2], goal f[2] -> f32[K]."""
    pos = np.asarray(pos, np.float64)
    goal = np.broadcast_to(np.asarray(goal, np.float64), pos.shape)
    return _geodesic(np, field, sums, pos, goal, cell).astype(np.float32)
