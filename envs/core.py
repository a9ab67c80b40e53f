"""The environment protocol shared by every task: one state, several views.

A task is *dynamics* (``reset``/``step`` on a state) plus *views* (``view(name, state, params)``
turns a state into what one kind of agent sees). Every array that belongs to agents has a leading
``num_agents`` axis, so single- and multi-agent tasks share one code path.

Semantics follow gymnax: methods are pure, the PRNG key is always an argument (never stored in the
state) and nothing jits itself; callers ``jit``/``vmap``. Static, shape-deciding settings live on
the env object as plain Python fields; everything that may vary (and could be vmapped over) is a
leaf of the task's ``params`` pytree.

Rewards: an env never decides which reward structure is used. It reports the three
:class:`RewardParts` of the paper's eq. 1 and a :class:`RewardStructure` (terminal or shaped, with
the paper's constants from appendix table A.1, defined next to each task) turns them into the
scalar reward. :class:`EpisodeStats` applies the structure and accumulates episode statistics;
:class:`AutoReset` restarts finished episodes and keeps the final state visible.

:class:`Env` declares every hook the library calls (fixed evaluation episodes and the task's
oracle are optional, flagged by ``has_eval_episodes`` / ``has_oracle``);
:func:`g2p_envs.testing.check_env` checks a task against these contracts.
"""

from __future__ import annotations

from typing import Any, Generic, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

State = TypeVar("State")
Params = TypeVar("Params")
Obs = dict[str, jax.Array]


class RewardParts(NamedTuple):
    """The paper's eq. 1 decomposition, per agent.

    Attributes:
        success: f32[num_agents]; 1.0 on the step on which the task is solved, else 0.0.
        progress: f32[num_agents]; the goal-dependent shaping term in reward units
            (PointNav: d_{t-1} - d_t in metres of geodesic distance).
        indep: f32[num_agents]; the goal-independent term in reward units (PointNav: -0.01).
        terms: None, or named parts of ``indep`` (each f32[num_agents], included in it) that a
            reward structure may leave out (:attr:`RewardStructure.drop`; FurnMove's
            ``"failed_action"``). The same names on every step of a task.
    """

    success: jax.Array
    progress: jax.Array
    indep: jax.Array
    terms: dict[str, jax.Array] | None = None

    @classmethod
    def zeros(cls, num_agents: int, terms: tuple[str, ...] | None = None) -> RewardParts:
        """All parts zero (``terms``: the names of the task's named terms, if any)."""
        z = jnp.zeros((num_agents,), jnp.float32)
        return cls(z, z, z, None if terms is None else {name: z for name in terms})


class TimeStep(struct.PyTreeNode):
    """What ``reset``/``step`` report besides the new state.

    Attributes:
        reward_parts: :class:`RewardParts`, each f32[num_agents].
        terminated: bool[]; the episode ended by the task's rules (success, STOP, ...).
        truncated: bool[]; the episode hit its time limit without terminating.
        time_frac: f32[]; t / T after this step (t steps taken, T the step limit); the terminal
            structure's success reward decays with it.
        metrics: dict of f32[] task metrics of the episode; valid on the step with
            ``terminated | truncated`` (e.g. PointNav: success, spl, distance_to_goal).
        reward: f32[num_agents]; filled in by :class:`EpisodeStats` from a reward structure,
            zeros from a bare env.
        final_state: the state reached by this step before any auto-reset (``None`` from a bare
            env). Filled in by :class:`AutoReset`, so the final observation of a finished episode
            is ``env.view(name, ts.final_state, params)``.
    """

    reward_parts: RewardParts
    terminated: jax.Array
    truncated: jax.Array
    time_frac: jax.Array
    metrics: dict[str, jax.Array]
    reward: jax.Array
    final_state: Any = None

    @property
    def done(self) -> jax.Array:
        """bool[]: the episode ended on this step (terminated or truncated)."""
        return jnp.logical_or(self.terminated, self.truncated)


def eval_episode_key(seed: int, index: jax.Array, split: str = "val") -> jax.Array:
    """The key that draws fixed evaluation episode ``index`` of ``split`` ("val" or "test")
    for tasks whose episodes are seeded draws of ``reset``: ``fold_in(PRNGKey(seed + k),
    index)`` with k = 0 for val, 1 for test."""
    offset = {"val": 0, "test": 1}[split]
    return jax.random.fold_in(jax.random.PRNGKey(seed + offset), index)


class RewardStructure(struct.PyTreeNode):
    """Turns :class:`RewardParts` into a reward (the paper's eqs. 1-3).

    ``reward = success_reward * (1 - alpha * t/T) * success + progress_weight * progress
    + indep_weight * indep``.

    Attributes:
        success_reward: r_success (PointNav: 10).
        alpha: decay of the success reward with the time taken (PointNav terminal: 0.9).
        progress_weight: 1.0 for shaped structures, 0.0 for terminal ones.
        indep_weight: weight on the goal-independent term (PointNav: 1 shaped, 0 terminal).
        drop: names of :attr:`RewardParts.terms` left out of the goal-independent term (static;
            e.g. FurnMove's appendix variant without the failed-action penalty).
        name: the structure's name, e.g. ``"terminal"`` or ``"shaped"`` (static).
    """

    success_reward: float = 1.0
    alpha: float = 0.0
    progress_weight: float = 0.0
    indep_weight: float = 0.0
    drop: tuple[str, ...] = struct.field(pytree_node=False, default=())
    name: str = struct.field(pytree_node=False, default="terminal")

    def __call__(self, ts: TimeStep) -> jax.Array:
        """Reward f32[num_agents] for one time step."""
        parts = ts.reward_parts
        success = self.success_reward * (1.0 - self.alpha * ts.time_frac) * parts.success
        indep = parts.indep
        if self.drop:
            terms = parts.terms or {}
            missing = [name for name in self.drop if name not in terms]
            if missing:
                raise ValueError(f"reward structure {self.name!r} drops {missing}, which the "
                                 f"task does not report (its terms: {sorted(terms)})")
            indep = indep - sum(terms[name] for name in self.drop)
        return success + self.progress_weight * parts.progress + self.indep_weight * indep


class Env(Generic[State, Params]):
    """Base class of every task: the hooks the library calls, each with its contract.

    Static fields (plain Python values on the env object, never traced):
        num_agents: int >= 1; size of the leading agent axis of actions, rewards and views.
        num_actions: int >= 1; discrete actions per agent, ``0 .. num_actions - 1``.
        view_names: tuple of str; the names accepted by :meth:`view`.
        max_steps: int >= 1; the episode step limit T (``time_frac = t / T``).
        eval_block_size: *optional*, int or None (default None); evaluation runs the fixed
            episodes in consecutive blocks of this many instead of all at once.

    Required methods: :attr:`default_params`, :meth:`reset`, :meth:`step`, :meth:`view`
    (:meth:`observation_spec` has a default computed from ``reset`` and ``view``).

    Optional hooks, each with a ``has_*`` flag that callers test before use:

    - fixed evaluation episodes, :meth:`reset_eval` and :meth:`num_eval_episodes`
      (:attr:`has_eval_episodes`);
    - the task's privileged expert, :meth:`oracle_action` (:attr:`has_oracle`);
    - the coordination type of every joint action, :meth:`coordination`
      (:attr:`has_coordination`).

    A task without an optional hook simply does not define it: the flag is then False (it
    checks whether the class overrides the base method) and calling the base method raises
    ``NotImplementedError`` naming the task. A task that defines the method but cannot serve
    it (say, an oracle only some configs have) sets the flag to False itself.

    Every method is pure and jittable, takes the PRNG key as an argument (never stored in the
    state) and jits nothing itself. :func:`g2p_envs.testing.check_env` checks these contracts.
    """

    num_agents: int = 1
    num_actions: int = 1
    view_names: tuple[str, ...] = ()
    max_steps: int = 1
    eval_block_size: int | None = None

    @property
    def default_params(self) -> Params:
        """The task's params pytree (static settings stay on the env object)."""
        raise NotImplementedError

    def reset(self, key: jax.Array, params: Params) -> tuple[State, TimeStep]:
        """Start an episode drawn with ``key``.

        Returns the state and a TimeStep with zero ``reward_parts``, not done, ``time_frac``
        0 and the same ``metrics`` keys that :meth:`step` reports.
        """
        raise NotImplementedError

    def step(
        self, key: jax.Array, state: State, action: jax.Array, params: Params
    ) -> tuple[State, TimeStep]:
        """Advance one step.

        Args:
            key: the step's randomness (the same key gives the same result).
            state: a state from :meth:`reset`, :meth:`reset_eval` or :meth:`step`.
            action: int32[num_agents], each in ``[0, num_actions)``.

        Returns:
            The new state (same pytree structure, shapes and dtypes as ``state``) and its
            TimeStep: ``reward_parts`` f32[num_agents] each, ``terminated``/``truncated``
            bool[], ``time_frac`` f32[] in [0, 1], ``metrics`` f32[] each.
        """
        raise NotImplementedError

    def view(self, name: str, state: State, params: Params) -> Obs:
        """Observation of ``state`` for one kind of agent: a dict of arrays shaped
        ``[num_agents, ...]``. Raises ``ValueError`` for an unknown name."""
        raise NotImplementedError

    def observation_spec(self, name: str, params: Params) -> dict[str, jax.ShapeDtypeStruct]:
        """Shapes and dtypes of ``view(name, ...)``, computed without running it."""
        state, _ = jax.eval_shape(self.reset, jax.random.key(0), params)
        return jax.eval_shape(lambda s: self.view(name, s, params), state)

    # ------------------------------------------------------------ optional: fixed episodes
    def reset_eval(
        self, index: jax.Array, params: Params, split: str = "val"
    ) -> tuple[State, TimeStep]:
        """*Optional.* Fixed evaluation episode ``index`` of ``split``.

        Args:
            index: int32[] in ``[0, num_eval_episodes(split))``; may be traced (callers vmap
                over it).
            split: static name of the split (e.g. "val", "test").

        Returns:
            Like :meth:`reset` (same state structure), and the same ``index`` always gives
            the same state: every routine is scored on exactly the same episodes.
        """
        raise NotImplementedError(f"{type(self).__name__} has no fixed evaluation episodes")

    def num_eval_episodes(self, split: str = "val") -> int:
        """*Optional* (with :meth:`reset_eval`). Number of fixed episodes of ``split``."""
        raise NotImplementedError(f"{type(self).__name__} has no fixed evaluation episodes")

    @property
    def has_eval_episodes(self) -> bool:
        """Whether :meth:`reset_eval` and :meth:`num_eval_episodes` are provided."""
        return _overrides(self, "reset_eval") and _overrides(self, "num_eval_episodes")

    # ------------------------------------------------------------ optional: expert
    def oracle_action(self, state: State, params: Params) -> jax.Array:
        """*Optional.* The task's privileged expert: int32[num_agents] in ``[0, num_actions)``
        for ``state`` (it may read anything in the state, unlike a policy)."""
        raise NotImplementedError(f"{type(self).__name__} has no oracle (has_oracle is False)")

    @property
    def has_oracle(self) -> bool:
        """Whether :meth:`oracle_action` is provided."""
        return _overrides(self, "oracle_action")

    # ------------------------------------------------------------ optional: coordination
    def coordination(self, state: State, params: Params) -> jax.Array:
        """*Optional.* For tasks whose agents must coordinate: the coordination type of every
        joint action in ``state``, int32[num_actions ** num_agents] (joint index with agent 0
        most significant, as :func:`g2p_jax.networks.joint_index`): -1 for an uncoordinated
        pair (it fails), 0 for a valid pair of individual actions, > 0 for a valid joint
        action. Evaluation scores a policy's probability mass on uncoordinated actions from it,
        and coordination losses (CORDIAL) read it."""
        raise NotImplementedError(f"{type(self).__name__} declares no coordination types")

    @property
    def has_coordination(self) -> bool:
        """Whether :meth:`coordination` is provided."""
        return _overrides(self, "coordination")

    # ------------------------------------------------------------ helpers
    def check_view_name(self, name: str) -> None:
        """Raises ``ValueError`` unless ``name`` is one of :attr:`view_names`."""
        if name not in self.view_names:
            raise ValueError(
                f"{type(self).__name__} has no view {name!r}; views are {self.view_names}"
            )

    @property
    def unwrapped(self) -> Env:
        return self

    def unwrap_state(self, state: Any) -> Any:
        """The state of :attr:`unwrapped` inside a (possibly wrapped) state."""
        return state


def _overrides(env: Env, name: str) -> bool:
    """Whether ``type(env)`` defines ``name`` itself rather than inheriting :class:`Env`'s."""
    return getattr(type(env), name) is not getattr(Env, name)


class Wrapper(Env[State, Params]):
    """Forwards every declared hook to ``env``; wrapper states hold the inner state as
    ``env_state`` (a wrapper without state of its own overrides :meth:`inner_state`).

    ``reset_eval`` is not forwarded by default (a wrapper with state of its own must wrap the
    inner one); a wrapper provides it by overriding it, as :class:`EpisodeStats` and
    :class:`AutoReset` do.
    """

    def __init__(self, env: Env):
        self.env = env
        self.num_agents = env.num_agents
        self.num_actions = env.num_actions
        self.view_names = env.view_names
        self.max_steps = env.max_steps
        self.eval_block_size = env.eval_block_size

    def inner_state(self, state: Any) -> Any:
        """The state of :attr:`env` inside this wrapper's ``state``."""
        return state.env_state

    @property
    def default_params(self) -> Params:
        return self.env.default_params

    def view(self, name: str, state: Any, params: Params) -> Obs:
        return self.env.view(name, self.inner_state(state), params)

    def observation_spec(self, name: str, params: Params) -> dict[str, jax.ShapeDtypeStruct]:
        return self.env.observation_spec(name, params)

    def reset_eval(
        self, index: jax.Array, params: Params, split: str = "val"
    ) -> tuple[Any, TimeStep]:
        raise NotImplementedError(f"{type(self).__name__} does not wrap reset_eval")

    def num_eval_episodes(self, split: str = "val") -> int:
        return self.env.num_eval_episodes(split)

    @property
    def has_eval_episodes(self) -> bool:
        return self.env.has_eval_episodes and type(self).reset_eval is not Wrapper.reset_eval

    def oracle_action(self, state: Any, params: Params) -> jax.Array:
        return self.env.oracle_action(self.inner_state(state), params)

    @property
    def has_oracle(self) -> bool:
        return self.env.has_oracle

    def coordination(self, state: Any, params: Params) -> jax.Array:
        return self.env.coordination(self.inner_state(state), params)

    @property
    def has_coordination(self) -> bool:
        return self.env.has_coordination

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    def unwrap_state(self, state: Any) -> Any:
        return self.env.unwrap_state(self.inner_state(state))

    def __getattr__(self, name: str) -> Any:
        # The declared hooks above are forwarded explicitly; this keeps a task's own helpers
        # (its config, scripted initial states, ...) reachable through wrappers.
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


class EpisodeStatsState(struct.PyTreeNode):
    env_state: Any  # the inner env's state
    episode_return: jax.Array  # f32[num_agents], under the wrapper's reward structure
    episode_length: jax.Array  # int32[]


class EpisodeStats(Wrapper):
    """Applies a reward structure and tracks the return and length of the running episode.

    ``ts.reward`` becomes ``structure(ts)`` (f32[num_agents]) and ``ts.metrics`` gains, all f32[]
    and running values of the episode so far (final on the step that ends it):

    - ``"return"``: mean over agents of the episode's summed reward;
    - ``"team_return"``: sum over agents of the episode's summed reward;
    - ``"length"``: steps taken.

    :meth:`reset_eval` starts a fixed evaluation episode exactly like :meth:`reset` starts a
    random one, so evaluation runs on the wrapped env with the structure applied once.
    """

    def __init__(self, env: Env, structure: RewardStructure):
        super().__init__(env)
        self.structure = structure

    def _start(self, env_state: Any, ts: TimeStep) -> tuple[EpisodeStatsState, TimeStep]:
        state = EpisodeStatsState(
            env_state, jnp.zeros((self.num_agents,), jnp.float32), jnp.zeros((), jnp.int32)
        )
        zero = jnp.zeros((), jnp.float32)
        # The same keys as step's, so metrics keep one pytree structure over an episode.
        metrics = {**ts.metrics, "return": zero, "team_return": zero, "length": zero}
        return state, ts.replace(reward=self.structure(ts), metrics=metrics)

    def reset(self, key: jax.Array, params: Any) -> tuple[EpisodeStatsState, TimeStep]:
        return self._start(*self.env.reset(key, params))

    def reset_eval(
        self, index: jax.Array, params: Any, split: str = "val"
    ) -> tuple[EpisodeStatsState, TimeStep]:
        return self._start(*self.env.reset_eval(index, params, split))

    def step(
        self, key: jax.Array, state: EpisodeStatsState, action: jax.Array, params: Any
    ) -> tuple[EpisodeStatsState, TimeStep]:
        env_state, ts = self.env.step(key, state.env_state, action, params)
        reward = self.structure(ts)
        episode_return = state.episode_return + reward
        episode_length = state.episode_length + 1
        metrics = {
            **ts.metrics,
            "return": jnp.mean(episode_return),
            "team_return": jnp.sum(episode_return),
            "length": episode_length.astype(jnp.float32),
        }
        new_state = EpisodeStatsState(env_state, episode_return, episode_length)
        return new_state, ts.replace(reward=reward, metrics=metrics)


class AutoReset(Wrapper):
    """Starts a new episode on the step after one ends, inside the same ``step`` call.

    The returned state is the fresh episode's state when ``ts.done``; the TimeStep still
    describes the finished episode (its rewards, ``metrics`` and ``final_state``), so the final
    observation is ``env.view(name, ts.final_state, params)`` and the first observation of the
    next episode is ``env.view(name, state, params)``.

    :meth:`reset_eval` starts a fixed episode; a later reset (after it ends) is a random one,
    so evaluation reads each episode's metrics on the step that ends it.
    """

    @staticmethod
    def split_key(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(key of the inner step, key of the reset that may follow it) for ``step(key, ...)``."""
        key_step, key_reset = jax.random.split(key)
        return key_step, key_reset

    def reset(self, key: jax.Array, params: Any) -> tuple[Any, TimeStep]:
        state, ts = self.env.reset(key, params)
        return state, ts.replace(final_state=state)

    def reset_eval(self, index: jax.Array, params: Any, split: str = "val") -> tuple[Any, TimeStep]:
        state, ts = self.env.reset_eval(index, params, split)
        return state, ts.replace(final_state=state)

    def step(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[Any, TimeStep]:
        key_step, key_reset = self.split_key(key)
        stepped, ts = self.env.step(key_step, state, action, params)
        fresh, _ = self.env.reset(key_reset, params)
        done = ts.done
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), fresh, stepped)
        return next_state, ts.replace(final_state=stepped)

    def inner_state(self, state: Any) -> Any:
        # AutoReset adds no state of its own.
        return state


def wrap_for_training(env: Env, structure: RewardStructure) -> Env:
    """The standard stack for learners: rewards and episode statistics, then auto-reset."""
    return AutoReset(EpisodeStats(env, structure))
