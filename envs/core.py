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
    """

    success: jax.Array
    progress: jax.Array
    indep: jax.Array

    @classmethod
    def zeros(cls, num_agents: int) -> RewardParts:
        z = jnp.zeros((num_agents,), jnp.float32)
        return cls(z, z, z)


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


class RewardStructure(struct.PyTreeNode):
    """Turns :class:`RewardParts` into a reward (the paper's eqs. 1-3).

    ``reward = success_reward * (1 - alpha * t/T) * success + progress_weight * progress
    + indep_weight * indep``.

    Attributes:
        success_reward: r_success (PointNav: 10).
        alpha: decay of the success reward with the time taken (PointNav terminal: 0.9).
        progress_weight: 1.0 for shaped structures, 0.0 for terminal ones.
        indep_weight: weight on the goal-independent term (PointNav: 1 shaped, 0 terminal).
        name: ``"terminal"`` or ``"shaped"`` (static).
    """

    success_reward: float = 1.0
    alpha: float = 0.0
    progress_weight: float = 0.0
    indep_weight: float = 0.0
    name: str = struct.field(pytree_node=False, default="terminal")

    def __call__(self, ts: TimeStep) -> jax.Array:
        """Reward f32[num_agents] for one time step."""
        parts = ts.reward_parts
        success = self.success_reward * (1.0 - self.alpha * ts.time_frac) * parts.success
        return success + self.progress_weight * parts.progress + self.indep_weight * parts.indep


class Env(Generic[State, Params]):
    """Base class of every task. Subclasses set the class/instance fields and the four methods.

    Fields (static Python values, never traced):
        num_agents: size of the leading agent axis of actions, rewards and observations.
        num_actions: number of discrete actions per agent.
        view_names: the names accepted by :meth:`view`.
        max_steps: the episode step limit T (time_frac = t / T).
    """

    num_agents: int = 1
    num_actions: int = 1
    view_names: tuple[str, ...] = ()
    max_steps: int = 1

    @property
    def default_params(self) -> Params:
        raise NotImplementedError

    def reset(self, key: jax.Array, params: Params) -> tuple[State, TimeStep]:
        """Start an episode. Returns the state and a TimeStep with zero rewards, not done."""
        raise NotImplementedError

    def step(
        self, key: jax.Array, state: State, action: jax.Array, params: Params
    ) -> tuple[State, TimeStep]:
        """Advance one step. ``action``: int32[num_agents]."""
        raise NotImplementedError

    def view(self, name: str, state: State, params: Params) -> Obs:
        """Observation of ``state`` for one kind of agent: a dict of arrays shaped
        ``[num_agents, ...]``. Raises ``ValueError`` for an unknown name."""
        raise NotImplementedError

    def observation_spec(self, name: str, params: Params) -> dict[str, jax.ShapeDtypeStruct]:
        """Shapes and dtypes of ``view(name, ...)``, computed without running it."""
        state, _ = jax.eval_shape(self.reset, jax.random.key(0), params)
        return jax.eval_shape(lambda s: self.view(name, s, params), state)

    def check_view_name(self, name: str) -> None:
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


class Wrapper(Env[State, Params]):
    """Delegates everything to ``env``; wrapper states hold the inner state as ``env_state``."""

    def __init__(self, env: Env):
        self.env = env
        self.num_agents = env.num_agents
        self.num_actions = env.num_actions
        self.view_names = env.view_names
        self.max_steps = env.max_steps

    @property
    def default_params(self) -> Params:
        return self.env.default_params

    def view(self, name: str, state: Any, params: Params) -> Obs:
        return self.env.view(name, state.env_state, params)

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    def unwrap_state(self, state: Any) -> Any:
        return self.env.unwrap_state(state.env_state)

    def __getattr__(self, name: str) -> Any:
        # Task-specific helpers (e.g. evaluation episodes) stay reachable through wrappers.
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


class EpisodeStatsState(struct.PyTreeNode):
    env_state: Any
    episode_return: jax.Array  # f32[num_agents], under the wrapper's reward structure
    episode_length: jax.Array  # int32[]


class EpisodeStats(Wrapper):
    """Applies a reward structure and tracks the return and length of the running episode.

    ``ts.reward`` becomes ``structure(ts)``; on the step that ends an episode ``ts.metrics`` gains
    ``"return"`` (mean over agents of the episode's summed reward) and ``"length"`` (steps).
    """

    def __init__(self, env: Env, structure: RewardStructure):
        super().__init__(env)
        self.structure = structure

    def reset(self, key: jax.Array, params: Any) -> tuple[EpisodeStatsState, TimeStep]:
        env_state, ts = self.env.reset(key, params)
        state = EpisodeStatsState(
            env_state, jnp.zeros((self.num_agents,), jnp.float32), jnp.zeros((), jnp.int32)
        )
        zero = jnp.zeros((), jnp.float32)
        metrics = {**ts.metrics, "return": zero, "length": zero}
        return state, ts.replace(reward=self.structure(ts), metrics=metrics)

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
    """

    def reset(self, key: jax.Array, params: Any) -> tuple[Any, TimeStep]:
        state, ts = self.env.reset(key, params)
        return state, ts.replace(final_state=state)

    def step(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[Any, TimeStep]:
        key_step, key_reset = jax.random.split(key)
        stepped, ts = self.env.step(key_step, state, action, params)
        fresh, _ = self.env.reset(key_reset, params)
        done = ts.done
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), fresh, stepped)
        return next_state, ts.replace(final_state=stepped)

    # AutoReset adds no state of its own.
    def view(self, name: str, state: Any, params: Any) -> Obs:
        return self.env.view(name, state, params)

    def unwrap_state(self, state: Any) -> Any:
        return self.env.unwrap_state(state)


def wrap_for_training(env: Env, structure: RewardStructure) -> Env:
    """The standard stack for learners: rewards and episode statistics, then auto-reset."""
    return AutoReset(EpisodeStats(env, structure))
