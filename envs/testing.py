"""A conformance check of the env protocol, in the spirit of gymnax's and jumanji's test helpers.

``check_env(env, params)`` runs a short scripted rollout of a task and raises
:class:`EnvContractError` (an ``AssertionError``) whose message names the contract that broke::

    from g2p_envs.testing import check_env
    check_env(MyTask(cfg), num_steps=4)

How: shapes and dtypes are traced first (``jax.eval_shape``); then the rollout runs eagerly on
the bare env (restarting a finished episode on the keys :class:`~g2p_envs.core.AutoReset`
uses), and once more as the library runs it, as one ``jit(vmap(...))`` program each of the
wrapped env's ``reset``, ``step`` and views over a small batch: row 0 repeats the eager
rollout, the last row repeats row 0, the rows between take every action with every agent.

The contracts (their names, as they appear in messages, are the ``CONTRACTS`` constants):

- ``static fields``: ``num_agents``, ``num_actions``, ``max_steps`` positive ints,
  ``view_names`` a non-empty tuple of str, ``eval_block_size`` None or a positive int.
- ``reset/step trace``: ``reset(key, params)`` and ``step(key, state, int32[num_agents],
  params)`` trace and return ``(state, TimeStep)``.
- ``TimeStep fields``: ``reward_parts`` f32[num_agents] each, ``terminated``/``truncated``
  bool[], ``time_frac`` f32[] in [0, 1], ``reward`` f32[num_agents],
  ``metrics`` a dict of f32[]; reset's TimeStep has zero reward parts, is not done and has
  ``time_frac`` 0.
- ``metric keys identical in reset and step``: for the bare env and the wrapped one.
- ``state structure``: ``step`` returns a state of the structure, shapes and dtypes it was
  given (what ``lax.scan`` needs); no PRNG key is stored in the state.
- ``unknown view raises ValueError``.
- ``view matches observation_spec``: every view's keys, shapes and dtypes.
- ``leading num_agents axis``: every view leaf is shaped ``[num_agents, ...]``.
- ``same key -> same trajectory``: the eager rollout, run again with the same keys and
  actions, is bit-identical (no stored or global randomness, no Python side effects).
- ``jit == no jit``: row 0 of the jitted ``reset``, ``step`` and every view matches the eager
  rollout at every step (``reset_eval`` too).
- ``one trace per jit``: over the rollout each jitted function is traced once (a state leaf
  whose shape, dtype or weak type changes from call to call retraces every step); the message
  names the leaf.
- ``vmap over keys``: the vmapped functions run, and a row does not depend on the others (the
  last row, on row 0's keys and actions, equals row 0).
- ``finite values``: no NaN or infinity in states, TimeSteps or views, whichever action any
  agent takes.
- ``auto-reset``: under ``wrap_for_training`` the step that ends an episode carries the
  finished episode: ``ts.final_state`` is the state before the reset, ``ts.reward`` and
  ``ts.metrics`` are the finishing step's (``return``, ``team_return`` and ``length`` those of
  the whole episode), and the returned state is a fresh episode; on other steps
  ``ts.final_state`` is the returned state.
- ``fixed evaluation episodes`` (when ``has_eval_episodes``): ``num_eval_episodes`` a positive
  int; the same index gives the same state, eagerly, jitted and vmapped; its states and metric
  keys are those of ``reset``; the wrapped env provides ``reset_eval`` too.
- ``oracle action`` (when ``has_oracle``): int32[num_agents] in ``[0, num_actions)`` on the
  rollout's states.
- ``coordination types`` (when ``has_coordination``): int32[num_actions ** num_agents], each
  >= -1, on the rollout's states.

It costs one compile each of the wrapped ``reset``, ``step`` and views (plus ``reset_eval`` and
``oracle_action``) and an eager rollout of ``num_steps + 1`` steps: keep ``num_steps`` small
(eager execution of a physics step is slow).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from g2p_envs.core import Env, RewardParts, RewardStructure, TimeStep, wrap_for_training

STATIC = "static fields"
TRACE = "reset/step trace"
TIMESTEP = "TimeStep fields"
METRIC_KEYS = "metric keys identical in reset and step"
STATE = "state structure"
VIEW_NAME = "unknown view raises ValueError"
VIEW_SPEC = "view matches observation_spec"
AGENT_AXIS = "leading num_agents axis"
DETERMINISM = "same key -> same trajectory"
JIT = "jit == no jit"
TRACES = "one trace per jit"
VMAP = "vmap over keys"
FINITE = "finite values"
AUTO_RESET = "auto-reset"
EVAL = "fixed evaluation episodes"
ORACLE = "oracle action"
COORDINATION = "coordination types"
CONTRACTS = (STATIC, TRACE, TIMESTEP, METRIC_KEYS, STATE, VIEW_NAME, VIEW_SPEC, AGENT_AXIS,
             DETERMINISM, JIT, TRACES, VMAP, FINITE, AUTO_RESET, EVAL, ORACLE, COORDINATION)

# A structure that weighs every reward part, so the auto-reset check sees all of them.
_ALL_PARTS = RewardStructure(success_reward=1.0, alpha=0.5, progress_weight=1.0,
                             indep_weight=1.0, name="check")


class EnvContractError(AssertionError):
    """An env broke a protocol contract. ``contract`` is its name (one of ``CONTRACTS``)."""

    def __init__(self, env_name: str, contract: str, detail: str):
        self.contract = contract
        super().__init__(f"{env_name} breaks the env contract '{contract}': {detail}")


def check_env(
    env: Env,
    params: Any = None,
    views: Sequence[str] | None = None,
    num_steps: int = 6,
    key: jax.Array | None = None,
    *,
    actions: jax.Array | None = None,
    structure: RewardStructure | None = None,
    wrap: Callable[[Env, RewardStructure], Env] = wrap_for_training,
    eval_split: str = "val",
    batch_size: int = 2,
    rtol: float = 1e-5,
    atol: float = 1e-5,
) -> None:
    """Checks that ``env`` keeps the protocol's contracts (see the module docstring).

    Args:
        env: the bare task (not wrapped).
        params: its params (default ``env.default_params``).
        views: the views to check (default all of ``env.view_names``).
        num_steps: length of the scripted rollout (ignored when ``actions`` is given).
        key: PRNG key of the rollout (default ``PRNGKey(0)``).
        actions: int32[num_steps, num_agents], the scripted actions (default uniform random
            ones drawn from ``key``). Some episode must end within them (choose actions or
            ``params`` with a short step limit), else the auto-reset contract cannot be
            checked and a ``ValueError`` says so.
        structure: the reward structure of the wrapped env (default one weighing every part).
        wrap: builds the wrapped env (default :func:`~g2p_envs.core.wrap_for_training`); it
            must auto-reset like :class:`~g2p_envs.core.AutoReset` (whose ``split_key`` names
            the keys of the inner step and reset), the layers below passing the key through.
        eval_split: the split of the fixed-episode checks.
        batch_size: the compiled rollout runs ``max(batch_size, num_actions) + 2`` rows.
        rtol, atol: tolerance of the compiled-against-eager comparisons (as in
            ``chex.assert_trees_all_close``; small integers and bools must match exactly).

    Raises:
        EnvContractError: a contract is broken; the message names it and says where.
        ValueError: the arguments cannot exercise the contracts (unknown views, bad actions,
            no episode end).
    """
    c = _Checker(env, params, views, num_steps, key, actions, structure, wrap, eval_split,
                 batch_size, rtol, atol)
    # Cheap checks first (abstract, then eager), compiled ones last.
    c.static_fields()
    c.abstract()
    c.eager_rollout()
    c.determinism()
    c.compiled_rollout()
    c.eval_episodes_compiled()
    c.oracle_compiled()
    c.coordination_compiled()


class _Checker:
    """The state of one :func:`check_env` run; each method checks a group of contracts."""

    def __init__(self, env: Env, params: Any, views: Sequence[str] | None, num_steps: int,
                 key: jax.Array | None, actions: jax.Array | None,
                 structure: RewardStructure | None, wrap: Callable[[Env, RewardStructure], Env],
                 eval_split: str, batch_size: int, rtol: float, atol: float):
        self.env = env
        self.name = type(env).__name__
        self.params = env.default_params if params is None else params
        self.views = tuple(env.view_names if views is None else views)
        self.key = jax.random.PRNGKey(0) if key is None else key
        self.structure = _ALL_PARTS if structure is None else structure
        self.wrap = wrap
        self.eval_split = eval_split
        self.batch_size = batch_size
        self.tol = {"rtol": rtol, "atol": atol}
        self.actions = actions
        self.num_steps = num_steps

    # ------------------------------------------------------------------ helpers
    @contextlib.contextmanager
    def contract(self, name: str, where: str) -> Iterator[None]:
        """Turns any failure inside the block into an :class:`EnvContractError`."""
        try:
            yield
        except EnvContractError:
            raise
        except Exception as e:  # noqa: BLE001 - an env may fail in any way; report which contract
            raise EnvContractError(self.name, name, f"{where}: {type(e).__name__}: {e}") from e

    def fail(self, name: str, detail: str) -> None:
        raise EnvContractError(self.name, name, detail)

    def close(self, got: Any, want: Any) -> None:
        chex.assert_trees_all_close(got, want, **self.tol)

    # ------------------------------------------------------------------ checks
    def static_fields(self) -> None:
        env = self.env
        for field in ("num_agents", "num_actions", "max_steps"):
            value = getattr(env, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                self.fail(STATIC, f"{field} must be a positive Python int, not {value!r}")
        names = env.view_names
        if not isinstance(names, tuple) or not names or not all(isinstance(n, str) for n in names):
            self.fail(STATIC, f"view_names must be a non-empty tuple of str, not {names!r}")
        block = env.eval_block_size
        if block is not None and (not isinstance(block, int) or block < 1):
            self.fail(STATIC, f"eval_block_size must be None or a positive int, not {block!r}")
        unknown = set(self.views) - set(names)
        if unknown:
            raise ValueError(f"check_env: {self.name} has no views {sorted(unknown)}")
        n, a = env.num_agents, env.num_actions
        if self.actions is None:
            self.actions = jax.random.randint(jax.random.fold_in(self.key, 2),
                                              (self.num_steps, n), 0, a, jnp.int32)
        actions = np.asarray(self.actions)
        if actions.ndim != 2 or actions.shape[1] != n or actions.dtype != np.int32:
            raise ValueError(f"check_env: actions must be int32[num_steps, {n}], not "
                             f"{actions.dtype}{list(actions.shape)}")
        if actions.min() < 0 or actions.max() >= a:
            raise ValueError(f"check_env: actions must lie in [0, {a})")
        self.actions = jnp.asarray(actions)
        self.num_steps = actions.shape[0]
        keys = jax.random.split(self.key, self.num_steps + 1)
        self.reset_key, self.step_keys = keys[0], keys[1:]

    def abstract(self) -> None:
        """Shapes and dtypes, traced without running anything."""
        env, params, n = self.env, self.params, self.env.num_agents
        action = jax.ShapeDtypeStruct((n,), jnp.int32)
        with self.contract(TRACE, "reset(key, params)"):
            state, ts0 = jax.eval_shape(env.reset, self.reset_key, params)
        with self.contract(TRACE, f"step(key, state, int32[{n}], params)"):
            state1, ts1 = jax.eval_shape(env.step, self.reset_key, state, action, params)
        for where, ts in (("reset", ts0), ("step", ts1)):
            self.timestep_fields(ts, where)
        self.metric_keys(ts0, ts1, "the bare env")
        with self.contract(STATE, "step's state against reset's"):
            chex.assert_trees_all_equal_shapes_and_dtypes(state1, state)
        for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
            if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
                self.fail(STATE, f"state{jax.tree_util.keystr(path)} is a PRNG key; the key is "
                                 "an argument of reset/step, never part of the state")
        try:
            jax.eval_shape(lambda s: env.view("__no_such_view__", s, params), state)
        except ValueError:
            pass
        except Exception as e:  # noqa: BLE001
            self.fail(VIEW_NAME, f"view('__no_such_view__') raised {type(e).__name__}: {e}")
        else:
            self.fail(VIEW_NAME, "view('__no_such_view__') returned instead of raising")
        for name in self.views:
            with self.contract(VIEW_SPEC, f"view {name!r}"):
                got = jax.eval_shape(lambda s, name=name: env.view(name, s, params), state)
                spec = env.observation_spec(name, params)
            for what, obs in (("view", got), ("observation_spec", spec)):
                if not isinstance(obs, Mapping) or not all(isinstance(k, str) for k in obs):
                    self.fail(VIEW_SPEC, f"{what} {name!r} must be a dict of str to arrays, "
                                         f"not {type(obs).__name__}")
                for k, leaf in obs.items():
                    if len(leaf.shape) < 1 or leaf.shape[0] != n:
                        self.fail(AGENT_AXIS, f"{what} {name!r}[{k!r}] is shaped "
                                              f"{list(leaf.shape)}, not [{n}, ...]")
            with self.contract(VIEW_SPEC, f"view {name!r} against observation_spec"):
                assert set(got) == set(spec), f"keys {sorted(got)} != {sorted(spec)}"
                chex.assert_trees_all_equal_shapes_and_dtypes(dict(got), dict(spec))
        self.state_spec, self.ts_spec = state, ts0
        self.abstract_wrapped()
        if env.has_eval_episodes:
            self.abstract_eval()
        if env.has_oracle:
            with self.contract(ORACLE, "oracle_action(state, params)"):
                spec = jax.eval_shape(env.oracle_action, state, params)
                assert (tuple(spec.shape), spec.dtype) == ((n,), jnp.int32), (
                    f"it returns {spec.dtype}{list(spec.shape)}, not int32[{n}]")

    def abstract_wrapped(self) -> None:
        params = self.params
        wrapped = self.wrap(self.env, self.structure)
        action = jax.ShapeDtypeStruct((self.env.num_agents,), jnp.int32)
        with self.contract(AUTO_RESET, "tracing the wrapped reset and step"):
            w_state, w_ts0 = jax.eval_shape(wrapped.reset, self.reset_key, params)
            _, w_ts1 = jax.eval_shape(wrapped.step, self.reset_key, w_state, action, params)
        self.metric_keys(w_ts0, w_ts1, "the wrapped env")
        self.wrapped = wrapped

    def abstract_eval(self) -> None:
        env, params, split = self.env, self.params, self.eval_split
        with self.contract(EVAL, f"num_eval_episodes({split!r})"):
            num = env.num_eval_episodes(split)
            assert isinstance(num, int) and not isinstance(num, bool) and num >= 1, (
                f"{num!r} is not a positive int")
        self.eval_index = jnp.asarray([0, min(1, num - 1), 0], jnp.int32)
        self.reset_eval = functools.partial(env.reset_eval, split=split)
        with self.contract(EVAL, "reset_eval's state and metric keys against reset's"):
            state, ts = jax.eval_shape(self.reset_eval, self.eval_index[0], params)
            chex.assert_trees_all_equal_shapes_and_dtypes(state, self.state_spec)
            self.timestep_fields(ts, "reset_eval")
            assert set(ts.metrics) == set(self.ts_spec.metrics), "metric keys differ"
        if not self.wrapped.has_eval_episodes:
            self.fail(EVAL, f"the wrapped env ({type(self.wrapped).__name__}) does not "
                            "provide reset_eval")
        with self.contract(EVAL, "the wrapped env's reset_eval against its reset"):
            w_eval = jax.eval_shape(functools.partial(self.wrapped.reset_eval, split=split),
                                    self.eval_index[0], params)
            w_reset = jax.eval_shape(self.wrapped.reset, self.reset_key, params)
            chex.assert_trees_all_equal_shapes_and_dtypes(w_eval, w_reset)

    def timestep_fields(self, ts: Any, where: str) -> None:
        n = self.env.num_agents
        if not isinstance(ts, TimeStep):
            self.fail(TIMESTEP, f"{where} returned a {type(ts).__name__}, not a TimeStep")
        if not isinstance(ts.reward_parts, RewardParts):
            self.fail(TIMESTEP, f"{where}: reward_parts is a {type(ts.reward_parts).__name__}")
        parts = {f: getattr(ts.reward_parts, f) for f in ("success", "progress", "indep")}
        terms = ts.reward_parts.terms
        if terms is not None and not isinstance(terms, Mapping):
            self.fail(TIMESTEP, f"{where}: reward_parts.terms is a {type(terms).__name__}, "
                                "not a dict")
        parts.update({f"terms[{k!r}]": v for k, v in (terms or {}).items()})
        want = {f"reward_parts.{f}": ((n,), jnp.float32) for f in parts}
        want.update(terminated=((), jnp.bool_), truncated=((), jnp.bool_),
                    time_frac=((), jnp.float32), reward=((n,), jnp.float32))
        got = {f"reward_parts.{f}": v for f, v in parts.items()}
        got.update(terminated=ts.terminated, truncated=ts.truncated, time_frac=ts.time_frac,
                   reward=ts.reward)
        if not isinstance(ts.metrics, Mapping):
            self.fail(TIMESTEP, f"{where}: metrics is a {type(ts.metrics).__name__}, not a dict")
        for k in ts.metrics:
            want[f"metrics[{k!r}]"] = ((), jnp.float32)
            got[f"metrics[{k!r}]"] = ts.metrics[k]
        for field, (shape, dtype) in want.items():
            leaf = got[field]
            if not hasattr(leaf, "shape") or tuple(leaf.shape) != shape or leaf.dtype != dtype:
                have = (f"{leaf.dtype}{list(leaf.shape)}" if hasattr(leaf, "shape")
                        else type(leaf).__name__)
                self.fail(TIMESTEP, f"{where}: ts.{field} is {have}, not "
                                    f"{jnp.dtype(dtype).name}{list(shape)}")

    def metric_keys(self, ts0: Any, ts1: Any, what: str) -> None:
        reset, step = set(ts0.metrics), set(ts1.metrics)
        if reset != step:
            self.fail(METRIC_KEYS, f"{what}: only in reset: {sorted(reset - step)}, only in step: "
                                   f"{sorted(step - reset)}")

    def rollout(self, steps: int) -> tuple[tuple[Any, TimeStep], list[Any]]:
        """Eager, with auto-reset semantics on AutoReset's keys: (reset's (state, TimeStep),
        [(stepped state, its TimeStep, the next state: a fresh episode's if it ended)])."""
        env, params = self.env, self.params
        first = env.reset(self.reset_key, params)
        state, out = first[0], []
        for t in range(steps):
            key_step, key_reset = self.split_key(self.step_keys[t])
            stepped, ts = env.step(key_step, state, self.actions[t], params)
            state = env.reset(key_reset, params)[0] if bool(ts.done) else stepped
            out.append((stepped, ts, state))
        return first, out

    def eager_rollout(self) -> None:
        split_key = getattr(self.wrapped, "split_key", None)
        if split_key is None:
            raise ValueError(f"check_env: the wrapped env ({type(self.wrapped).__name__}) "
                             "must auto-reset like AutoReset (its split_key names the keys)")
        self.split_key = split_key
        with self.contract(TRACE, "the eager rollout"):
            self.first, self.traj = self.rollout(self.num_steps)
            # states[t]: the state before step t + 1 (states[0] from reset).
            self.states = [self.first[0]] + [nxt for _, _, nxt in self.traj]
            self.obs = [{v: self.env.view(v, s, self.params) for v in self.views}
                        for s in self.states]
        ts0 = self.first[1]
        with self.contract(TIMESTEP, "reset's TimeStep"):
            assert not bool(ts0.terminated) and not bool(ts0.truncated), "reset is done"
            terms = ts0.reward_parts.terms
            zeros = RewardParts.zeros(self.env.num_agents, None if terms is None else tuple(terms))
            chex.assert_trees_all_equal(ts0.reward_parts, zeros)
            assert float(ts0.time_frac) == 0.0, f"time_frac is {float(ts0.time_frac)}, not 0"
        for t, (_, ts, _) in enumerate(self.traj):
            frac = float(ts.time_frac)
            if not 0.0 <= frac <= 1.0:
                self.fail(TIMESTEP, f"step {t + 1}: time_frac {frac} is outside [0, 1]")
        with self.contract(FINITE, "the eager rollout"):
            chex.assert_tree_all_finite((self.first, self.traj, self.obs))
        if not any(bool(ts.done) for _, ts, _ in self.traj):
            self.no_episode_end()

    def no_episode_end(self) -> None:
        raise ValueError(
            f"check_env: no episode of {self.name} ended in the {self.num_steps} scripted "
            "steps, so the auto-reset contract cannot be checked; pass actions that end "
            "one or params with a shorter step limit")

    def determinism(self) -> None:
        # One step suffices to catch stored or global randomness; eager steps can be slow.
        with self.contract(DETERMINISM, "reset and the first step of the eager rollout, run "
                                        "again"):
            chex.assert_trees_all_equal(self.rollout(1), (self.first, self.traj[:1]))
        if self.env.has_eval_episodes:
            with self.contract(EVAL, "eager reset_eval(0), twice"):
                self.eval_first = self.reset_eval(self.eval_index[0], self.params)
                chex.assert_trees_all_equal(self.reset_eval(self.eval_index[0], self.params),
                                            self.eval_first)

    def compiled_rollout(self) -> None:
        """The scripted rollout, jitted, vmapped and wrapped, in one program per function.

        Batch row 0 follows the eager rollout (its keys and actions); the last row repeats
        row 0 (a row must not depend on the others); the rows between take every action with
        every agent, on other keys.
        """
        env, params, wrapped = self.env, self.params, self.wrapped
        n, a = env.num_agents, env.num_actions
        b = max(self.batch_size, a) + 2
        unwrap = wrapped.unwrap_state

        def rows(first: jax.Array, others: jax.Array) -> jax.Array:
            return jnp.concatenate([first[None], others, first[None]])

        others = jax.random.split(jax.random.fold_in(self.key, 1), (self.num_steps + 1, b - 2))
        reset_keys = rows(self.reset_key, others[0])
        step_keys = [rows(self.step_keys[t], others[t + 1]) for t in range(self.num_steps)]
        spread = jnp.arange(b - 2)[:, None] + jnp.arange(n)[None]
        actions = [rows(self.actions[t], ((spread + t) % a).astype(jnp.int32))
                   for t in range(self.num_steps)]
        calls: dict[str, list[Any]] = {}

        def counted(name: str, fn: Callable, argnames: tuple[str, ...]) -> Callable:
            # Runs once per trace: records the argument types that triggered it.
            def traced(*args):
                types = jax.tree.map(_typeof, dict(zip(argnames, args, strict=True)))
                calls.setdefault(name, []).append(types)
                return fn(*args)
            return jax.jit(traced)

        reset = counted("reset", jax.vmap(wrapped.reset, in_axes=(0, None)), ("key", "params"))
        step = counted("step", jax.vmap(wrapped.step, in_axes=(0, 0, 0, None)),
                       ("key", "state", "action", "params"))
        views = {v: counted(f"view {v!r}", jax.vmap(functools.partial(wrapped.view, v),
                                                    in_axes=(0, None)), ("state", "params"))
                 for v in self.views}
        bare_keys = list(self.first[1].metrics)

        def bare(ts: TimeStep) -> tuple:
            # The bare env's part of a wrapped TimeStep.
            return (ts.reward_parts, ts.terminated, ts.truncated, ts.time_frac,
                    {k: ts.metrics[k] for k in bare_keys})

        def check_views(t: int, state: Any) -> None:
            for v, fn in views.items():
                with self.contract(VMAP, f"jit(vmap(view {v!r})) of state {t}"):
                    obs = fn(state, params)
                with self.contract(JIT, f"jit(vmap(view {v!r})) of state {t}, row 0, against "
                                        "the eager view"):
                    self.close(_take(0, obs), self.obs[t][v])
                with self.contract(VMAP, f"view {v!r} of state {t}: the last row against row 0"):
                    chex.assert_trees_all_equal(_take(-1, obs), _take(0, obs))
                with self.contract(FINITE, f"view {v!r} of state {t}"):
                    chex.assert_tree_all_finite(obs)

        with self.contract(VMAP, "jit(vmap(reset)) of the wrapped env"):
            state, ts = reset(reset_keys, params)
        with self.contract(JIT, "jit(vmap(reset)), row 0, against the eager reset"):
            self.close(_take(0, (unwrap(state), bare(ts))), (self.first[0], bare(self.first[1])))
        check_views(0, state)
        episode_return = jnp.zeros((b, n), jnp.float32)
        episode_length = np.zeros(b)
        for t in range(self.num_steps):
            where = f"step {t + 1}"
            stepped, eager_ts, eager_next = self.traj[t]
            with self.contract(VMAP, f"jit(vmap(step)) of the wrapped env, {where}"):
                new_state, ts = step(step_keys[t], state, actions[t], params)
                assert ts.final_state is not None, "the wrapped step's final_state is None"
            with self.contract(FINITE, f"{where}, every action taken by every agent"):
                chex.assert_tree_all_finite((new_state, ts))
            with self.contract(JIT, f"{where}, row 0, against the eager step"):
                self.close(_take(0, bare(ts)), bare(eager_ts))
            with self.contract(VMAP, f"{where}: the last row against row 0"):
                chex.assert_trees_all_equal(_take(-1, (new_state, ts)), _take(0, (new_state, ts)))
            done = np.asarray(ts.done)
            with self.contract(AUTO_RESET, f"{where}, row 0: ts.final_state against the state "
                                           "the step reached (before any reset)"):
                self.close(_take(0, unwrap(ts.final_state)), stepped)
            with self.contract(AUTO_RESET, f"{where}, row 0: ts.reward against the reward "
                                           "structure of the step"):
                self.close(ts.reward[0], self.structure(eager_ts))
            with self.contract(AUTO_RESET if done[0] else JIT,
                               f"{where}, row 0: the returned state against "
                               + ("a fresh episode" if done[0] else "the eager step's")):
                self.close(_take(0, unwrap(new_state)), eager_next)
            episode_return = episode_return + ts.reward
            episode_length += 1
            for i in range(b):
                if not done[i]:
                    with self.contract(AUTO_RESET, f"{where}, row {i} (no episode end): "
                                                   "ts.final_state against the returned state"):
                        chex.assert_trees_all_equal(_take(i, ts.final_state),
                                                    _take(i, new_state))
                    continue
                want = {"length": episode_length[i],
                        "return": float(jnp.mean(episode_return[i])),
                        "team_return": float(jnp.sum(episode_return[i]))}
                for k, v in want.items():
                    if k in ts.metrics:
                        with self.contract(AUTO_RESET, f"{where}, row {i} ends an episode: "
                                                       f"metrics[{k!r}] of the finished one"):
                            np.testing.assert_allclose(float(ts.metrics[k][i]), v, **self.tol)
            episode_return = jnp.where(done[:, None], 0.0, episode_return)
            episode_length[done] = 0
            check_views(t + 1, new_state)
            state = new_state
        # step first: a retracing step makes the views retrace too, on the states it returns.
        for name, traces in sorted(calls.items(), key=lambda item: item[0] != "step"):
            if len(traces) > 1:
                changed = _changed_types(traces[0], traces[1])
                self.fail(TRACES, f"jit(vmap({name})) of the wrapped env was traced "
                                  f"{len(traces)} times in a rollout of {self.num_steps} steps; "
                                  f"its argument types changed: "
                                  f"{changed or 'none (a Python side effect?)'}")

    def eval_episodes_compiled(self) -> None:
        if not self.env.has_eval_episodes:
            return
        with self.contract(EVAL, "jit(vmap(reset_eval)) over indices [0, 1, 0]"):
            states = jax.jit(jax.vmap(self.reset_eval, in_axes=(0, None)))(
                self.eval_index, self.params)
            chex.assert_trees_all_equal(_take(0, states), _take(2, states))
        with self.contract(JIT, "jit(vmap(reset_eval)) of index 0 against the eager one"):
            self.close(_take(0, states), self.eval_first)

    def coordination_compiled(self) -> None:
        if not self.env.has_coordination:
            return
        env, params = self.env, self.params
        size = env.num_actions ** env.num_agents
        states = jax.tree.map(lambda *x: jnp.stack(x), *self.states)
        with self.contract(COORDINATION, "coordination on the rollout's states"):
            spec = jax.eval_shape(env.coordination, self.states[0], params)
            assert (tuple(spec.shape), spec.dtype) == ((size,), jnp.int32), (
                f"it returns {spec.dtype}{list(spec.shape)}, not int32[{size}]")
            got = np.asarray(jax.jit(jax.vmap(env.coordination, in_axes=(0, None)))(
                states, params))
            assert got.min() >= -1, f"types {sorted(set(got.ravel().tolist()))} below -1"

    def oracle_compiled(self) -> None:
        if not self.env.has_oracle:
            return
        env, params, a = self.env, self.params, self.env.num_actions
        states = jax.tree.map(lambda *x: jnp.stack(x), *self.states)
        with self.contract(ORACLE, "oracle_action on the rollout's states"):
            got = np.asarray(jax.jit(jax.vmap(env.oracle_action, in_axes=(0, None)))(
                states, params))
            assert got.min() >= 0 and got.max() < a, f"actions {got.tolist()} outside [0, {a})"


def _take(i: int, tree: Any) -> Any:
    """Row ``i`` of every leaf of a batched pytree."""
    return jax.tree.map(lambda x: x[i], tree)


def _typeof(x: Any) -> Any:
    """The abstract type jit caches on (shape, dtype, weak type), or a Python leaf's type."""
    return jax.typeof(x) if isinstance(x, jax.Array) else type(x)


def _changed_types(first: Any, second: Any) -> str:
    """'path: type -> type' for the leaves whose (shape, dtype, weak type) differ."""
    a, tree_a = jax.tree_util.tree_flatten_with_path(first)
    b, tree_b = jax.tree_util.tree_flatten_with_path(second)
    if tree_a != tree_b:
        return f"the pytree structure ({tree_a} -> {tree_b})"
    diffs = []
    for (path, x), (_, y) in zip(a, b, strict=True):
        if x != y:
            # Paths start with the argument's name: "['state'].t" reads as "state.t".
            where = str(path[0].key) + jax.tree_util.keystr(path[1:])
            diffs.append(f"{where}: {x} -> {y}")
    return ", ".join(diffs)
