"""The shortest-path follower solves the val split of the tiny preset."""

import jax
import jax.numpy as jnp
import numpy as np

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
