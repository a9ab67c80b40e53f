"""``lax.scan`` rollouts over vmapped environments, with a behaviour policy that mixes a teacher
and a student.

Shapes: B environments, A agents per environment, N = B * A policy rows (agents are folded into
the batch, which is how one policy is shared over agents), T rollout steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import distrax
import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env
from g2p_jax.networks import ActorCritic

# apply(params, obs[N, ...], carry[N, H], start bool[N]) -> (carry, pi, value f32[N])
ApplyFn = Callable[..., tuple[jax.Array, distrax.Categorical, jax.Array]]


class RunnerState(struct.PyTreeNode):
    """The environment side of a training state.

    Attributes:
        env_state: the wrapped env's state, leaves ``[B, ...]``.
        start: bool[B]; the current observation is the first of an episode.
        carry: f32[N, H]; the learner's recurrent state (before seeing the current observation).
        teacher_carry: f32[N, Ht]; the teacher's recurrent state (width 1 when unused).
    """

    env_state: Any
    start: jax.Array
    carry: jax.Array
    teacher_carry: jax.Array


class Transition(NamedTuple):
    """One rollout step, stacked by ``lax.scan`` to leaves ``[T, ...]``.

    obs: dict of the learner's view, ``[T, N, ...]``; start: bool[T, N]; action: int32[T, N];
    log_prob, value, reward: f32[T, N]; done: bool[T, N] (the episode ended with this action);
    target: f32[T, N, num_actions] teacher action probabilities (zeros when no teacher);
    ep_done: bool[T, B]; ep_metrics: dict of f32[T, B] episode metrics (valid where ep_done).
    """

    obs: dict[str, jax.Array]
    start: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    target: jax.Array
    ep_done: jax.Array
    ep_metrics: dict[str, jax.Array]


class Teacher(NamedTuple):
    """A frozen action supervisor.

    ``act(params, env_state [B], carry f32[N, Ht], start bool[N]) -> (carry, probs
    f32[N, num_actions])``; it computes whatever it observes (a view, or the privileged env
    state) itself. ``params`` (its network weights, or None) is passed in by the caller so that
    jitted code takes it as an argument instead of baking it in as a constant.
    """

    act: Callable[[Any, Any, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
    params: Any
    carry_size: int


def fold_agents(x: jax.Array) -> jax.Array:
    """[B, A, ...] -> [B * A, ...]."""
    return x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])


def unfold_agents(x: jax.Array, num_agents: int) -> jax.Array:
    """[B * A, ...] -> [B, A, ...]."""
    return x.reshape((x.shape[0] // num_agents, num_agents) + x.shape[1:])


def batched_view(env: Env, name: str, env_state: Any, env_params: Any) -> dict[str, jax.Array]:
    """The view ``name`` of B states, folded to ``[N, ...]`` leaves."""
    obs = jax.vmap(env.view, in_axes=(None, 0, None))(name, env_state, env_params)
    return jax.tree.map(fold_agents, obs)


def agent_start(start: jax.Array, num_agents: int) -> jax.Array:
    """bool[B] -> bool[N]."""
    return jnp.repeat(start, num_agents)


def policy_teacher(
    env: Env, view: str, apply_fn: ApplyFn, params: Any, carry_size: int
) -> Teacher:
    """A frozen network teacher that reads the ``view`` of the env state. ``act`` takes
    ``(net_params, env_params)`` as its params."""

    def act(params, env_state, carry, start):
        net_params, env_params = params
        obs = batched_view(env, view, env_state, env_params)
        carry, pi, _ = apply_fn(jax.lax.stop_gradient(net_params), obs, carry, start)
        return carry, jax.nn.softmax(pi.logits)

    return Teacher(act, params, carry_size)


def oracle_teacher(env: Env, num_actions: int) -> Teacher:
    """The task's privileged expert (``env.unwrapped.oracle_action``) as one-hot targets.
    ``act`` takes ``(None, env_params)`` as its params."""

    def act(params, env_state, carry, start):
        _, env_params = params
        inner = env.unwrap_state(env_state)
        action = jax.vmap(env.unwrapped.oracle_action, in_axes=(0, None))(inner, env_params)
        return carry, jax.nn.one_hot(fold_agents(action), num_actions)

    return Teacher(act, None, 1)


def init_runner(
    env: Env, env_params: Any, key: jax.Array, num_envs: int, carry_size: int,
    teacher_carry_size: int = 1,
) -> RunnerState:
    keys = jax.random.split(key, num_envs)
    env_state, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)
    n = num_envs * env.num_agents
    return RunnerState(
        env_state=env_state,
        start=jnp.ones((num_envs,), bool),
        carry=jnp.zeros((n, carry_size), jnp.float32),
        teacher_carry=jnp.zeros((n, teacher_carry_size), jnp.float32),
    )


def rollout(
    env: Env,
    env_params: Any,
    view: str,
    apply_fn: ApplyFn,
    params: Any,
    runner: RunnerState,
    key: jax.Array,
    length: int,
    teacher: Teacher | None = None,
    teacher_params: Any = None,
    teacher_prob: jax.Array | float = 0.0,
) -> tuple[RunnerState, Transition]:
    """Collect ``length`` steps from B vmapped envs.

    The learner (``apply_fn``, ``params``) always runs on the ``view`` of the current state, so
    its recurrent state follows its own observations. The behaviour action is the teacher's
    sampled action with probability ``teacher_prob`` (per policy row and step), else the
    learner's: 1 is teacher forcing, 0 student forcing, anything between DAgger. With no teacher
    the learner acts alone (``log_prob``/``value`` then describe on-policy PPO data).
    """
    num_agents = env.num_agents
    num_envs = runner.start.shape[0]
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(runner: RunnerState, key: jax.Array):
        key_act, key_teacher, key_mix, key_step = jax.random.split(key, 4)
        obs = batched_view(env, view, runner.env_state, env_params)
        start = agent_start(runner.start, num_agents)
        carry, pi, value = apply_fn(params, obs, runner.carry, start)
        action = pi.sample(seed=key_act)
        teacher_carry = runner.teacher_carry
        if teacher is None:
            target = jnp.zeros(pi.logits.shape, jnp.float32)
        else:
            teacher_carry, target = teacher.act(
                teacher_params, runner.env_state, teacher_carry, start
            )
            teacher_action = distrax.Categorical(probs=target).sample(seed=key_teacher)
            use_teacher = jax.random.bernoulli(key_mix, teacher_prob, action.shape)
            action = jnp.where(use_teacher, teacher_action, action)
        log_prob = pi.log_prob(action)
        env_state, ts = step(
            jax.random.split(key_step, num_envs),
            runner.env_state,
            unfold_agents(action, num_agents),
            env_params,
        )
        done = agent_start(ts.done, num_agents)
        transition = Transition(
            obs=obs,
            start=start,
            action=action,
            log_prob=log_prob,
            value=value,
            reward=fold_agents(ts.reward),
            done=done,
            target=target,
            ep_done=ts.done,
            ep_metrics=ts.metrics,
        )
        runner = RunnerState(env_state, ts.done, carry, teacher_carry)
        return runner, transition

    return jax.lax.scan(body, runner, jax.random.split(key, length))


def episode_summary(transitions: Transition) -> dict[str, jax.Array]:
    """Sums of episode metrics over the episodes that ended in a rollout, plus their count.

    Returns f32[] scalars ``{"episodes": n, "<metric>_sum": ...}`` so that chunks of updates can
    be added before dividing.
    """
    done = transitions.ep_done.astype(jnp.float32)
    out = {"episodes": done.sum()}
    for name, value in transitions.ep_metrics.items():
        out[f"{name}_sum"] = (value * done).sum()
    return out


def unroll(
    network: ActorCritic, params: Any, obs: dict[str, jax.Array], start: jax.Array,
    carry: jax.Array,
) -> tuple[distrax.Categorical, jax.Array]:
    """Re-run a recurrent policy over a stored sequence (for the loss).

    obs: ``[T, n, ...]``; start: bool[T, n]; carry: f32[n, H] at the sequence's start.
    All T * n observations are encoded in one batch (or in ``network.config.encode_chunks``
    rematerialised chunks, which must divide T * n); only the recurrent core is scanned.
    Returns pi with logits f32[T, n, num_actions] and values f32[T, n].
    """
    steps, n = start.shape
    total, chunks = steps * n, network.config.encode_chunks
    flat = jax.tree.map(lambda x: x.reshape((total,) + x.shape[2:]), obs)

    def encode(params, x):
        return network.apply(params, x, method=ActorCritic.encode)

    if chunks == 1:
        features = encode(params, flat)
    else:
        if total % chunks:
            raise ValueError(f"encode_chunks={chunks} does not divide the {steps} x {n} = "
                             f"{total} frames of the sequence batch")
        split = jax.tree.map(lambda x: x.reshape((chunks, total // chunks) + x.shape[1:]), flat)
        # checkpoint: the backward pass recomputes each chunk's activations when it reaches
        # that chunk, so only one chunk's are alive at a time (a 256x256 SimpleCNN keeps over
        # 1 MB of them per frame, tens of GB for a paper-sized minibatch of 32k frames).
        encode_chunk = jax.checkpoint(encode)
        features = jax.lax.map(lambda x: encode_chunk(params, x), split)
        features = features.reshape((total,) + features.shape[2:])
    features = features.reshape((steps, n) + features.shape[1:])

    def body(carry, inputs):
        x, s = inputs
        carry, pi, value = network.apply(params, x, carry, s, method=ActorCritic.recur)
        return carry, (pi.logits, value)

    _, (logits, values) = jax.lax.scan(body, carry, (features, start))
    return distrax.Categorical(logits=logits), values
