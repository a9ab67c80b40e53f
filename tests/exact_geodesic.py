"""An independent oracle of PointNav's geodesic distance: the exact shortest path of a point
through the union of navigable square cells, on the visibility graph of the region's reflex
corners (scipy's Dijkstra), with segments checked by dense sampling."""
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


def reflex_vertices(nav):
    """Grid vertices (in cell units) where exactly three of the four cells around are navigable:
    the only points a shortest path bends at."""
    n, m = nav.shape
    pad = np.pad(nav, 1, constant_values=False)
    # vertex (i, j) touches cells (i-1..i, j-1..j) -> pad indices (i..i+1, j..j+1)
    count = (pad[:-1, :-1].astype(int) + pad[1:, :-1] + pad[:-1, 1:] + pad[1:, 1:])
    return np.argwhere(count == 3).astype(float)


def visible(nav, a, b, per_cell=50):
    """bool[K]: segments a[K] -> b[K] (cell units) stay in navigable cells (dense samples)."""
    n, m = nav.shape
    length = np.linalg.norm(b - a, axis=-1)
    k = int(np.ceil(length.max() * per_cell)) + 2 if len(a) else 2
    t = np.linspace(1e-7, 1 - 1e-7, k)
    pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
    d = (b - a) / np.maximum(length, 1e-12)[:, None]
    normal = np.stack([-d[:, 1], d[:, 0]], -1)[:, None]

    def free(q):
        ij = np.floor(q).astype(int)
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < n) & (ij[..., 1] >= 0) & (ij[..., 1] < m)
        ij = np.clip(ij, 0, [n - 1, m - 1])
        return inside & nav[ij[..., 0], ij[..., 1]]

    # A point on a cell edge is free when a cell on either side of the segment is.
    ok = (free(pts + 1e-6 * normal) | free(pts - 1e-6 * normal)).all(-1)
    # The agent never cuts a corner: no segment passes through a pinch (a vertex where only
    # two diagonal cells are navigable).
    pinches = pinch_vertices(nav)
    if len(pinches) and len(a):
        rel = pinches[None] - a[:, None]  # [K, P, 2]
        seg = (b - a)[:, None]
        cross = rel[..., 0] * seg[..., 1] - rel[..., 1] * seg[..., 0]
        along = (rel * seg).sum(-1)
        through = (np.abs(cross) < 1e-9) & (along > 1e-9) & (along < (seg ** 2).sum(-1) - 1e-9)
        ok &= ~through.any(-1)
    return ok


def pinch_vertices(nav):
    """Grid vertices where exactly two diagonal cells of the four around are navigable."""
    pad = np.pad(nav, 1, constant_values=False)
    a, b, c, d = pad[:-1, :-1], pad[1:, :-1], pad[:-1, 1:], pad[1:, 1:]
    return np.argwhere((a & d & ~b & ~c) | (b & c & ~a & ~d)).astype(float)


def exact_geodesic(nav, cell, starts, goal):
    """Shortest path lengths (m) from each start (m, [K, 2]) to goal (m, [2]) in the nav cells."""
    verts = reflex_vertices(nav)
    g = np.asarray(goal) / cell
    nodes = np.concatenate([g[None], verts])
    v = len(nodes)
    i, j = np.triu_indices(v, 1)
    ok = visible(nav, nodes[i], nodes[j])
    w = np.linalg.norm(nodes[i] - nodes[j], axis=-1)
    graph = csr_matrix((w[ok], (i[ok], j[ok])), shape=(v, v))
    dist = dijkstra(graph, directed=False, indices=0)  # from the goal to every node
    s = np.asarray(starts) / cell
    out = np.full(len(s), np.inf)
    for k, p in enumerate(s):
        seen = visible(nav, np.repeat(p[None], v, 0), nodes)
        out[k] = np.min(np.where(seen, dist + np.linalg.norm(nodes - p, axis=-1), np.inf))
    return out * cell
