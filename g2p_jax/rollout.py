"""``lax.scan`` rollouts over vmapped environments, with a behaviour policy that mixes a teacher
and a student.

Shapes: B environments, A agents per environment, T rollout steps, R policy rows (:class:`Rows`):
R = B * A for a per-agent policy (agents are folded into the batch, which is how one policy is
shared over agents), R = B for a joint policy over all agents' actions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import distrax
import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env
from g2p_jax.networks import Carry, JointCategorical, Policy, flat_distribution, joint_index
from g2p_jax.networks import initial_carry as initial_carry_of

# apply(params, obs rows, carry, start rows) -> (carry, pi: a distrax distribution, value)
ApplyFn = Callable[..., tuple[Carry, distrax.Distribution, jax.Array]]


class RunnerState(struct.PyTreeNode):
    """The environment side of a training state.

    Attributes:
        env_state: the wrapped env's state, leaves ``[B, ...]``.
        start: bool[B]; the current observation is the first of an episode.
        carry: the learner's recurrent state (before seeing the current observation), a pytree
            with leaves ``[R, ...]`` (R policy rows, see :class:`Rows`).
        teacher_carry: the teacher's recurrent state, likewise (a placeholder when unused).
    """

    env_state: Any
    start: jax.Array
    carry: Carry
    teacher_carry: Carry


class Transition(NamedTuple):
    """One rollout step, stacked by ``lax.scan`` to leaves ``[T, ...]``; R policy rows.

    obs: dict of the learner's view, ``[T, R, ...]``; start: bool[T, R]; action: int32[T, R]
    (a per-agent policy) or int32[T, R, A] (a joint one); log_prob: f32[T, R]; value, reward,
    done: f32/f32/bool ``[T, R]`` per agent, or ``[T, R, A]`` for a joint policy (its critic
    is per agent; done: the episode ended with this action); target: f32[T, R, M] the
    teacher's action probabilities (M actions, or the ``n ** A`` joint actions; zeros when no
    teacher); ep_done: bool[T, B]; ep_metrics: dict of f32[T, B] episode metrics (valid where
    ep_done); coord: None, or int8[T, R, n ** A] the env's coordination type of every joint
    action at each step (:meth:`g2p_envs.core.Env.coordination`; joint policies only).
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
    coord: jax.Array | None = None


class Rows(NamedTuple):
    """How a policy's batch rows lay over B environments of A agents: one row per
    (environment, agent) for a per-agent policy (agents folded into the batch: parameter
    sharing), one row per environment for a joint policy (its leaves keep the agent axis)."""

    num_agents: int
    joint: bool = False

    def obs(self, tree: Any) -> Any:
        """Leaves ``[B, A, ...]`` -> ``[R, ...]``."""
        return tree if self.joint else jax.tree.map(fold_agents, tree)

    def start(self, start: jax.Array) -> jax.Array:
        """bool[B] -> bool[R]."""
        return start if self.joint else jnp.repeat(start, self.num_agents)

    def env_action(self, action: jax.Array) -> jax.Array:
        """Row actions int32[R] (per agent) or int32[R, A] (joint) -> int32[B, A]."""
        return action if self.joint else unfold_agents(action, self.num_agents)

    def per_agent(self, x: jax.Array) -> jax.Array:
        """Per-agent values ``[B, A]`` (rewards) -> ``[R]`` or ``[R, A]``."""
        return x if self.joint else fold_agents(x)

    def done(self, done: jax.Array) -> jax.Array:
        """bool[B] -> bool[R] (per agent) or bool[R, A] (joint), the shape of rewards."""
        if self.joint:
            return jnp.broadcast_to(done[:, None], done.shape + (self.num_agents,))
        return jnp.repeat(done, self.num_agents)


def rows_of(network: Any, env: Env) -> Rows:
    """The :class:`Rows` of a policy module (``network.joint``) on ``env``."""
    return Rows(env.num_agents, bool(getattr(network, "joint", False)))


class Teacher(NamedTuple):
    """A frozen action supervisor.

    ``act(params, env_state [B], carry, start bool[R]) -> (carry, pi)``, ``pi`` a distrax
    distribution over the student's action space with the student's rows (:class:`Rows`): a
    joint teacher teaches a joint student. It computes whatever it observes (a view, or the
    privileged env state) itself. ``params`` (its network weights, or None) is passed in by
    the caller so that jitted code takes it as an argument instead of baking it in as a
    constant. ``initial_carry(num_envs, num_agents)`` is its zero recurrent state.
    """

    act: Callable[[Any, Any, Carry, jax.Array], tuple[Carry, distrax.Distribution]]
    params: Any
    initial_carry: Callable[[int, int], Carry]
    joint: bool = False


def fold_agents(x: jax.Array) -> jax.Array:
    """[B, A, ...] -> [B * A, ...]."""
    return x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])


def unfold_agents(x: jax.Array, num_agents: int) -> jax.Array:
    """[B * A, ...] -> [B, A, ...]."""
    return x.reshape((x.shape[0] // num_agents, num_agents) + x.shape[1:])


def env_view(env: Env, name: str, env_state: Any, env_params: Any) -> dict[str, jax.Array]:
    """The view ``name`` of B states, leaves ``[B, A, ...]``."""
    return jax.vmap(env.view, in_axes=(None, 0, None))(name, env_state, env_params)


def policy_teacher(env: Env, view: str, network: Any, params: Any) -> Teacher:
    """A frozen policy module (``network``, e.g. a loaded grid expert) as a teacher that reads
    the ``view`` of the env state. ``act`` takes ``(net_params, env_params)`` as its params."""
    rows = rows_of(network, env)

    def act(params, env_state, carry, start):
        net_params, env_params = params
        obs = rows.obs(env_view(env, view, env_state, env_params))
        carry, pi, _ = network.apply(jax.lax.stop_gradient(net_params), obs, carry, start)
        return carry, pi

    def initial_carry(num_envs: int, num_agents: int) -> Carry:
        return initial_carry_of(network, num_envs, num_agents)

    return Teacher(act, params, initial_carry, rows.joint)


def oracle_teacher(env: Env, *, joint: bool = False) -> Teacher:
    """The task's privileged expert (``env.oracle_action``, int32[A] per state) as a
    deterministic teacher: per agent, or (``joint``) one joint action per environment.
    ``act`` takes ``(None, env_params)`` as its params."""
    if not env.has_oracle:
        raise ValueError(f"{type(env.unwrapped).__name__} has no oracle_action to teach with")
    n, a = env.num_actions, env.num_agents

    def act(params, env_state, carry, start):
        _, env_params = params
        action = jax.vmap(env.oracle_action, in_axes=(0, None))(env_state, env_params)
        if joint:
            one_hot = jax.nn.one_hot(joint_index(action, n), n**a)
            return carry, JointCategorical(a, n, probs=one_hot)
        return carry, distrax.Categorical(probs=jax.nn.one_hot(fold_agents(action), n))

    def initial_carry(num_envs: int, num_agents: int) -> Carry:
        return jnp.zeros((num_envs if joint else num_envs * num_agents, 1), jnp.float32)

    return Teacher(act, None, initial_carry, joint)


def init_runner(
    env: Env, env_params: Any, key: jax.Array, num_envs: int, carry: Carry,
    teacher_carry: Carry | None = None,
) -> RunnerState:
    """B = ``num_envs`` fresh episodes with the given initial carries (leaves ``[R, ...]``;
    ``teacher_carry`` None: a placeholder f32[R, 1])."""
    keys = jax.random.split(key, num_envs)
    env_state, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)
    if teacher_carry is None:
        rows = jax.tree.leaves(carry)[0].shape[0]
        teacher_carry = jnp.zeros((rows, 1), jnp.float32)
    return RunnerState(env_state=env_state, start=jnp.ones((num_envs,), bool), carry=carry,
                       teacher_carry=teacher_carry)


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
    rows: Rows | None = None,
    coordination: bool = False,
) -> tuple[RunnerState, Transition]:
    """Collect ``length`` steps from B vmapped envs.

    The learner (``apply_fn``, ``params``; its batch laid out as ``rows``, default one row per
    agent) always runs on the ``view`` of the current state, so its recurrent state follows
    its own observations. The behaviour action is the teacher's sampled action with
    probability ``teacher_prob`` (per row and step: a joint teacher's whole joint action),
    else the learner's: 1 is teacher forcing, 0 student forcing, anything between DAgger. With
    no teacher the learner acts alone (``log_prob``/``value`` then describe on-policy PPO data).
    ``coordination``: record the env's coordination types of every joint action
    (``Transition.coord``; a joint policy on an env with ``has_coordination``).
    """
    rows = rows or Rows(env.num_agents)
    if coordination and not (rows.joint and env.has_coordination):
        raise ValueError("coordination types are recorded for a joint policy on an env that "
                         "declares them (has_coordination)")
    if teacher is not None and teacher.joint != rows.joint:
        raise ValueError("a joint teacher teaches a joint student, a per-agent one a per-agent "
                         f"student; got teacher joint={teacher.joint}, student joint={rows.joint}")
    num_envs = runner.start.shape[0]
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(runner: RunnerState, key: jax.Array):
        key_act, key_teacher, key_mix, key_step = jax.random.split(key, 4)
        obs = rows.obs(env_view(env, view, runner.env_state, env_params))
        start = rows.start(runner.start)
        carry, pi, value = apply_fn(params, obs, runner.carry, start)
        action = pi.sample(seed=key_act)
        teacher_carry = runner.teacher_carry
        flat = flat_distribution(pi)
        if teacher is None:
            target = jnp.zeros(flat.logits.shape, jnp.float32)
        else:
            teacher_carry, teacher_pi = teacher.act(
                teacher_params, runner.env_state, teacher_carry, start
            )
            target = flat_distribution(teacher_pi).probs
            # Sampled from the stored targets, so behaviour and loss see one distribution.
            if rows.joint:
                teacher_pi = JointCategorical(rows.num_agents, teacher_pi.num_actions,
                                              probs=target)
            else:
                teacher_pi = distrax.Categorical(probs=target)
            teacher_action = teacher_pi.sample(seed=key_teacher)
            use_teacher = jax.random.bernoulli(key_mix, teacher_prob, start.shape)
            if rows.joint:
                use_teacher = use_teacher[:, None]
            action = jnp.where(use_teacher, teacher_action, action)
        log_prob = pi.log_prob(action)
        coord = None
        if coordination:
            coord = jax.vmap(env.coordination, in_axes=(0, None))(
                runner.env_state, env_params).astype(jnp.int8)
        env_state, ts = step(
            jax.random.split(key_step, num_envs),
            runner.env_state,
            rows.env_action(action),
            env_params,
        )
        transition = Transition(
            obs=obs,
            start=start,
            action=action,
            log_prob=log_prob,
            value=value,
            reward=rows.per_agent(ts.reward),
            done=rows.done(ts.done),
            target=target,
            ep_done=ts.done,
            ep_metrics=ts.metrics,
            coord=coord,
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
    network: Policy, params: Any, obs: dict[str, jax.Array], start: jax.Array, carry: Carry,
) -> tuple[distrax.Distribution, jax.Array]:
    """Re-run a recurrent policy over a stored sequence (for the loss).

    obs: ``[T, n, ...]``; start: bool[T, n]; carry: leaves ``[n, ...]`` at the sequence's
    start (n rows). All T * n observations are encoded in one batch (or in
    ``network.config.encode_chunks`` rematerialised chunks, which must divide T * n); only the
    recurrent core is scanned. Returns the policy's distribution with batch ``[T, n]`` and its
    values ``[T, n]`` (``[T, n, A]`` for a joint policy's per-agent critic).
    """
    steps, n = start.shape
    total, chunks = steps * n, network.config.encode_chunks
    flat = jax.tree.map(lambda x: x.reshape((total,) + x.shape[2:]), obs)

    def encode(params, x):
        return network.apply(params, x, method=type(network).encode)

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
        carry, pi, value = network.apply(params, x, carry, s, method=type(network).recur)
        return carry, (pi, value)

    _, (pi, values) = jax.lax.scan(body, carry, (features, start))
    if isinstance(pi, distrax.Categorical):
        # Rebuilt from its (already normalised) logits: a second log-softmax, which moves
        # about one value in eight by an ulp; the per-agent losses have always read it so,
        # and every committed run's numbers depend on it.
        pi = distrax.Categorical(logits=pi.logits)
    return pi, values
