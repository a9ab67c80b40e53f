"""A tiny two-view task for testing the learning library without a real environment.

Each step shows every agent a cue in [0, K); the right action is ``(cue + shift) % K``. The
``grid`` view gives the cue one-hot, the ``pixels`` view a 12x12 image with a bright cell at the
cue's position (plus a constant per-agent pattern), so both views carry the same state.
Episodes last ``length`` steps (truncation); success in an episode = fraction of right actions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env, RewardParts, RewardStructure, TimeStep

REWARD = RewardStructure(success_reward=1.0, alpha=0.0, name="terminal")


class ToyState(struct.PyTreeNode):
    cue: jax.Array  # int32[A]
    t: jax.Array  # int32[]
    correct: jax.Array  # f32[A] right actions so far
    index: jax.Array  # int32[] eval episode index (or -1)


class ToyParams(struct.PyTreeNode):
    shift: jax.Array  # int32[]


class Toy(Env):
    view_names = ("grid", "pixels")

    def __init__(self, num_actions: int = 4, num_agents: int = 1, length: int = 8):
        self.num_actions = num_actions
        self.num_agents = num_agents
        self.max_steps = length

    @property
    def default_params(self) -> ToyParams:
        return ToyParams(shift=jnp.asarray(1, jnp.int32))

    def _ts(self, parts, done, t, correct):
        frac = correct.mean() / jnp.maximum(t, 1)
        return TimeStep(
            reward_parts=parts, terminated=jnp.asarray(False), truncated=done,
            time_frac=t / self.max_steps, metrics={"success": frac},
            reward=jnp.zeros((self.num_agents,)),
        )

    def reset(self, key, params):
        cue = jax.random.randint(key, (self.num_agents,), 0, self.num_actions)
        state = ToyState(cue, jnp.zeros((), jnp.int32), jnp.zeros((self.num_agents,)),
                         jnp.asarray(-1))
        return state, self._ts(RewardParts.zeros(self.num_agents), jnp.asarray(False), 0,
                               state.correct)

    def reset_eval(self, index, params, split):
        state, ts = self.reset(jax.random.fold_in(jax.random.PRNGKey(7), index), params)
        return state.replace(index=index), ts

    def num_eval_episodes(self, split):
        return 64

    def oracle_action(self, state, params):
        return (state.cue + params.shift) % self.num_actions

    def step(self, key, state, action, params):
        right = (action == self.oracle_action(state, params)).astype(jnp.float32)
        t = state.t + 1
        correct = state.correct + right
        parts = RewardParts(right, jnp.zeros_like(right), jnp.zeros_like(right))
        cue = jax.random.randint(key, (self.num_agents,), 0, self.num_actions)
        new = ToyState(cue, t, correct, state.index)
        return new, self._ts(parts, t >= self.max_steps, t, correct)

    def view(self, name, state, params):
        self.check_view_name(name)
        if name == "grid":
            return {"vec": jax.nn.one_hot(state.cue, self.num_actions)}
        img = jnp.zeros((self.num_agents, 12, 12, 1), jnp.uint8)
        rows = jnp.arange(self.num_agents)
        img = img.at[rows, 2 + state.cue, 3, 0].set(255)
        img = img.at[rows, 0, rows % 12, 0].set(128)
        return {"img": img}
