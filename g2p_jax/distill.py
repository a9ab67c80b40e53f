"""The GridToPix loss and teacher-forcing schedules.

Loss (the paper's eq. in sec. 3.2): on the states the behaviour policy mu visits,
``E[ E_{a ~ pi_grid(.|O, H)} [ -log pi_pix(a | O, H) ] ]`` = the cross-entropy from the teacher's
action distribution to the student's. The behaviour policy takes the teacher's action with
probability p and the student's otherwise: p = 1 teacher forcing (TF), p = 0 student forcing (SF),
p decaying from 1 to 0 annealed teacher forcing / DAgger (DA).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from g2p_jax.networks import Policy, flat_distribution
from g2p_jax.rollout import unroll


@dataclasses.dataclass(frozen=True)
class ILConfig:
    """Imitation hyper-parameters.

    Attributes:
        schedule: "dagger" (p decays from p_start to 0 over the first ``anneal_frac`` of the IL
            updates, linearly or exponentially, then student forcing), "teacher" (p = 1) or
            "student" (p = 0).
        decay: "linear" (PointNav, FurnMove) or "exponential" (football).
        anneal_frac: fraction of the IL phase over which p anneals.
        p_start: teacher-forcing probability at the start.
        exp_rate: for exponential decay, p = p_start * exp_rate ** (progress / anneal_frac).
        lr, eps, max_grad_norm, num_epochs, num_minibatches: the optimiser and SGD passes.
    """

    schedule: str = "dagger"
    decay: str = "linear"
    anneal_frac: float = 0.5
    p_start: float = 1.0
    exp_rate: float = 0.01
    lr: float = 2.5e-4
    eps: float = 1e-5
    max_grad_norm: float = 0.5
    num_epochs: int = 2
    num_minibatches: int = 2

    def __post_init__(self) -> None:
        if self.schedule not in ("dagger", "teacher", "student"):
            raise ValueError(f"unknown teacher-forcing schedule {self.schedule!r}")
        if self.decay not in ("linear", "exponential"):
            raise ValueError(f"unknown decay {self.decay!r}")
        if not 0.0 < self.anneal_frac <= 1.0:
            raise ValueError("anneal_frac must be in (0, 1]")


def teacher_prob(cfg: ILConfig, progress: jax.Array) -> jax.Array:
    """Teacher-forcing probability f32[] at ``progress`` in [0, 1] through the IL phase."""
    if cfg.schedule == "teacher":
        return jnp.asarray(1.0, jnp.float32)
    if cfg.schedule == "student":
        return jnp.asarray(0.0, jnp.float32)
    x = jnp.clip(progress / cfg.anneal_frac, 0.0, 1.0)
    if cfg.decay == "linear":
        p = cfg.p_start * (1.0 - x)
    else:
        p = jnp.where(x < 1.0, cfg.p_start * cfg.exp_rate**x, 0.0)
    return jnp.asarray(p, jnp.float32)


def cross_entropy(target_probs: jax.Array, logits: jax.Array) -> jax.Array:
    """-sum_a target(a) log softmax(logits)(a), per row: [..., A], [..., A] -> [...]."""
    return -(target_probs * jax.nn.log_softmax(logits)).sum(-1)


def distill_loss_fn(network: Policy):
    """The GridToPix loss over a minibatch ``(carry0, transitions)``: the cross-entropy from
    the teacher's action distribution (its probabilities, stored by the rollout as
    ``target`` f32[T, n, M]) to the student's, over the student's flat support (M actions per
    agent, or the ``n ** A`` joint actions of a joint policy)."""

    def loss_fn(params, minibatch):
        carry0, tr = minibatch
        pi, _ = unroll(network, params, tr.obs, tr.start, carry0)
        student = flat_distribution(pi)
        ce = cross_entropy(tr.target, student.logits).mean()
        agree = (student.mode() == tr.target.argmax(-1)).astype(jnp.float32).mean()
        return ce, {"il_loss": ce, "agreement": agree, "entropy": pi.entropy().mean()}

    return loss_fn
