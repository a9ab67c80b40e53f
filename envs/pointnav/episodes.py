"""Episode generation with habitat's PointNav rules (numpy rejection sampling at construction).

An episode is (scene, goal, start position, start heading, d0). Goals sit on cell centres and
each has a precomputed distance field, so episodes are grouped per goal: K goals per scene, M
starts per goal. A start is kept when

* it lies in the goal's connected navigable region, which must have an island radius (largest
  distance of a region cell from the region's centroid) of at least ``min_island_radius_m``;
* its geodesic distance d0 is in [min_geodesic_m, max_geodesic_m];
* with ratio = d0 / Euclidean distance: if ratio < 1.1 it is kept only with probability
  ``20 * (ratio - 0.98)^2`` (habitat's rule that thins out straight-line episodes).

Sampling uniformly over all accepted candidate starts is the same as drawing starts one by one
and rejecting, without duplicates.
"""

from __future__ import annotations

import numpy as np

from g2p_envs.pointnav.geodesic import blocked_sums, geodesic_at_np
from g2p_envs.pointnav.scenes import components


def island_radii(nav: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Component labels int32[N, M] and island radius (m) per label f64[count + 1] (0 for 0)."""
    labels, count = components(nav)
    radii = np.zeros(count + 1)
    for k in range(1, count + 1):
        pts = (np.argwhere(labels == k) + 0.5) * cell
        radii[k] = np.sqrt(((pts - pts.mean(0)) ** 2).sum(1)).max()
    return labels, radii


def candidate_goals(
    rng: np.random.Generator, nav: np.ndarray, cell: float, count: int, min_island_m: float
) -> np.ndarray:
    """``count`` distinct random goal cells int64[count, 2] on islands of sufficient radius."""
    labels, radii = island_radii(nav, cell)
    ok = radii[labels] >= min_island_m
    ok &= labels > 0
    cells = np.argwhere(ok)
    if len(cells) == 0:
        raise RuntimeError("scene has no island large enough for goals")
    pick = rng.choice(len(cells), size=min(count, len(cells)), replace=False)
    return cells[pick]


def accept_starts(
    rng: np.random.Generator,
    field: np.ndarray,
    nav: np.ndarray,
    goal_cell: np.ndarray,
    cell: float,
    min_geo: float,
    max_geo: float,
    max_candidates: int = 2048,
    min_ratio: float = 1.1,
) -> tuple[np.ndarray, np.ndarray]:
    """All accepted candidate starts for one goal, in random order.

    Candidates: one per navigable cell (at most ``max_candidates`` cells, drawn without
    replacement), at a uniform random point of the cell, so candidates are uniform over the
    navigable area. Kept: geodesic d0 in [``min_geo``, ``max_geo``], and a geodesic/Euclidean
    ratio of at least ``min_ratio`` (habitat's 1.1), or below it with probability
    20 (ratio - 0.98)^2 (habitat's thinning of nearly straight episodes).

    Returns:
        (starts f32[K, 2] metres, d0 f32[K] metres).
    """
    cells = np.argwhere(nav)
    if len(cells) > max_candidates:
        cells = cells[rng.choice(len(cells), size=max_candidates, replace=False)]
    pos = (cells + rng.uniform(0.01, 0.99, size=cells.shape)) * cell
    goal = (goal_cell + 0.5) * cell
    d0 = geodesic_at_np(field, blocked_sums(nav), pos, goal, cell)
    euclid = np.maximum(np.hypot(*(pos - goal).T), 1e-6)
    ratio = d0 / euclid
    keep = (d0 >= min_geo) & (d0 <= max_geo)
    keep &= (ratio >= min_ratio) | (rng.random(len(pos)) < 20.0 * (ratio - 0.98) ** 2)
    idx = np.flatnonzero(keep)
    rng.shuffle(idx)
    return pos[idx].astype(np.float32), d0[idx]


def pick_episodes(
    field_ids: list[int],
    accepted: list[tuple[np.ndarray, np.ndarray]],
    goals: int,
    starts: int,
    total: int | None = None,
) -> list[tuple[int, np.ndarray, float]]:
    """Choose ``goals`` goals with ``starts`` starts each from the candidate goals of a scene.

    Goals with fewer accepted starts than ``starts`` are skipped; if fewer than ``goals``
    qualify, the qualifying ones supply the missing episodes (more starts each), and as a last
    resort starts are reused. ``total`` truncates the list (eval splits).

    Returns:
        list of (field id, start f32[2], d0) of length ``total or goals * starts``.
    """
    wanted = total if total is not None else goals * starts
    usable = [(f, acc) for f, acc in zip(field_ids, accepted, strict=True) if len(acc[0]) > 0]
    if not usable:
        raise RuntimeError("no goal of this scene has a valid start")
    full = [(f, acc) for f, acc in usable if len(acc[0]) >= starts][:goals]
    chosen = full if full else usable[:goals]
    episodes = []
    per_goal = [0] * len(chosen)
    k = 0
    while len(episodes) < wanted:
        g = k % len(chosen)
        f, (pos, d0) = chosen[g]
        i = per_goal[g] % len(pos)
        per_goal[g] += 1
        episodes.append((f, pos[i], float(d0[i])))
        k += 1
    # Goal-major order: every goal's episodes are contiguous.
    order = sorted(range(len(episodes)), key=lambda e: (e % len(chosen), e))
    return [episodes[e] for e in order]
