"""The shortest-path follower solves the val split of the tiny preset, and the episodes' d0 is
the continuous shortest path (an independent oracle), so SPL is not inflated."""

import jax
import jax.numpy as jnp
import numpy as np
from exact_geodesic import exact_geodesic

from g2p_envs.pointnav import PRESETS, PointNav


def run_oracle(env, params, split, max_steps):
    """Final metrics of every fixed episode of ``split`` under the oracle (dict of f32[E])."""

    def episode(index):
        state, ts = env.reset_eval(index, params, split)

        def body(carry, _):
            state, done, metrics, positions = carry
            action = env.oracle_action(state, params)
            new_state, ts = env.step(jax.random.key(0), state, action, params)
            # Freeze the episode once it ended, so the carried metrics are the final ones.
            keep = lambda old, new: jnp.where(done, old, new)  # noqa: E731
            metrics = jax.tree.map(keep, metrics, ts.metrics)
            state = jax.tree.map(keep, state, new_state)
            return (state, done | ts.done, metrics, positions), state.pos[0]

        init = (state, jnp.array(False), ts.metrics, state.pos[0])
        (state, done, metrics, _), path = jax.lax.scan(body, init, None, length=max_steps)
        return metrics, done, path, state.d0

    indices = jnp.arange(env.num_eval_episodes(split))
    return jax.jit(jax.vmap(episode))(indices)


def test_oracle_succeeds_on_val():
    env = PointNav(PRESETS["test"])
    params = env.default_params
    # Tiny-preset episodes need at most ~100 steps; unfinished ones count as failures.
    metrics, done, path, d0 = run_oracle(env, params, "val", max_steps=200)
    metrics = {k: np.asarray(v) for k, v in metrics.items()}
    assert len(metrics["success"]) == 994
    assert np.mean(np.asarray(done)) >= 0.95
    assert metrics["success"].mean() >= 0.95
    assert metrics["spl"].mean() > 0.7
    # SPL is the hand-computed d0 / max(d0, L) with L the summed step displacements.
    path = np.asarray(path)
    starts = np.asarray(params.val.start)[:, None]
    steps = np.diff(np.concatenate([starts, path], axis=1), axis=1)  # [E, T, 2]
    length = np.linalg.norm(steps, axis=2).sum(axis=1)
    d0 = np.asarray(d0)
    expected = metrics["success"] * d0 / np.maximum(d0, length)
    np.testing.assert_allclose(metrics["spl"], expected, atol=1e-4)
    np.testing.assert_allclose(metrics["path_length"], length, atol=1e-4)
    # d0 is no longer than the path walked plus what is left: the follower stops within the
    # success radius (so it walks less than d0 in many episodes), but with d0 the true shortest
    # path, path + remaining distance >= d0 (with the 8-connected grid distance d0 was 6% long
    # and this failed in most episodes).
    assert np.mean(length + metrics["distance_to_goal"] >= d0 - 1e-4) >= 0.99
    assert 0.97 <= metrics["spl"].mean() <= 1.0


def test_d0_is_the_continuous_shortest_path():
    env = PointNav(PRESETS["test"])
    params = env.default_params
    val = jax.tree.map(np.asarray, params.val)
    nav = np.asarray(params.nav)
    ratios = []
    for field in np.unique(val.field)[::3]:
        idx = np.flatnonzero(val.field == field)
        exact = exact_geodesic(nav[val.scene[idx[0]]], env.cfg.cell_m, val.start[idx],
                               val.goal[idx[0]])
        ratios.append(val.d0[idx] / exact)
    ratios = np.concatenate(ratios)
    assert len(ratios) > 100
    assert ratios.min() >= 1 - 1e-5 and np.median(ratios) <= 1.002 and ratios.max() <= 1.01
