"""A two-agent task whose reward needs coordinated joint actions, for the joint-policy tests.

At the start of an episode both agents are shown a shift ``c`` in [0, K) (only on the first
step: later observations are blank, so the policy must remember it). On every step the joint
action ``(a0, a1)`` is *valid* when ``a1 == (a0 + c) % K``, which pays both agents 1; any other
pair pays nothing. Episodes last ``length`` steps. The valid pairs are K of the K * K: a joint
policy can spread its probability over all of them (high entropy, every pair valid), while a
product of independent marginals must give up one for the other (its valid mass is
``sum_x p0(x) p1((x + c) % K)``). Under an entropy bonus that is what separates them.

Views of one state: ``grid`` = ``{"vec": f32[2, K + 1]}`` (the shift one-hot on the first step,
and a first-step flag); ``pixels`` = ``{"img": uint8[2, 8, 8, 1]}`` (a bright cell at row
``c`` of column 1 on the first step, a corner marker per agent). Metric ``success``: the
fraction of valid joint actions in the episode. Its coordination types (``coordination``)
mark the valid pairs as joint actions (1) and the rest as uncoordinated (-1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env, RewardParts, RewardStructure, TimeStep

REWARD = RewardStructure(success_reward=1.0, alpha=0.0, name="terminal")


class CoordState(struct.PyTreeNode):
    shift: jax.Array  # int32[]
    t: jax.Array  # int32[]
    valid: jax.Array  # f32[] valid joint actions so far


class CoordParams(struct.PyTreeNode):
    length: jax.Array  # int32[]


class Coordination(Env):
    view_names = ("grid", "pixels")
    num_agents = 2

    def __init__(self, num_actions: int = 4, length: int = 4):
        self.num_actions = num_actions
        self.max_steps = length

    @property
    def default_params(self) -> CoordParams:
        return CoordParams(length=jnp.asarray(self.max_steps, jnp.int32))

    def _ts(self, parts: RewardParts, done, state: CoordState) -> TimeStep:
        return TimeStep(
            reward_parts=parts, terminated=jnp.asarray(False), truncated=jnp.asarray(done),
            time_frac=state.t / self.max_steps,
            metrics={"success": state.valid / jnp.maximum(state.t, 1)},
            reward=jnp.zeros((2,), jnp.float32),
        )

    def reset(self, key, params):
        shift = jax.random.randint(key, (), 0, self.num_actions)
        state = CoordState(shift, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32))
        return state, self._ts(RewardParts.zeros(2), False, state)

    def reset_eval(self, index, params, split="val"):
        return self.reset(jax.random.fold_in(jax.random.PRNGKey(11), index), params)

    def num_eval_episodes(self, split="val"):
        return 128

    def valid(self, state: CoordState, action: jax.Array) -> jax.Array:
        """bool[]: whether the joint action int32[2] is one of the K rewarded pairs."""
        return action[1] == (action[0] + state.shift) % self.num_actions

    def coordination(self, state, params):
        """int32[K * K]: 1 for the K valid pairs, -1 for the others (no individual pairs)."""
        a = jnp.arange(self.num_actions)
        ok = a[None, :] == (a[:, None] + state.shift) % self.num_actions
        return jnp.where(ok, 1, -1).reshape(-1).astype(jnp.int32)

    def oracle_action(self, state, params):
        """int32[2]: one valid pair, ``(0, c)`` (a deterministic expert)."""
        return jnp.stack([jnp.zeros((), jnp.int32), state.shift.astype(jnp.int32)])

    def step(self, key, state, action, params):
        ok = self.valid(state, action).astype(jnp.float32)
        state = state.replace(t=state.t + 1, valid=state.valid + ok)
        parts = RewardParts(success=jnp.full((2,), ok), progress=jnp.zeros((2,)),
                            indep=jnp.zeros((2,)))
        return state, self._ts(parts, state.t >= params.length, state)

    def view(self, name, state, params):
        self.check_view_name(name)
        first = state.t == 0
        if name == "grid":
            cue = jax.nn.one_hot(state.shift, self.num_actions) * first
            vec = jnp.concatenate([cue, first[None].astype(jnp.float32)])
            return {"vec": jnp.broadcast_to(vec, (2, self.num_actions + 1))}
        img = jnp.zeros((2, 8, 8, 1), jnp.uint8)
        img = img.at[:, state.shift, 1, 0].set(jnp.where(first, 255, 0).astype(jnp.uint8))
        img = img.at[jnp.arange(2), 7, jnp.arange(2) * 7, 0].set(128)
        return {"img": img}
