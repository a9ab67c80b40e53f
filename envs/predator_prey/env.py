"""Visual predator-prey: n learning predators chase n/3 faster scripted prey among landmarks.

The agent axis is the predators' (the prey belong to the environment). One state, two views:

- ``grid``: each predator's vector, MPE's adversary observation: own velocity and position,
  landmarks relative to it, the other agents (predators, then prey) relative to it, and the prey
  velocities: ``{"vec": f32[n, 4 + 2 L + 2 (n - 1) + 4 P]}``.
- ``pixels``: a top-down image per predator, ``{"rgb": uint8[n, S, S, 3]}``: landmarks grey,
  prey blue, other predators red and the predator itself green, over a dark background with the
  spawn square [-1, 1]^2 a shade lighter.

Rewards are shared by all predators (MPE simple_tag): ``RewardParts.success`` counts
predator-prey collisions (discs overlapping) at this step, ``indep`` is -0.1 x the sum over
predators of the distance to the nearest prey; see :data:`config.REWARD_STRUCTURES`. Episodes end
by truncation after ``max_steps``. Metrics: ``collisions`` (cumulative over the episode). The
env never scores a reward structure itself: :class:`~g2p_envs.core.EpisodeStats` reports the
episode's ``return`` (per predator; all predators share the reward) and ``team_return``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from g2p_envs.core import Env, RewardParts, TimeStep, eval_episode_key
from g2p_envs.predator_prey.config import PredatorPreyConfig
from g2p_envs.predator_prey.physics import DIRECTIONS, Physics
from g2p_envs.render import raster

NO_OP, LEFT, RIGHT, DOWN, UP = range(5)


class PredatorPreyState(struct.PyTreeNode):
    """pos, vel: f32[N, 2] of every agent (predators, then prey); landmarks: f32[L, 2];
    t: int32[] steps taken; collisions: f32[] predator-prey collisions so far this episode."""

    pos: jax.Array
    vel: jax.Array
    landmarks: jax.Array
    t: jax.Array
    collisions: jax.Array


class PredatorPreyParams(struct.PyTreeNode):
    max_steps: jax.Array  # int32[]


COLOURS = {
    "background": (24, 24, 32),
    "arena": (48, 48, 60),
    "landmark": (150, 150, 150),
    "prey": (60, 120, 255),
    "predator": (230, 60, 50),
    "self": (60, 230, 80),
}


def bound_penalty(pos: jax.Array) -> jax.Array:
    """MPE simple_tag's penalty for leaving the arena, summed over x and y: f32[...]."""
    x = jnp.abs(pos)
    pen = jnp.where(x < 0.9, 0.0, jnp.where(x < 1.0, (x - 0.9) * 10.0,
                                              jnp.minimum(jnp.exp(2.0 * x - 2.0), 10.0)))
    return pen.sum(-1)


class PredatorPrey(Env):
    """MPE simple_tag with n predators as the learners, on MJX physics."""

    view_names = ("grid", "pixels")
    num_actions = 5
    # Evaluation runs the fixed episodes 64 at a time: a few hundred MJX episodes at once inside
    # the episode loop deadlocked XLA's CPU runtime (see g2p_jax.evaluate.make_evaluate).
    eval_block_size = 64

    def __init__(self, cfg: PredatorPreyConfig):
        self.cfg = cfg
        self.physics = Physics(cfg)
        self.num_agents = cfg.num_predators
        self.num_prey = cfg.prey_count
        self.max_steps = cfg.max_steps

    @property
    def default_params(self) -> PredatorPreyParams:
        return PredatorPreyParams(max_steps=jnp.asarray(self.cfg.max_steps, jnp.int32))

    # ------------------------------------------------------------------ episodes
    def init_state(self, pos: jax.Array, landmarks: jax.Array) -> PredatorPreyState:
        """A state at rest with the given agent (f32[N, 2]) and landmark (f32[L, 2]) positions."""
        zero = jnp.zeros((), jnp.float32)
        return PredatorPreyState(pos=pos, vel=jnp.zeros_like(pos), landmarks=landmarks,
                                 t=jnp.zeros((), jnp.int32), collisions=zero)

    def _timestep(self, state: PredatorPreyState, parts: RewardParts, done) -> TimeStep:
        metrics = {"collisions": state.collisions}
        return TimeStep(reward_parts=parts, terminated=jnp.asarray(False),
                        truncated=jnp.asarray(done), time_frac=state.t / self.cfg.max_steps,
                        metrics=metrics, reward=jnp.zeros((self.num_agents,), jnp.float32))

    def reset(self, key: jax.Array, params: PredatorPreyParams
              ) -> tuple[PredatorPreyState, TimeStep]:
        cfg = self.cfg
        key_agents, key_landmarks = jax.random.split(key)
        pos = jax.random.uniform(key_agents, (cfg.num_agents_total, 2), jnp.float32,
                                 -cfg.spawn_range, cfg.spawn_range)
        landmarks = jax.random.uniform(key_landmarks, (cfg.num_landmarks, 2), jnp.float32,
                                       -cfg.landmark_range, cfg.landmark_range)
        state = self.init_state(pos, landmarks)
        return state, self._timestep(state, RewardParts.zeros(self.num_agents), False)

    def num_eval_episodes(self, split: str = "val") -> int:
        return self.cfg.num_eval_episodes

    def reset_eval(self, index: jax.Array, params: PredatorPreyParams, split: str = "val"
                   ) -> tuple[PredatorPreyState, TimeStep]:
        """Fixed evaluation episode ``index`` (its initial layout is seeded by the index)."""
        return self.reset(eval_episode_key(self.cfg.eval_seed, index, split), params)

    # ------------------------------------------------------------------ dynamics
    def prey_actions(self, key: jax.Array, state: PredatorPreyState) -> jax.Array:
        """int32[P] actions of the prey.

        "escape": each prey takes the action whose one-step prediction (its own damped, clipped
        motion; predators at constant velocity) is farthest from the nearest predator, less
        MPE's out-of-arena penalty. "random": uniform actions.
        """
        cfg, n = self.cfg, self.cfg.num_predators
        if cfg.prey_policy == "random":
            return jax.random.randint(key, (self.num_prey,), 0, self.num_actions)
        pos, vel = state.pos[n:], state.vel[n:]  # [P, 2]
        v = (1.0 - cfg.damping) * vel[:, None] + DIRECTIONS[None] * cfg.prey_accel * cfg.dt
        speed = jnp.linalg.norm(v, axis=-1, keepdims=True)
        v = v * jnp.minimum(1.0, cfg.prey_max_speed / jnp.maximum(speed, 1e-12))
        nxt = pos[:, None] + cfg.dt * v  # [P, 5, 2]
        predators = state.pos[:n] + cfg.dt * state.vel[:n]  # [n, 2]
        dist = jnp.linalg.norm(nxt[:, :, None] - predators[None, None], axis=-1).min(-1)
        return jnp.argmax(dist - bound_penalty(nxt), axis=-1).astype(jnp.int32)

    def oracle_action(self, state: PredatorPreyState, params: PredatorPreyParams) -> jax.Array:
        """int32[n]: a scripted chaser (the task's reference policy and privileged teacher).
        Predator i pursues prey ``i mod P`` (so at n = 6 three predators close in on each of
        the two prey): it takes the action whose one-step prediction (its own damped, clipped
        motion) is nearest that prey's position one step ahead at its current velocity. Blind
        to landmarks and to the prey's escape."""
        cfg, n = self.cfg, self.cfg.num_predators
        pos, vel = state.pos[:n], state.vel[:n]
        v = (1.0 - cfg.damping) * vel[:, None] + DIRECTIONS[None] * cfg.predator_accel * cfg.dt
        speed = jnp.linalg.norm(v, axis=-1, keepdims=True)
        v = v * jnp.minimum(1.0, cfg.predator_max_speed / jnp.maximum(speed, 1e-12))
        nxt = pos[:, None] + cfg.dt * v  # [n, 5, 2]
        prey = state.pos[n:] + cfg.dt * state.vel[n:]  # [P, 2]
        target = prey[jnp.arange(n) % self.num_prey]  # [n, 2]
        return jnp.argmin(jnp.linalg.norm(nxt - target[:, None], axis=-1), axis=-1).astype(
            jnp.int32)

    def collisions(self, pos: jax.Array) -> jax.Array:
        """f32[] number of overlapping predator-prey pairs (MPE's is_collision)."""
        n, sizes = self.cfg.num_predators, self.physics.sizes
        dist = jnp.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)  # [n, P]
        return (dist < sizes[:n, None] + sizes[None, n:]).sum().astype(jnp.float32)

    def shaping(self, pos: jax.Array) -> jax.Array:
        """f32[] MPE's shaped adversary term: -0.1 x sum over predators of the nearest-prey
        distance."""
        n = self.cfg.num_predators
        dist = jnp.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)
        return -0.1 * dist.min(axis=1).sum()

    def step(self, key: jax.Array, state: PredatorPreyState, action: jax.Array,
             params: PredatorPreyParams) -> tuple[PredatorPreyState, TimeStep]:
        """``action``: int32[n] of the predators; the prey act by :meth:`prey_actions`."""
        actions = jnp.concatenate([action.astype(jnp.int32), self.prey_actions(key, state)])
        pos, vel = self.physics.step(state.pos, state.vel, state.landmarks, actions)
        hits, shaping = self.collisions(pos), self.shaping(pos)
        state = state.replace(pos=pos, vel=vel, t=state.t + 1, collisions=state.collisions + hits)
        ones = jnp.ones((self.num_agents,), jnp.float32)
        parts = RewardParts(success=hits * ones, progress=0.0 * ones, indep=shaping * ones)
        return state, self._timestep(state, parts, state.t >= params.max_steps)

    # ------------------------------------------------------------------ views
    def view(self, name: str, state: PredatorPreyState, params: PredatorPreyParams) -> dict:
        self.check_view_name(name)
        if name == "grid":
            return {"vec": self.vector_obs(state)}
        return {"rgb": self.images(state)}

    def vector_obs(self, state: PredatorPreyState) -> jax.Array:
        """f32[n, 4 + 2 L + 2 (N - 1) + 2 P] (MPE's adversary observation, per predator)."""
        n, total = self.cfg.num_predators, self.cfg.num_agents_total

        def one(i):
            own = state.pos[i]
            others = jnp.delete(state.pos, i, axis=0, assume_unique_indices=True) - own
            return jnp.concatenate([
                state.vel[i], own, (state.landmarks - own).reshape(-1),
                others.reshape(-1), state.vel[n:total].reshape(-1),
            ])

        return jax.vmap(one)(jnp.arange(n))

    def images(self, state: PredatorPreyState) -> jax.Array:
        """uint8[n, S, S, 3]: one top-down image per predator (itself green)."""
        cfg, n = self.cfg, self.cfg.num_predators
        size, extent = cfg.image_size, cfg.view_extent
        c = {k: jnp.array(v, jnp.uint8) for k, v in COLOURS.items()}
        background = jnp.broadcast_to(c["background"], (size, size, 3))
        background = raster.fill_square(background, cfg.spawn_range, c["arena"], extent)
        # Draw order: landmarks, prey, predators (so a predator on a prey shows on top).
        centres = jnp.concatenate([state.landmarks, state.pos[n:], state.pos[:n]])
        radii = jnp.concatenate([
            jnp.full((cfg.num_landmarks,), cfg.landmark_size),
            self.physics.sizes[n:], self.physics.sizes[:n],
        ])
        base = jnp.concatenate([
            jnp.broadcast_to(c["landmark"], (cfg.num_landmarks, 3)),
            jnp.broadcast_to(c["prey"], (self.num_prey, 3)),
            jnp.broadcast_to(c["predator"], (n, 3)),
        ])

        def one(i):
            colours = base.at[cfg.num_landmarks + self.num_prey + i].set(c["self"])
            return raster.draw_discs(centres, radii, colours, background, extent)

        return jax.vmap(one)(jnp.arange(n))
