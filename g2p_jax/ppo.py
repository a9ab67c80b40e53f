"""Recurrent PPO (habitat-lab's PointNav recipe by default); A2C is the special case
``num_epochs=1, num_minibatches=1, clip=inf`` (see :meth:`PPOConfig.a2c`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from g2p_jax.networks import Policy, flat_distribution
from g2p_jax.rollout import Transition, unroll


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; defaults are habitat-lab's ppo_pointnav.yaml (v0.1.6).

    Attributes:
        lr, eps: Adam learning rate and epsilon.
        clip: PPO ratio clip (also clips the value loss, as habitat's use_clipped_value_loss,
            when ``clip_value``).
        num_epochs, num_minibatches: SGD passes over a rollout, and sequence minibatches per pass.
        value_coef, entropy_coef, max_grad_norm: loss weights and gradient clipping.
        gamma, gae_lambda: discount and GAE parameter.
        linear_decay: decay lr and clip linearly to 0 over the RL updates.
        normalize_advantage: standardise advantages per minibatch.
        coordination_coef: weight of the CORDIAL coordination loss (cordial-sync; 0: off),
            for a joint policy on an env with coordination types: ``-0.5 * (mean log p over
            the valid individual pairs + mean log p over the valid joint actions)`` per step.
        coordination_floor, coordination_anneal_steps: the loss's weight is annealed as
            ``max(floor, 1 - env_steps / anneal_steps)`` (cordial-sync:
            ``max(0.01, (5000 - episodes) / 5000)``; 0 anneal steps: the floor throughout);
            while it is above the floor the entropy bonus is off, as in cordial-sync.
        reward_scale: the critic learns, and the advantages are computed from, the rewards
            times this (e.g. 0.1 for a task paying 10 per event, so values and returns stay
            near 1); episode returns are reported unscaled.
        clip_value: clip the value loss as the ratio is clipped (habitat-lab); False: the plain
            squared error, so the critic may move by more than ``clip`` per update.
        self_imitation_coef: weight of a self-imitation term (0: off): the negative log
            probability of the actions taken on the rollout's steps that lead, within their
            episode and the rollout, to an episode the env scores ``success`` > 0.5, averaged
            over all steps (so it grows with the success rate). Under sparse rewards it weighs
            the rare successes' actions more against dense penalties (self-imitation
            learning, Oh et al. 2018, with the successes of the current rollout instead of a
            replay buffer). Needs a ``success`` metric.
    """

    lr: float = 2.5e-4
    eps: float = 1e-5
    clip: float = 0.1
    num_epochs: int = 4
    num_minibatches: int = 2
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    linear_decay: bool = True
    normalize_advantage: bool = True
    coordination_coef: float = 0.0
    coordination_floor: float = 0.01
    coordination_anneal_steps: int = 0
    reward_scale: float = 1.0
    clip_value: bool = True
    self_imitation_coef: float = 0.0

    def coordination_weight(self, env_steps: jax.Array) -> jax.Array:
        """f32[]: the CORDIAL loss's weight after ``env_steps`` environment steps."""
        if self.coordination_anneal_steps <= 0:
            return jnp.asarray(self.coordination_floor, jnp.float32)
        frac = env_steps.astype(jnp.float32) / self.coordination_anneal_steps
        return jnp.maximum(self.coordination_floor, 1.0 - frac).astype(jnp.float32)

    @classmethod
    def a2c(cls, **overrides: Any) -> PPOConfig:
        """Synchronous advantage actor-critic: one pass, no clipping."""
        base = dict(num_epochs=1, num_minibatches=1, clip=1e9, linear_decay=False)
        return cls(**{**base, **overrides})


def gae(
    reward: jax.Array, value: jax.Array, done: jax.Array, last_value: jax.Array,
    gamma: float, gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation.

    reward, value: f32[T, n, ...]; done: bool[T, n, ...] (episode ended after step t, so no
    bootstrap across it; truncation is treated as termination, as in habitat-lab); last_value:
    f32[n, ...]. Returns (advantages, returns), both f32[T, n, ...].
    """
    not_done = 1.0 - done.astype(jnp.float32)

    def body(next_adv_value, inputs):
        next_adv, next_value = next_adv_value
        r, v, nd = inputs
        delta = r + gamma * next_value * nd - v
        adv = delta + gamma * gae_lambda * nd * next_adv
        return (adv, v), adv

    _, adv = jax.lax.scan(
        body, (jnp.zeros_like(last_value), last_value), (reward, value, not_done), reverse=True
    )
    return adv, adv + value


def leads_to_success(ep_done: jax.Array, success: jax.Array) -> jax.Array:
    """f32[T, B]: 1 on the steps of a rollout whose episode ends in a success at that step or
    later within the rollout, else 0. ep_done: bool[T, B]; success: f32[T, B] (read where
    ep_done)."""
    won = ep_done & (success > 0.5)

    def body(after, inputs):
        won_t, done_t = inputs
        mark = won_t | (after & ~done_t)
        return mark, mark

    _, mark = jax.lax.scan(body, jnp.zeros_like(won[0]), (won, ep_done), reverse=True)
    return mark.astype(jnp.float32)


def cordial_loss(log_probs: jax.Array, coord: jax.Array) -> jax.Array:
    """cordial-sync's coordination loss f32[]: ``-0.5 * (mean log p over the joint actions of
    type 0 + mean log p over those of type > 0)``, averaged over rows. log_probs: f32[..., M]
    of a joint policy; coord: int[..., M] coordination types (-1 uncoordinated)."""

    def mean_over(mask):
        mask = mask.astype(jnp.float32)
        return (log_probs * mask).sum(-1) / jnp.maximum(mask.sum(-1), 1.0)

    return (-0.5 * (mean_over(coord == 0) + mean_over(coord > 0))).mean()


def ppo_loss_fn(network: Policy, cfg: PPOConfig, clip: jax.Array,
                coord_weight: jax.Array | float = 0.0):
    """The clipped PPO objective over a minibatch ``(carry0, (transitions, adv, returns,
    imitate))``: ``adv`` and ``returns`` have the shape of the values (f32[T, n], or
    f32[T, n, A] for a joint policy), the policy terms go through the distribution's
    ``log_prob`` and ``entropy``. With coordination types in the transitions and
    ``cfg.coordination_coef`` the CORDIAL loss is added at ``coord_weight``, the entropy
    bonus only once that weight is down to its floor. ``imitate`` (f32[T, n], or None) marks
    the steps of the self-imitation term (``cfg.self_imitation_coef``)."""

    def loss_fn(params, minibatch):
        carry0, (tr, adv, returns, imitate) = minibatch
        pi, value = unroll(network, params, tr.obs, tr.start, carry0)
        log_prob = pi.log_prob(tr.action)
        ratio = jnp.exp(log_prob - tr.log_prob)  # f32[T, n]
        if cfg.normalize_advantage:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        # A joint policy has one ratio per row and an advantage per agent ([T, n, A]): each
        # agent's return weighs the joint action that the agents took together.
        r = ratio.reshape(ratio.shape + (1,) * (adv.ndim - ratio.ndim))
        surrogate = jnp.minimum(r * adv, jnp.clip(r, 1.0 - clip, 1.0 + clip) * adv)
        policy_loss = -surrogate.mean()
        value_loss = jnp.square(value - returns)
        if cfg.clip_value:
            value_clipped = tr.value + jnp.clip(value - tr.value, -clip, clip)
            value_loss = jnp.maximum(value_loss, jnp.square(value_clipped - returns))
        value_loss = 0.5 * value_loss.mean()
        entropy = pi.entropy().mean()
        entropy_coef = cfg.entropy_coef
        extra = {}
        if cfg.coordination_coef and tr.coord is not None:
            coordination = cordial_loss(flat_distribution(pi).logits, tr.coord)
            entropy_coef = jnp.where(coord_weight > cfg.coordination_floor, 0.0, entropy_coef)
            policy_loss_all = policy_loss + cfg.coordination_coef * coord_weight * coordination
            extra = {"cordial_loss": coordination}
        else:
            policy_loss_all = policy_loss
        if imitate is not None:
            self_imitation = -(imitate * log_prob).mean()
            policy_loss_all = policy_loss_all + cfg.self_imitation_coef * self_imitation
            extra = {**extra, "self_imitation_loss": self_imitation,
                     "self_imitation_frac": imitate.mean()}
        loss = policy_loss_all + cfg.value_coef * value_loss - entropy_coef * entropy
        aux = {**extra,
            "policy_loss": policy_loss,
            "value_loss": value_loss,
            "entropy": entropy,
            "approx_kl": ((ratio - 1.0) - jnp.log(ratio)).mean(),
            "clip_frac": (jnp.abs(ratio - 1.0) > clip).astype(jnp.float32).mean(),
        }
        return loss, aux

    return loss_fn


def ppo_batch(
    transitions: Transition, last_value: jax.Array, cfg: PPOConfig
) -> tuple[Transition, jax.Array, jax.Array, jax.Array | None]:
    """A rollout made ready for :func:`ppo_loss_fn`: ``(transitions, advantages, returns,
    imitate)``, ``imitate`` f32[T, R] the self-imitation term's steps (None when that term is
    off): :func:`leads_to_success`, repeated over the agents' rows of a per-agent policy."""
    adv, returns = gae(
        transitions.reward * cfg.reward_scale, transitions.value, transitions.done, last_value,
        cfg.gamma, cfg.gae_lambda,
    )
    imitate = None
    if cfg.self_imitation_coef:
        if "success" not in transitions.ep_metrics:
            raise ValueError("ppo.self_imitation_coef needs an env with a 'success' metric; "
                             f"this one has {sorted(transitions.ep_metrics)}")
        per_env = leads_to_success(transitions.ep_done, transitions.ep_metrics["success"])
        imitate = jnp.repeat(per_env, transitions.log_prob.shape[1] // per_env.shape[1], axis=1)
    # The episode bookkeeping is not part of the loss; drop it so minibatching ignores it.
    tr = transitions._replace(ep_done=None, ep_metrics=None)
    return tr, adv, returns, imitate
