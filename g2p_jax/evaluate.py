"""Evaluation on a task's fixed episodes (every routine is scored on exactly the same ones)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from g2p_envs.core import AutoReset, Env, EpisodeStats
from g2p_jax.networks import Policy, initial_carry, joint_actions
from g2p_jax.rollout import Rows, env_view, rows_of

# The per-episode scores of a policy's distribution on an env with coordination types.
POLICY_METRICS = ("invalid_mass", "tvd")


def scoring_env(env: Env) -> Env:
    """The env that evaluation steps: ``env`` without its outer :class:`AutoReset` (an episode
    is scored once, on the step that ends it), keeping :class:`EpisodeStats` where it is, so
    the reward structure is applied once, by the wrapper, and its ``return``/``length``
    metrics are scored with the task's own."""
    return env.env if isinstance(env, AutoReset) else env


def make_evaluate(
    env: Env, view: str, network: Policy, split: str = "val",
    deterministic: bool = False, block_size: int | None = None,
):
    """Builds ``evaluate(params, env_params, key) -> dict of f32[num_episodes] metrics``.

    ``env`` is the env as trained (e.g. ``wrap_for_training(task, structure)``; see
    :func:`scoring_env`); it must provide ``num_eval_episodes(split)`` and
    ``reset_eval(index, params, split)``. ``network`` is the policy module, applied with the
    ``params`` given to ``evaluate``. All episodes run in parallel until each has ended (a
    ``while_loop``, so a policy that stops early costs little); each episode's metrics are
    those of the step that ended it. Actions are sampled (habitat's default) unless
    ``deterministic`` (the distribution's mode).

    On an env with coordination types (:attr:`~g2p_envs.core.Env.has_coordination`) each
    episode also scores the policy's distribution, averaged over the episode's steps:
    ``invalid_mass`` (its probability of an uncoordinated joint action) and ``tvd`` (its total
    variation distance from the product of its per-agent marginals; 0 for a policy of
    independent agents).

    ``block_size`` (default: the task's ``eval_block_size``, else all at once) runs the episodes
    in consecutive blocks of that many, one after another (``lax.map``), block ``b`` with key
    ``fold_in(key, b)``. Why: on XLA's CPU backend, batches of a few hundred MJX predator-prey
    episodes inside the episode loop deadlocked in most runs (every thread idle), blocks of 64
    in none.
    """
    env = scoring_env(env)
    num_agents = env.num_agents
    rows = rows_of(network, env)
    policy_metric_names = POLICY_METRICS if env.has_coordination else ()
    if policy_metric_names and not isinstance(env, EpisodeStats):
        raise ValueError("scoring a policy's coordination needs episode lengths: evaluate the "
                         "env as trained (wrap_for_training)")

    def act(params, state, env_params, carry, t, key):
        n = jax.tree.leaves(state)[0].shape[0]
        obs = rows.obs(env_view(env, view, state, env_params))
        start = rows.start(jnp.full((n,), t == 0))
        carry, pi, _ = network.apply(params, obs, carry, start)
        action = pi.mode() if deterministic else pi.sample(seed=key)
        scores = coordination_scores(env, state, env_params, pi, rows) if policy_metric_names \
            else {}
        return rows.env_action(action), carry, scores

    return _episodes_evaluate(env, act, lambda n: initial_carry(network, n, num_agents),
                              policy_metric_names, split, block_size)


def make_evaluate_actor(env: Env, act: Any, split: str = "val", block_size: int | None = None):
    """Builds ``evaluate(env_params, key) -> dict of f32[num_episodes] metrics`` of a policy
    without params or memory on the fixed episodes, as :func:`make_evaluate` scores networks:
    ``act(key, state [B], env_params) -> int32[B, A]`` actions from the (scoring) env's states,
    e.g. :func:`oracle_actor` or :func:`random_actor`."""
    env = scoring_env(env)

    def step_act(params, state, env_params, carry, t, key):
        return act(key, state, env_params), carry, {}

    evaluate = _episodes_evaluate(env, step_act, lambda n: None, (), split, block_size)
    return lambda env_params, key: evaluate(None, env_params, key)


def oracle_actor(env: Env) -> Any:
    """The env's privileged ``oracle_action`` as an actor of :func:`make_evaluate_actor`."""
    if not env.has_oracle:
        raise ValueError(f"{type(env.unwrapped).__name__} has no oracle_action")
    return lambda key, state, env_params: jax.vmap(
        env.oracle_action, in_axes=(0, None))(state, env_params).astype(jnp.int32)


def random_actor(env: Env) -> Any:
    """Uniform random actions, per agent, as an actor of :func:`make_evaluate_actor`."""
    def act(key, state, env_params):
        n = jax.tree.leaves(state)[0].shape[0]
        return jax.random.randint(key, (n, env.num_agents), 0, env.num_actions)

    return act


def coordination_actor(env: Env, weights: Any) -> Any:
    """An actor of :func:`make_evaluate_actor` that draws each state's joint action with
    probability proportional to ``weights(types)``: f32[B, J] non-negative weights from the
    coordination types int32[B, J] of the state's joint actions
    (:meth:`~g2p_envs.core.Env.coordination`; -1 uncoordinated, 0 a valid pair of individual
    actions, > 0 a valid joint action)."""
    if not env.has_coordination:
        raise ValueError(f"{type(env.unwrapped).__name__} declares no coordination types")

    def act(key, state, env_params):
        types = jax.vmap(env.coordination, in_axes=(0, None))(state, env_params)  # [B, J]
        index = jax.random.categorical(key, jnp.log(weights(types)), axis=-1)
        return joint_actions(index, env.num_agents, env.num_actions)

    return act


def random_valid_actor(env: Env) -> Any:
    """Uniform random over the joint actions that are coordinated in each state (valid pairs
    of individual actions and valid joint actions), a :func:`coordination_actor`: what a
    policy that has learnt coordination, and nothing about the goal, does."""
    return coordination_actor(env, lambda types: (types >= 0).astype(jnp.float32))


def _episodes_evaluate(env: Env, act: Any, init_carry: Any, score_names: tuple[str, ...],
                       split: str, block_size: int | None):
    """The episode loop of :func:`make_evaluate` for any ``act(params, state [B], env_params,
    carry, t, key) -> (int32[B, A] actions, carry, {name: f32[B] per-step scores})`` with
    ``init_carry(B)``; the scores of ``score_names`` are averaged over each episode's steps."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    if not env.has_eval_episodes:
        raise ValueError(f"{type(env.unwrapped).__name__} has no fixed evaluation episodes "
                         "(reset_eval, num_eval_episodes) to score a policy on")
    num = env.num_eval_episodes(split)
    block_size = block_size or env.eval_block_size or num
    if block_size < 1:
        raise ValueError(f"block_size must be positive, not {block_size}")
    num_blocks = -(-num // block_size)

    def episodes(params: Any, env_params: Any, index: jax.Array, key: jax.Array):
        n = index.shape[0]
        state, ts = jax.vmap(env.reset_eval, in_axes=(0, None, None))(index, env_params, split)
        carry = init_carry(n)
        finished = jnp.zeros((n,), bool)
        metrics = jax.tree.map(jnp.zeros_like, ts.metrics)
        score_sums = {name: jnp.zeros((n,), jnp.float32) for name in score_names}

        def cond(loop):
            t, _, _, finished, _, _, _ = loop
            return jnp.logical_and(t < env.max_steps + 1, ~finished.all())

        def body(loop):
            t, state, carry, finished, metrics, sums, key = loop
            key, key_act, key_step = jax.random.split(key, 3)
            action, carry, scores = act(params, state, env_params, carry, t, key_act)
            sums = {k: v + jnp.where(finished, 0.0, scores[k]) for k, v in sums.items()}
            state, ts = step(jax.random.split(key_step, n), state, action, env_params)
            new = jnp.logical_and(ts.done, ~finished)
            metrics = jax.tree.map(lambda m, v: jnp.where(new, v, m), metrics, ts.metrics)
            return t + 1, state, carry, jnp.logical_or(finished, ts.done), metrics, sums, key

        loop = (jnp.asarray(0), state, carry, finished, metrics, score_sums, key)
        _, _, _, finished, metrics, sums, _ = jax.lax.while_loop(cond, body, loop)
        out = {**metrics, "finished": finished.astype(jnp.float32)}
        if score_names:
            steps = jnp.maximum(metrics["length"], 1.0)
            out.update({k: v / steps for k, v in sums.items()})
        return out

    def evaluate(params: Any, env_params: Any, key: jax.Array) -> dict[str, jax.Array]:
        if num_blocks == 1:
            return episodes(params, env_params, jnp.arange(num, dtype=jnp.int32), key)
        # The last block is padded with repeats of the last episode, dropped afterwards.
        index = jnp.minimum(jnp.arange(num_blocks * block_size, dtype=jnp.int32), num - 1)
        keys = jax.vmap(lambda b: jax.random.fold_in(key, b))(jnp.arange(num_blocks))
        out = jax.lax.map(lambda a: episodes(params, env_params, *a),
                          (index.reshape(num_blocks, block_size), keys))
        return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:num], out)

    return evaluate


def coordination_scores(env: Env, state: Any, env_params: Any, pi: Any, rows: Rows
                        ) -> dict[str, jax.Array]:
    """Per environment f32[B]: ``invalid_mass``, the probability that the policy ``pi`` (a
    joint policy's, or per-agent ones' product) gives to the uncoordinated joint actions of
    the B states ``state``, and ``tvd``, its total variation distance from the product of its
    own marginals."""
    a, m = env.num_agents, env.num_actions
    coord = jax.vmap(env.coordination, in_axes=(0, None))(state, env_params)  # [B, m ** a]
    if rows.joint:
        probs = pi.flat.probs
        marginals = pi.marginals()  # [B, A, m]
    else:
        marginals = pi.probs.reshape((-1, a, m))
    product = marginals[:, 0]
    for i in range(1, a):
        product = (product[:, :, None] * marginals[:, i][:, None, :]).reshape(
            product.shape[0], -1)
    if not rows.joint:
        probs = product
    invalid = (probs * (coord < 0)).sum(-1)
    tvd = 0.5 * jnp.abs(probs - product).sum(-1)
    return {"invalid_mass": invalid, "tvd": tvd}


def summarize(metrics: dict[str, Any]) -> dict[str, float]:
    """Means over episodes, as Python floats."""
    return {k: float(np.mean(np.asarray(v))) for k, v in metrics.items()}

