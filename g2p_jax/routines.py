"""The paper's training routines as pure train functions over any Env.

- ``expert``: PPO on the ``grid`` view from the task's reward (the gridworld teacher).
- ``directpix``: PPO on the ``pixels`` view (DirectPix).
- ``gridtopix``: GridToPix distillation of a frozen grid teacher into a pixel student with DAgger.
- ``gridtopix_then_directpix``: GridToPix for the first ``il_frac`` of the budget, then PPO.

The imitating routines learn from a teacher of kind ``TrainConfig.teacher``: ``"policy"`` (a
frozen network, e.g. a grid expert loaded from its checkpoint) or ``"oracle"`` (the task's
privileged ``oracle_action``, e.g. PointNav's shortest-path follower).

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
from g2p_jax.networks import NetConfig, init_params, initial_carry, make_policy
from g2p_jax.optim import make_optimizer, set_learning_rate, sgd_epochs
from g2p_jax.parallel import check_divisible, replicated, shard_state, state_shardings
from g2p_jax.ppo import PPOConfig, ppo_batch, ppo_loss_fn
from g2p_jax.rollout import (
    RunnerState,
    Teacher,
    env_view,
    episode_summary,
    init_runner,
    rollout,
    rows_of,
)

ROUTINES = ("expert", "directpix", "gridtopix", "gridtopix_then_directpix")
# Routines whose learner imitates a teacher (of kind TrainConfig.teacher).
NEEDS_TEACHER = ("gridtopix", "gridtopix_then_directpix")
# Teacher kinds: a frozen policy network, or the task's privileged oracle_action.
TEACHERS = ("policy", "oracle")
# A chunk's metrics ``NONFINITE + q`` (int32[]): the index in the chunk of the first update
# whose quantity ``q`` (a loss term, ``grad_norm`` or ``params``) was NaN or infinite, else -1.
NONFINITE = "nonfinite/"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a run (JSON round-trips through :meth:`to_dict`).

    Attributes:
        routine: one of :data:`ROUTINES`.
        total_steps: environment-step budget (rounded to whole chunks of updates).
        view: the view the learner reads ("grid" or "pixels").
        net: the learner's network.
        num_envs, rollout_len: B vmapped environments, T steps per update.
        ppo, il: RL and IL hyper-parameters (each phase kind's optimiser takes its own
            lr, eps and gradient clip from them).
        teacher: what the imitating routines (:data:`NEEDS_TEACHER`) imitate, one of
            :data:`TEACHERS`: ``"policy"`` (a frozen network) or ``"oracle"`` (the task's
            ``oracle_action``); the RL-only routines take the default.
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
    teacher: str = "policy"
    il_frac: float = 0.5
    num_chunks: int = 20
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)
    eval_split: str = "val"
    seed: int = 0
    shuffle_groups: int = 1

    def __post_init__(self) -> None:
        if self.routine not in ROUTINES:
            raise ValueError(f"unknown routine {self.routine!r}; choose from {ROUTINES}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"unknown teacher kind {self.teacher!r}; choose from {TEACHERS}")
        if self.teacher != "policy" and self.routine not in NEEDS_TEACHER:
            raise ValueError(f"routine {self.routine!r} imitates no teacher; teacher "
                             f"{self.teacher!r} needs one of {NEEDS_TEACHER}")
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
        if self.routine == "gridtopix":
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
        if d["routine"] == "shortest_path_il":  # saved before it became a teacher kind
            d.update(routine="gridtopix", teacher="oracle")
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


def _update_keys(state: TrainState) -> jax.Array:
    """The keys of one update, uint32[3, 2]: the next state's, the rollout's and the SGD's
    (each piece of an update takes its own from the state, so the pieces run alone too)."""
    return jax.random.split(state.key, 3)


class Trainer:
    """Builds the update functions of one routine for one env (wrapped for training).

    ``mesh``: a 1-D ``"data"`` mesh (:func:`g2p_jax.parallel.make_mesh`) to split the
    environment batch over; ``None`` runs on the default device.
    """

    def __init__(self, config: TrainConfig, env: Env, teacher: Teacher | None = None,
                 mesh: Mesh | None = None):
        if mesh is not None:
            check_divisible(config.num_envs, mesh)
        if config.routine in NEEDS_TEACHER and teacher is None:
            raise ValueError(f"routine {config.routine!r} needs a teacher "
                             f"(kind {config.teacher!r})")
        if config.view not in env.view_names:
            raise ValueError(f"env has no view {config.view!r}; views are {env.view_names}")
        self.config = config
        self.env = env
        self.teacher = teacher
        self.mesh = mesh
        self.network = make_policy(config.net)
        self.rows = rows_of(self.network, env)
        if teacher is not None and teacher.joint != self.rows.joint:
            raise ValueError(f"a {'joint' if teacher.joint else 'per-agent'} teacher cannot "
                             f"teach a {'joint' if self.rows.joint else 'per-agent'} student")
        # One optimiser per phase kind, each with its own eps and clipping; the learning rate
        # is set per update (see g2p_jax.optim.set_learning_rate).
        self.txs = {
            "rl": make_optimizer(config.ppo.lr, config.ppo.eps, config.ppo.max_grad_norm),
            "il": make_optimizer(config.il.lr, config.il.eps, config.il.max_grad_norm),
        }
        self._chunks: dict[str, Any] = {}

    def initial_carry(self, num_envs: int) -> Any:
        """The learner's zero recurrent state for ``num_envs`` environments (leaves
        ``[R, ...]``, R rows as :class:`g2p_jax.rollout.Rows`)."""
        return initial_carry(self.network, num_envs, self.env.num_agents)

    # ----------------------------------------------------------------------------------------
    def init(self, key: jax.Array, env_params: Any) -> TrainState:
        """A fresh train state; ``key`` is a raw uint32[2] key."""
        key, key_params, key_runner = jax.random.split(key, 3)
        cfg = self.config
        spec = self.env.observation_spec(cfg.view, env_params)
        params = init_params(self.network, key_params, spec)
        teacher_carry = (None if self.teacher is None
                         else self.teacher.initial_carry(cfg.num_envs, self.env.num_agents))
        runner = init_runner(self.env, env_params, key_runner, cfg.num_envs,
                             self.initial_carry(cfg.num_envs), teacher_carry)
        first_kind = cfg.phases[0][0]
        state = TrainState(
            params=params,
            opt_state=self.txs[first_kind].init(params),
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

    def observe(self, env_state: Any, env_params: Any) -> dict[str, jax.Array]:
        """The learner's observation of B env states, laid out as its rows (leaves
        ``[R, ...]``)."""
        return self.rows.obs(env_view(self.env, self.config.view, env_state, env_params))

    def sgd_shape(self, kind: str) -> tuple[int, int]:
        """``(epochs, minibatches)`` of one update's SGD in a phase of ``kind`` ("rl" or
        "il"): ``epochs * minibatches`` minibatch gradients."""
        hyper = self.config.ppo if kind == "rl" else self.config.il
        return hyper.num_epochs, hyper.num_minibatches

    def apply(self, params, obs, carry, start):
        """The learner: ``(params, obs rows, carry, start bool[R]) -> (carry, pi, value)``."""
        return self.network.apply(params, obs, carry, start)

    # ----------------------------------------------------------------------------------------
    def collect(self, kind: str, state: TrainState, env_params: Any, teacher_params: Any,
                phase_start: int, phase_len: int) -> tuple[RunnerState, Any, dict]:
        """The data half of one update: ``(runner, batch, info)``.

        ``kind`` "rl": a rollout of the learner and the PPO batch ``(carry0, (transitions,
        advantages, returns))``; "il": a rollout of the behaviour policy that mixes teacher
        and learner, and the batch ``(carry0, transitions)`` with the teacher's targets.
        ``info`` holds the update's hyper-parameters (``lr``, ``clip``, ``teacher_prob``)
        and the rollout's episode statistics and mean reward. Pure; jit it to time it.
        """
        cfg = self.config
        progress = (state.update - phase_start).astype(jnp.float32) / phase_len
        _, key_rollout, _ = _update_keys(state)
        runner0 = state.runner
        if kind == "rl":
            ppo = cfg.ppo
            decay = 1.0 - progress if ppo.linear_decay else 1.0
            lr, clip = ppo.lr * decay, ppo.clip * decay
            p = jnp.zeros(())
            runner, tr = rollout(
                self.env, env_params, cfg.view, self.apply, state.params, runner0,
                key_rollout, cfg.rollout_len, rows=self.rows,
                coordination=self.uses_coordination,
            )
            last_obs = self.observe(runner.env_state, env_params)
            last_start = self.rows.start(runner.start)
            _, _, last_value = self.apply(state.params, last_obs, runner.carry, last_start)
            batch = (runner0.carry, ppo_batch(tr, last_value, ppo))
        else:
            lr, clip = jnp.asarray(cfg.il.lr), jnp.zeros(())
            p = teacher_prob(cfg.il, progress)
            runner, tr = rollout(
                self.env, env_params, cfg.view, self.apply, state.params, runner0,
                key_rollout, cfg.rollout_len, teacher=self.teacher,
                teacher_params=(teacher_params, env_params), teacher_prob=p, rows=self.rows,
            )
            batch = (runner0.carry, tr._replace(ep_done=None, ep_metrics=None))
        info = {"lr": lr, "clip": clip, "teacher_prob": p, **episode_summary(tr),
                "reward_mean": tr.reward.mean()}
        if kind == "rl" and self.uses_coordination:
            info["coord_weight"] = cfg.ppo.coordination_weight(
                (state.update - phase_start) * cfg.steps_per_update)
        return runner, batch, info

    @property
    def uses_coordination(self) -> bool:
        """The RL loss includes CORDIAL's coordination term (a joint learner, an env with
        coordination types, ``ppo.coordination_coef`` > 0)."""
        return bool(self.config.ppo.coordination_coef and self.rows.joint
                    and self.env.has_coordination)

    def loss_fn(self, kind: str, clip: jax.Array | float = 0.0,
                coord_weight: jax.Array | float = 0.0):
        """``loss(params, minibatch) -> (loss, aux)`` of a phase kind: the PPO objective with
        ratio clip ``clip`` (and the CORDIAL term at ``coord_weight``) ("rl") or the
        GridToPix loss ("il")."""
        if kind == "rl":
            return ppo_loss_fn(self.network, self.config.ppo, clip, coord_weight)
        return distill_loss_fn(self.network)

    def learn(self, kind: str, state: TrainState, batch: Any, info: dict
              ) -> tuple[Any, Any, dict]:
        """The learning half of one update: epochs of minibatch SGD on ``batch`` (from
        :meth:`collect`) at ``info``'s learning rate. Returns ``(params, opt_state, aux)``."""
        cfg = self.config
        _, _, key_sgd = _update_keys(state)
        epochs, minibatches = self.sgd_shape(kind)
        opt_state = set_learning_rate(state.opt_state, info["lr"])
        return sgd_epochs(
            self.loss_fn(kind, info["clip"], info.get("coord_weight", 0.0)), self.txs[kind],
            state.params, opt_state, batch,
            key_sgd, epochs, minibatches, cfg.shuffle_groups,
        )

    def update(self, kind: str, state: TrainState, env_params: Any, teacher_params: Any,
               phase_start: int, phase_len: int) -> tuple[TrainState, dict]:
        """One update (:meth:`collect` then :meth:`learn`) -> ``(state, metrics)``."""
        runner, batch, info = self.collect(kind, state, env_params, teacher_params,
                                           phase_start, phase_len)
        params, opt_state, aux = self.learn(kind, state, batch, info)
        key, _, _ = _update_keys(state)
        metrics = {**aux, **{k: v for k, v in info.items() if k != "clip"}}
        # What the finite-check watches: every loss term, the gradient norm and the params.
        finite = {f"finite/{k}": jnp.isfinite(v).all() for k, v in aux.items()}
        finite["finite/params"] = jnp.stack(
            [jnp.isfinite(x).all() for x in jax.tree.leaves(params)]).all()
        return TrainState(params, opt_state, runner, key, state.update + 1), {**metrics, **finite}

    def _scan_updates(self, kind: str, state, env_params, teacher_params, phase_start: int,
                      phase_len: int, length: int):
        def body(state, _):
            return self.update(kind, state, env_params, teacher_params, phase_start, phase_len)

        state, metrics = jax.lax.scan(body, state, None, length=length)
        # Episode statistics add up over the chunk; everything else is averaged. Each watched
        # quantity becomes the index in the chunk of its first non-finite update (-1: none).
        reduced = {}
        for k, v in metrics.items():
            if k.startswith("finite/"):
                reduced[NONFINITE + k[len("finite/"):]] = jnp.where(
                    v.all(), -1, jnp.argmin(v)).astype(jnp.int32)
            else:
                reduced[k] = v.sum() if k == "episodes" or k.endswith("_sum") else v.mean()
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
            return self.place(state.replace(opt_state=self.txs[kind].init(state.params)))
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
