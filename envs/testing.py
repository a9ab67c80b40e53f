"""A conformance check of the env protocol, in the spirit of gymnax's and jumanji's test helpers.

``check_env(env, params)`` runs a short scripted rollout of a task and raises
:class:`EnvContractError` (an ``AssertionError``) whose message names the contract that broke::

    from g2p_envs.testing import check_env
    check_env(MyTask(cfg), num_steps=4)

The contracts (their names, as they appear in messages, are the ``CONTRACTS`` constants):

- ``static fields``: ``num_agents``, ``num_actions``, ``max_steps`` positive ints,
  ``view_names`` a non-empty tuple of str, ``eval_block_size`` None or a positive int.
- ``reset/step trace``: ``reset(key, params)`` and ``step(key, state, int32[num_agents],
  params)`` trace and return ``(state, TimeStep)``.
- ``TimeStep fields``: ``reward_parts`` f32[num_agents] each, ``terminated``/``truncated``
  bool[], ``time_frac`` f32[] in [0, 1] (up to the episode's end), ``reward`` f32[num_agents],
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
- ``jit == no jit``: jitted ``reset``, ``step`` and every view match the eager ones on the same
  inputs, at every step of the rollout.
- ``one trace per jit``: over the rollout each of them is traced once (a state leaf whose
  shape, dtype or weak type changes from call to call retraces every step).
- ``vmap over keys``: ``jit(vmap(reset/step/view))`` over a small batch of keys (each action
  taken by every agent somewhere in the batch) matches the per-key results.
- ``finite values``: no NaN or infinity in states, TimeSteps or views.
- ``auto-reset``: under ``wrap_for_training`` the step that ends an episode carries the
  finished episode: ``ts.final_state`` is the state before the reset, ``ts.reward`` and
  ``ts.metrics`` are the finishing step's (``return``, ``team_return`` and ``length`` those of
  the whole episode), and the returned state is a fresh episode; on other steps
  ``ts.final_state`` is the returned state.
- ``fixed evaluation episodes`` (when ``has_eval_episodes``): ``num_eval_episodes`` a positive
  int; the same index gives the same state, eagerly, jitted and vmapped; its states and metric
  keys are those of ``reset``; the wrapped env provides ``reset_eval`` too.
- ``oracle action`` (when ``has_oracle``): int32[num_agents] in ``[0, num_actions)``, jit ==
  no jit.

It costs one compile of each of ``reset``, ``step`` and the views, jitted, vmapped and
wrapped, plus an eager rollout of ``num_steps`` steps: keep ``num_steps`` small.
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

from g2p_envs.core import AutoReset, Env, RewardParts, RewardStructure, TimeStep, wrap_for_training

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
CONTRACTS = (STATIC, TRACE, TIMESTEP, METRIC_KEYS, STATE, VIEW_NAME, VIEW_SPEC, AGENT_AXIS,
             DETERMINISM, JIT, TRACES, VMAP, FINITE, AUTO_RESET, EVAL, ORACLE)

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
        wrap: builds the wrapped env (default :func:`~g2p_envs.core.wrap_for_training`).
        eval_split: the split of the fixed-episode checks.
        batch_size: at least this many keys in the vmap check (and at least ``num_actions``).
        rtol, atol: tolerance of the jit / vmap comparisons of float leaves (integer and bool
            leaves must match exactly).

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
    c.jit_and_traces()
    c.vmap()
    c.auto_reset()
    c.eval_episodes_compiled()
    c.oracle_compiled()


class _Checker:
    def __init__(self, env, params, views, num_steps, key, actions, structure, wrap, eval_split,
                 batch_size, rtol, atol):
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
        self.wrapped, self.wrapped_spec = wrapped, w_state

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
        want = {f"reward_parts.{f}": ((n,), jnp.float32) for f in RewardParts._fields}
        want.update(terminated=((), jnp.bool_), truncated=((), jnp.bool_),
                    time_frac=((), jnp.float32), reward=((n,), jnp.float32))
        got = {f"reward_parts.{f}": getattr(ts.reward_parts, f) for f in RewardParts._fields}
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

    def rollout(self, steps: int) -> list[tuple[Any, TimeStep]]:
        """Eager: [(state_t, ts_t)] for t = 0 (reset) .. steps."""
        env, params = self.env, self.params
        out = [env.reset(self.reset_key, params)]
        for t in range(steps):
            out.append(env.step(self.step_keys[t], out[-1][0], self.actions[t], params))
        return out

    def eager_rollout(self) -> None:
        with self.contract(TRACE, "the eager rollout"):
            self.traj = self.rollout(self.num_steps)
            self.obs = [{v: self.env.view(v, s, self.params) for v in self.views}
                        for s, _ in self.traj]
        ts0 = self.traj[0][1]
        with self.contract(TIMESTEP, "reset's TimeStep"):
            assert not bool(ts0.terminated) and not bool(ts0.truncated), "reset is done"
            chex.assert_trees_all_equal(ts0.reward_parts, RewardParts.zeros(self.env.num_agents))
            assert float(ts0.time_frac) == 0.0, f"time_frac is {float(ts0.time_frac)}, not 0"
        for t, (_, ts) in enumerate(self.traj):
            frac = float(ts.time_frac)
            if not 0.0 <= frac <= 1.0:
                self.fail(TIMESTEP, f"step {t}: time_frac {frac} is outside [0, 1]")
            if bool(ts.done):
                break  # stepping on past an episode's end is the wrappers' business
        with self.contract(FINITE, "the eager rollout"):
            chex.assert_tree_all_finite((self.traj, self.obs))
        if not any(bool(ts.done) for _, ts in self.traj):
            self.no_episode_end()

    def no_episode_end(self) -> None:
        raise ValueError(
            f"check_env: no episode of {self.name} ended in the {self.num_steps} scripted "
            "steps, so the auto-reset contract cannot be checked; pass actions that end "
            "one or params with a shorter step limit")

    def determinism(self) -> None:
        # One step suffices to catch stored or global randomness; eager steps can be slow.
        steps = 1
        with self.contract(DETERMINISM, f"the eager rollout's first {steps} steps, run again"):
            chex.assert_trees_all_equal(self.rollout(steps), self.traj[: steps + 1])
        if self.env.has_eval_episodes:
            with self.contract(EVAL, "eager reset_eval(0), twice"):
                self.eval_first = self.reset_eval(self.eval_index[0], self.params)
                chex.assert_trees_all_equal(self.reset_eval(self.eval_index[0], self.params),
                                            self.eval_first)

    def jit_and_traces(self) -> None:
        env, params = self.env, self.params
        calls: dict[str, list[Any]] = {}

        def counted(name: str, fn: Callable, argnames: tuple[str, ...]) -> Callable:
            # Runs once per trace: records the argument types that triggered it.
            def traced(*args):
                types = jax.tree.map(_typeof, dict(zip(argnames, args, strict=True)))
                calls.setdefault(name, []).append(types)
                return fn(*args)
            return traced

        self.jit_reset = jax.jit(counted("reset", env.reset, ("key", "params")))
        self.jit_step = jax.jit(counted("step", env.step, ("key", "state", "action", "params")))
        self.jit_views = {
            v: jax.jit(counted(f"view {v!r}", functools.partial(env.view, v), ("state", "params")))
            for v in self.views
        }
        with self.contract(JIT, "reset"):
            self.close(self.jit_reset(self.reset_key, params), self.traj[0])
        for t in range(len(self.traj)):
            state = self.traj[t][0]
            if t < self.num_steps:
                with self.contract(JIT, f"step {t + 1}"):
                    got = self.jit_step(self.step_keys[t], state, self.actions[t], params)
                    self.close(got, self.traj[t + 1])
            for v, fn in self.jit_views.items():
                with self.contract(JIT, f"view {v!r} of state {t}"):
                    self.close(fn(state, params), self.obs[t][v])
        for name, traces in calls.items():
            if len(traces) > 1:
                changed = _changed_types(traces[0], traces[1])
                self.fail(TRACES, f"{name} was traced {len(traces)} times in a rollout of "
                                  f"{self.num_steps} steps; its argument types changed: "
                                  f"{changed or 'none (a Python side effect?)'}")

    def vmap(self) -> None:
        env, params, n, a = self.env, self.params, self.env.num_agents, self.env.num_actions
        b = max(self.batch_size, a)
        keys = jax.random.split(jax.random.fold_in(self.key, 1), 2 * b)
        reset_keys, step_keys = keys[:b], keys[b:]
        # Agent j of batch row i takes (i + j) % num_actions: every action, for every agent.
        actions = (jnp.arange(b)[:, None] + jnp.arange(n)[None]) % a
        actions = actions.astype(jnp.int32)

        def batched(reset_keys, step_keys, actions, params):
            # One program for the whole batch check: one compile instead of 2 + len(views).
            states, ts0 = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, params)
            stepped = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                step_keys, states, actions, params)
            obs = {v: jax.vmap(functools.partial(env.view, v), in_axes=(0, None))(
                stepped[0], params) for v in self.views}
            return states, ts0, stepped, obs

        with self.contract(VMAP, "jit of vmap(reset), vmap(step) and vmap(view)"):
            states, ts0, stepped, obs = jax.jit(batched)(reset_keys, step_keys, actions, params)
        with self.contract(FINITE, f"steps taking each of the {a} actions"):
            chex.assert_tree_all_finite((stepped, obs))
        for i in range(b):
            with self.contract(VMAP, f"reset of key {i} against jit(vmap(reset))"):
                self.close(_take(i, (states, ts0)), self.jit_reset(reset_keys[i], params))
            with self.contract(VMAP, f"step of key {i} against jit(vmap(step))"):
                self.close(_take(i, stepped), self.jit_step(
                    step_keys[i], _take(i, states), actions[i], params))
            for v, fn in self.jit_views.items():
                with self.contract(VMAP, f"view {v!r} of key {i} against jit(vmap(view))"):
                    self.close(_take(i, obs[v]), fn(_take(i, stepped[0]), params))

    def auto_reset(self) -> None:
        params, wrapped = self.params, self.wrapped
        with self.contract(AUTO_RESET, "the wrapped reset"):
            state, _ = wrapped.reset(self.reset_key, params)  # eager: cheaper than a compile
            step = jax.jit(wrapped.step)
        rewards, length, ends = [], 0, 0
        for t in range(self.num_steps):
            key, action = self.step_keys[t], self.actions[t]
            where = f"step {t + 1}"
            with self.contract(AUTO_RESET, where):
                new_state, ts = step(key, state, action, params)
                assert ts.final_state is not None, "ts.final_state is None"
            rewards.append(ts.reward)
            length += 1
            if not bool(ts.done):
                with self.contract(AUTO_RESET, f"{where} (no episode end): ts.final_state "
                                               "against the returned state"):
                    chex.assert_trees_all_equal(ts.final_state, new_state)
            else:
                ends += 1
                episode = jnp.stack(rewards).sum(0)
                want = {"length": float(length), "return": float(jnp.mean(episode)),
                        "team_return": float(jnp.sum(episode))}
                for k, v in want.items():
                    if k in ts.metrics:
                        with self.contract(AUTO_RESET, f"{where} ends an episode: "
                                                       f"metrics[{k!r}] of the finished one"):
                            np.testing.assert_allclose(float(ts.metrics[k]), v, **self.tol)
                if isinstance(wrapped, AutoReset):
                    self.episode_end(wrapped, key, state, action, new_state, ts, where)
                rewards, length = [], 0
            state = new_state
        if not ends:
            self.no_episode_end()

    def episode_end(self, wrapped: AutoReset, key: jax.Array, state: Any, action: jax.Array,
                    new_state: Any, ts: TimeStep, where: str) -> None:
        """The finishing step against the bare env's step and reset on AutoReset's keys.

        Assumes the wrappers below the AutoReset pass the key through (EpisodeStats does).
        """
        params, unwrap = self.params, wrapped.unwrap_state
        key_step, key_reset = wrapped.split_key(key)
        stepped, stepped_ts = self.jit_step(key_step, unwrap(state), action, params)
        fresh, _ = self.jit_reset(key_reset, params)
        where = f"{where} ends an episode"
        with self.contract(AUTO_RESET, f"{where}: ts.final_state against the state before the "
                                       "reset"):
            self.close(unwrap(ts.final_state), stepped)
        with self.contract(AUTO_RESET, f"{where}: its TimeStep against the finishing step's"):
            self.close({k: ts.metrics[k] for k in stepped_ts.metrics}, stepped_ts.metrics)
            self.close(ts.reward_parts, stepped_ts.reward_parts)
            self.close(ts.reward, self.structure(stepped_ts))
        with self.contract(AUTO_RESET, f"{where}: the returned state against a fresh episode"):
            self.close(unwrap(new_state), fresh)

    def eval_episodes_compiled(self) -> None:
        if not self.env.has_eval_episodes:
            return
        row = _take
        with self.contract(EVAL, "jit(vmap(reset_eval)) over indices [0, 1, 0]"):
            states = jax.jit(jax.vmap(self.reset_eval, in_axes=(0, None)))(
                self.eval_index, self.params)
            chex.assert_trees_all_equal(row(0, states), row(2, states))
        with self.contract(JIT, "jit(vmap(reset_eval)) of index 0 against the eager one"):
            self.close(row(0, states), self.eval_first)

    def oracle_compiled(self) -> None:
        if not self.env.has_oracle:
            return
        env, params, a = self.env, self.params, self.env.num_actions
        states = jax.tree.map(lambda *x: jnp.stack(x), *(s for s, _ in self.traj))
        with self.contract(ORACLE, "oracle_action on the rollout's states"):
            got = np.asarray(jax.jit(jax.vmap(env.oracle_action, in_axes=(0, None)))(
                states, params))
            assert got.min() >= 0 and got.max() < a, f"actions {got.tolist()} outside [0, {a})"
        with self.contract(JIT, "oracle_action of state 0"):
            chex.assert_trees_all_equal(env.oracle_action(self.traj[0][0], params), got[0])


def _take(i: int, tree: Any) -> Any:
    """Row ``i`` of every leaf of a batched pytree."""
    return jax.tree.map(lambda x: x[i], tree)


def _typeof(x: Any) -> Any:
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
