"""The paper's training routines as pure train functions over any Env.

- ``expert``: PPO on the ``grid`` view from the task's reward (the gridworld teacher).
- ``directpix``: PPO on the ``pixels`` view (DirectPix).
- ``gridtopix``: GridToPix distillation of a frozen grid teacher into a pixel student with DAgger.
- ``gridtopix_then_directpix``: GridToPix for the first ``il_frac`` of the budget, then PPO.
- ``shortest_path_il``: PointNav's extra baseline: the same distillation with the task's
  shortest-path oracle as the teacher.

``Trainer(config, env, teacher)`` gives ``init(key)``, one jitted ``chunk`` per phase (a
``lax.scan`` over updates with metrics reduced to scalars inside) and the whole-run pure
``train(key, env_params, teacher_params)``; :func:`make_train` wraps the latter as ``train(key)``
so that seeds can be vmapped. The host loop with logging, evaluation and checkpoints is
:func:`g2p_jax.runner.run`.

With ``Trainer(..., mesh=make_mesh(k))`` the environment batch is split over k devices
(:mod:`g2p_jax.parallel`): the same update code, jitted on sharded inputs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import Mesh

from g2p_envs.core import Env
from g2p_jax.distill import ILConfig, distill_loss_fn, teacher_prob
from g2p_jax.networks import ActorCritic, NetConfig, init_params
from g2p_jax.optim import make_optimizer, set_learning_rate, sgd_epochs
from g2p_jax.parallel import check_divisible, replicated, shard_state, state_shardings
from g2p_jax.ppo import PPOConfig, ppo_batch, ppo_loss_fn
from g2p_jax.rollout import (
    RunnerState,
    Teacher,
    agent_start,
    batched_view,
    episode_summary,
    init_runner,
    rollout,
)

ROUTINES = ("expert", "directpix", "gridtopix", "gridtopix_then_directpix", "shortest_path_il")
# Routines whose learner imitates a network teacher loaded from a checkpoint.
NEEDS_TEACHER = ("gridtopix", "gridtopix_then_directpix")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a run (JSON round-trips through :meth:`to_dict`).

    Attributes:
        routine: one of :data:`ROUTINES`.
        total_steps: environment-step budget (rounded to whole chunks of updates).
        view: the view the learner reads ("grid" or "pixels").
        net: the learner's network.
        num_envs, rollout_len: B vmapped environments, T steps per update.
        ppo, il: RL and IL hyper-parameters (the optimiser's eps and gradient clip are ppo's).
        il_frac: share of the budget spent imitating in ``gridtopix_then_directpix``.
        num_chunks: host-loop chunks (logging/eval/checkpoint points); eval fractions must be
            multiples of 1 / num_chunks.
        eval_fracs: fractions of the budget after which the policy is evaluated.
        eval_split: split of the fixed evaluation episodes.
        seed: PRNG seed of the run.
        shuffle_groups: minibatches draw evenly from this many contiguous blocks of
            environments (see :func:`g2p_jax.optim.sgd_epochs`); a multiple of the device
            count keeps data-parallel minibatching on-device. Runs with the same value give the
            same numbers on any number of devices.
    """

    routine: str
    total_steps: int
    view: str
    net: NetConfig
    num_envs: int = 16
    rollout_len: int = 128
    ppo: PPOConfig = PPOConfig()
    il: ILConfig = ILConfig()
    il_frac: float = 0.5
    num_chunks: int = 20
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)
    eval_split: str = "val"
    seed: int = 0
    shuffle_groups: int = 1

    def __post_init__(self) -> None:
        if self.routine not in ROUTINES:
            raise ValueError(f"unknown routine {self.routine!r}; choose from {ROUTINES}")
        if self.total_steps <= 0 or self.num_envs <= 0 or self.rollout_len <= 0:
            raise ValueError("total_steps, num_envs and rollout_len must be positive")
        if self.shuffle_groups < 1:
            raise ValueError("shuffle_groups must be >= 1")
        for frac in self.eval_fracs:
            if abs(frac * self.num_chunks - round(frac * self.num_chunks)) > 1e-6 or frac <= 0:
                raise ValueError(f"eval fraction {frac} is not a multiple of 1/{self.num_chunks}")
        if self.routine == "gridtopix_then_directpix":
            il_chunks = self.il_frac * self.num_chunks
            whole = abs(il_chunks - round(il_chunks)) < 1e-6
            if not whole or not 0 < round(il_chunks) < self.num_chunks:
                raise ValueError(f"il_frac {self.il_frac} must be a multiple of 1/{self.num_chunks}"
                                 " strictly between 0 and 1")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_len

    @property
    def updates_per_chunk(self) -> int:
        return max(1, round(self.total_steps / self.steps_per_update / self.num_chunks))

    @property
    def num_updates(self) -> int:
        return self.updates_per_chunk * self.num_chunks

    @property
    def phases(self) -> tuple[tuple[str, int], ...]:
        """(kind, number of chunks) per phase, kind "rl" or "il"."""
        if self.routine in ("expert", "directpix"):
            return (("rl", self.num_chunks),)
        if self.routine in ("gridtopix", "shortest_path_il"):
            return (("il", self.num_chunks),)
        il_chunks = round(self.il_frac * self.num_chunks)
        return (("il", il_chunks), ("rl", self.num_chunks - il_chunks))

    def phase_of_chunk(self, chunk: int) -> tuple[str, int, int]:
        """(kind, first update of the phase, number of updates in it) for a chunk index."""
        first = 0
        for kind, chunks in self.phases:
            if chunk < first + chunks:
                return kind, first * self.updates_per_chunk, chunks * self.updates_per_chunk
            first += chunks
        raise IndexError(chunk)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["eval_fracs"] = list(self.eval_fracs)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        d["net"] = NetConfig.from_dict(d["net"])
        d["ppo"] = PPOConfig(**d["ppo"])
        d["il"] = ILConfig(**d["il"])
        d["eval_fracs"] = tuple(d["eval_fracs"])
        return cls(**d)


class TrainState(struct.PyTreeNode):
    """Everything a run needs to continue exactly.

    Attributes:
        params: the learner's network params.
        opt_state: optax state (Adam moments and the injected learning rate).
        runner: :class:`RunnerState` (env states ``[B, ...]``, recurrent carries, start flags).
        key: uint32[2] PRNG key (raw, so that it checkpoints as a plain array).
        update: int32[] number of updates done.
    """

    params: Any
    opt_state: Any
    runner: RunnerState
    key: jax.Array
    update: jax.Array


class Trainer:
    """Builds the update functions of one routine for one env (wrapped for training).

    ``mesh``: a 1-D ``"data"`` mesh (:func:`g2p_jax.parallel.make_mesh`) to split the
    environment batch over; ``None`` runs on the default device.
    """

    def __init__(self, config: TrainConfig, env: Env, teacher: Teacher | None = None,
                 mesh: Mesh | None = None):
        if mesh is not None:
            check_divisible(config.num_envs, mesh)
        if config.routine in NEEDS_TEACHER + ("shortest_path_il",) and teacher is None:
            raise ValueError(f"routine {config.routine!r} needs a teacher")
        if config.view not in env.view_names:
            raise ValueError(f"env has no view {config.view!r}; views are {env.view_names}")
        self.config = config
        self.env = env
        self.teacher = teacher
        self.mesh = mesh
        self.network = ActorCritic(config.net)
        self.tx = make_optimizer(config.ppo.lr, config.ppo.eps, config.ppo.max_grad_norm)
        self.carry_size = self.network.initial_carry(1).shape[-1]
        self._chunks: dict[str, Any] = {}

    # ----------------------------------------------------------------------------------------
    def init(self, key: jax.Array, env_params: Any) -> TrainState:
        """A fresh train state; ``key`` is a raw uint32[2] key."""
        key, key_params, key_runner = jax.random.split(key, 3)
        spec = self.env.observation_spec(self.config.view, env_params)
        params = init_params(self.network, key_params, spec)
        teacher_carry = 1 if self.teacher is None else self.teacher.carry_size
        runner = init_runner(
            self.env, env_params, key_runner, self.config.num_envs, self.carry_size, teacher_carry
        )
        state = TrainState(
            params=params,
            opt_state=self.tx.init(params),
            runner=runner,
            key=key,
            update=jnp.zeros((), jnp.int32),
        )
        return self.place(state)

    def place(self, state: TrainState) -> TrainState:
        """``state`` laid out on this trainer's mesh (unchanged without one)."""
        return state if self.mesh is None else shard_state(state, self.mesh)

    def replicate(self, tree: Any) -> Any:
        """``tree`` (env or teacher params) copied to every device of the mesh."""
        return tree if self.mesh is None else jax.device_put(tree, replicated(self.mesh))

    def apply(self, params, obs, carry, start):
        return self.network.apply(params, obs, carry, start)

    # ----------------------------------------------------------------------------------------
    def _rl_update(self, state: TrainState, env_params, phase_start: int, phase_len: int):
        cfg = self.config
        ppo = cfg.ppo
        progress = (state.update - phase_start).astype(jnp.float32) / phase_len
        decay = 1.0 - progress if ppo.linear_decay else 1.0
        lr, clip = ppo.lr * decay, ppo.clip * decay
        key, key_rollout, key_sgd = jax.random.split(state.key, 3)
        runner0 = state.runner
        runner, tr = rollout(
            self.env, env_params, cfg.view, self.apply, state.params, runner0, key_rollout,
            cfg.rollout_len,
        )
        last_obs = batched_view(self.env, cfg.view, runner.env_state, env_params)
        last_start = agent_start(runner.start, self.env.num_agents)
        _, _, last_value = self.apply(state.params, last_obs, runner.carry, last_start)
        batch = ppo_batch(tr, last_value, ppo)
        opt_state = set_learning_rate(state.opt_state, lr)
        params, opt_state, aux = sgd_epochs(
            ppo_loss_fn(self.network, ppo, clip), self.tx, state.params, opt_state,
            (runner0.carry, batch), key_sgd, ppo.num_epochs, ppo.num_minibatches,
            cfg.shuffle_groups,
        )
        metrics = {
            **aux, **episode_summary(tr), "lr": lr, "reward_mean": tr.reward.mean(),
            "teacher_prob": jnp.zeros(()),
        }
        new_state = TrainState(params, opt_state, runner, key, state.update + 1)
        return new_state, metrics

    def _il_update(self, state: TrainState, env_params, teacher_params, phase_start: int,
                   phase_len: int):
        cfg = self.config
        progress = (state.update - phase_start).astype(jnp.float32) / phase_len
        p = teacher_prob(cfg.il, progress)
        key, key_rollout, key_sgd = jax.random.split(state.key, 3)
        runner0 = state.runner
        runner, tr = rollout(
            self.env, env_params, cfg.view, self.apply, state.params, runner0, key_rollout,
            cfg.rollout_len, teacher=self.teacher, teacher_params=(teacher_params, env_params),
            teacher_prob=p,
        )
        batch = tr._replace(ep_done=None, ep_metrics=None)
        opt_state = set_learning_rate(state.opt_state, cfg.il.lr)
        params, opt_state, aux = sgd_epochs(
            distill_loss_fn(self.network), self.tx, state.params, opt_state, (runner0.carry, batch),
            key_sgd, cfg.il.num_epochs, cfg.il.num_minibatches, cfg.shuffle_groups,
        )
        metrics = {
            **aux, **episode_summary(tr), "lr": jnp.asarray(cfg.il.lr),
            "reward_mean": tr.reward.mean(), "teacher_prob": p,
        }
        return TrainState(params, opt_state, runner, key, state.update + 1), metrics

    def _scan_updates(self, kind: str, state, env_params, teacher_params, phase_start: int,
                      phase_len: int, length: int):
        def body(state, _):
            if kind == "rl":
                return self._rl_update(state, env_params, phase_start, phase_len)
            return self._il_update(state, env_params, teacher_params, phase_start, phase_len)

        state, metrics = jax.lax.scan(body, state, None, length=length)
        # Episode statistics add up over the chunk; everything else is averaged.
        reduced = {
            k: (v.sum() if k == "episodes" or k.endswith("_sum") else v.mean())
            for k, v in metrics.items()
        }
        return state, reduced

    def chunk(self, chunk_index: int):
        """The jitted ``(state, env_params, teacher_params) -> (state, metrics)`` that runs the
        updates of chunk ``chunk_index`` (one compiled function per phase)."""
        kind, start, length = self.config.phase_of_chunk(chunk_index)
        name = f"{kind}@{start}"
        if name not in self._chunks:
            n = self.config.updates_per_chunk

            def run_chunk(state, env_params, teacher_params):
                state, metrics = self._scan_updates(
                    kind, state, env_params, teacher_params, start, length, n
                )
                if self.mesh is not None:  # keep the layout fixed from chunk to chunk
                    state = jax.lax.with_sharding_constraint(
                        state, state_shardings(state, self.mesh)
                    )
                return state, metrics

            self._chunks[name] = jax.jit(run_chunk)
        return self._chunks[name]

    def enter_phase(self, state: TrainState, chunk_index: int) -> TrainState:
        """At the first chunk of a phase after the first, restart the optimiser's moments: the
        RL loss after IL is on a different scale, and stale Adam statistics would mis-size the
        first PPO steps."""
        kind, start, _ = self.config.phase_of_chunk(chunk_index)
        if start > 0 and chunk_index * self.config.updates_per_chunk == start:
            return self.place(state.replace(opt_state=self.tx.init(state.params)))
        return state

    def train(self, key: jax.Array, env_params: Any, teacher_params: Any = None):
        """The whole run as one pure function: ``key -> (final TrainState, metrics per chunk)``
        (no evaluation, logging or checkpoints; jit/vmap it for many seeds)."""
        state = self.init(key, env_params)
        cfg = self.config
        per_chunk = []
        first = 0
        for kind, chunks in cfg.phases:
            state = self.enter_phase(state, first)
            start, length = first * cfg.updates_per_chunk, chunks * cfg.updates_per_chunk
            for _ in range(chunks):
                state, metrics = self._scan_updates(
                    kind, state, env_params, teacher_params, start, length, cfg.updates_per_chunk
                )
                per_chunk.append(metrics)
            first += chunks
        return state, per_chunk


def make_train(config: TrainConfig, env: Env, env_params: Any, teacher: Teacher | None = None):
    """``train(key) -> (TrainState, per-chunk metrics)``, pure; the config is never mutated."""
    trainer = Trainer(config, env, teacher)
    teacher_params = None if teacher is None else teacher.params

    def train(key: jax.Array):
        return trainer.train(key, env_params, teacher_params)

    return train
