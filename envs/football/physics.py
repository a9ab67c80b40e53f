"""The football world's physics: an MJX model driven through brax's MJX pipeline.

What brax gives: ``brax.io.mjcf.loads`` turns the MJCF below into a brax ``System`` (the MJX
model), and :class:`brax.envs.base.PipelineEnv` with ``backend="mjx"`` steps it
(``pipeline_init`` / ``pipeline_step``: ``substeps`` MJX steps per env step in a ``lax.scan``)
and keeps the whole pipeline state (a ``brax.mjx.base.State``: MJX data plus brax's
kinematics), which ``brax.io.html.render`` can show. :class:`FootballPhysics` is that
pipeline env; its own ``reset``/``step`` make it a complete brax env of the bare physics
(ctrl in, positions out). What our protocol adds lives in :mod:`g2p_envs.football.env`: the
rules of possession, passes, shots, tackles and the keeper, the scripted opponents, the
actions, rewards, views and fixed evaluation episodes.

Bodies: our three players, the defender, the keeper (each a disc with two slide joints, x and
y, and two velocity servos: force = kv (target - v), kv = mass / ``player_response``), and the
ball (two slide joints with joint damping = mass / ``ball_decay``, so a free ball's speed
decays as exp(-t / ball_decay); MuJoCo's Euler integrator treats that damping implicitly).
Contacts: explicit frictionless pairs between players only, so players push each other and
cannot overlap; the ball touches players only through the rules. No gravity: bodies stay on
the plane.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
from brax.envs.base import PipelineEnv
from brax.envs.base import State as BraxState
from brax.io import mjcf

from g2p_envs.football.config import FootballConfig
from g2p_envs.mjx_util import vmap_in_blocks

NUM_PLAYERS = 5  # ours 0, 1, 2; the defender 3; the keeper 4
DEFENDER, KEEPER, BALL = 3, 4, 5


def model_xml(cfg: FootballConfig) -> str:
    """MJCF of the world: bodies ``p0`` .. ``p4`` (players), then ``ball``."""
    h = cfg.dt / cfg.substeps
    kv = cfg.player_mass / cfg.player_response
    bodies, actuators, pairs = [], [], []
    for i in range(NUM_PLAYERS):
        bodies.append(
            f'<body name="p{i}">'
            f'<joint name="x{i}" type="slide" axis="1 0 0"/>'
            f'<joint name="y{i}" type="slide" axis="0 1 0"/>'
            f'<geom name="g{i}" type="sphere" size="{cfg.player_radius}" '
            f'mass="{cfg.player_mass}" contype="0" conaffinity="0"/></body>'
        )
        actuators += [f'<velocity joint="x{i}" kv="{kv}"/>',
                      f'<velocity joint="y{i}" kv="{kv}"/>']
        pairs += [f'<pair geom1="g{i}" geom2="g{k}" condim="1" '
                  f'solref="{cfg.contact_timeconst} 1"/>' for k in range(i + 1, NUM_PLAYERS)]
    damping = cfg.ball_mass / cfg.ball_decay
    bodies.append(
        '<body name="ball">'
        f'<joint name="bx" type="slide" axis="1 0 0" damping="{damping}"/>'
        f'<joint name="by" type="slide" axis="0 1 0" damping="{damping}"/>'
        f'<geom name="gb" type="sphere" size="{cfg.ball_radius}" mass="{cfg.ball_mass}" '
        'contype="0" conaffinity="0"/></body>'
    )
    return (
        '<mujoco model="football_3v1">'
        f'<option timestep="{h}" integrator="Euler" gravity="0 0 0" '
        f'iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_iterations}"/>'
        f'<worldbody>{"".join(bodies)}</worldbody>'
        f'<actuator>{"".join(actuators)}</actuator>'
        f'<contact>{"".join(pairs)}</contact>'
        "</mujoco>"
    )


class FootballPhysics(PipelineEnv):
    """brax's MJX pipeline env over :func:`model_xml`.

    Generalised coordinates: ``q`` = ``qd`` layout f32[12] = (x, y) of p0 .. p4, then the
    ball's; ``ctrl`` f32[10] = the players' target velocities (x, y) in m/s.
    """

    # Vmapped on a CPU, worlds step in blocks of this many (see g2p_envs.mjx_util).
    block_size: int = 64

    def __init__(self, cfg: FootballConfig):
        with warnings.catch_warnings():
            # brax warns on every load that its own pipelines are unmaintained; this one is
            # MJX's, which brax only drives.
            warnings.simplefilter("ignore", UserWarning)
            sys = mjcf.loads(model_xml(cfg))
        super().__init__(sys, backend="mjx", n_frames=cfg.substeps)
        self.cfg = cfg
        zeros = jnp.zeros((NUM_PLAYERS + 1, 2), jnp.float32)
        self._template = self.init_pipeline(zeros, zeros)
        self._advance = vmap_in_blocks(self._advance_unblocked, lambda: self.block_size)

    def init_pipeline(self, pos: jax.Array, vel: jax.Array) -> BraxState:
        """Pipeline state of bodies at ``pos``/``vel`` f32[6, 2] (players, then the ball)."""
        return self.pipeline_init(pos.reshape(-1), vel.reshape(-1))

    def _advance_unblocked(self, pos: jax.Array, vel: jax.Array, target_vel: jax.Array
                           ) -> tuple[jax.Array, jax.Array]:
        data = self._template.replace(qpos=pos.reshape(-1), qvel=vel.reshape(-1))
        new = self.pipeline_step(data, target_vel.reshape(-1))
        return new.q.reshape(-1, 2), new.qd.reshape(-1, 2)

    def advance(self, pos: jax.Array, vel: jax.Array, target_vel: jax.Array
                ) -> tuple[jax.Array, jax.Array]:
        """One env step (``substeps`` MJX steps) from bodies at ``pos``/``vel`` f32[6, 2]
        (players, then the ball), the players servoing to ``target_vel`` f32[5, 2]. Returns
        the new (pos, vel), f32[6, 2] each. The env state keeps only positions and velocities:
        every step starts from one template of MJX data (as MJX recomputes all else from
        them), so ``brax.io.html`` pictures rebuild pipeline states with
        :meth:`init_pipeline`. Vmapped on a CPU, in blocks of :attr:`block_size` worlds."""
        return self._advance(pos, vel, target_vel)

    # -- brax's Env API over the bare physics (not used by the task env) --
    def reset(self, rng: jax.Array) -> BraxState:
        """brax reset: the scenario's start positions, at rest (``rng`` unused)."""
        cfg = self.cfg
        starts = [*cfg.our_start, cfg.defender_start, cfg.keeper_start, cfg.ball_start]
        pos = jnp.array([[x * cfg.x_scale, y * cfg.y_scale] for x, y in starts], jnp.float32)
        ps = self.init_pipeline(pos, jnp.zeros_like(pos))
        zero = jnp.zeros(())
        return BraxState(pipeline_state=ps, obs=ps.q, reward=zero, done=zero)

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        """brax step: ``action`` = ctrl f32[10], the players' target velocities."""
        ps = self.pipeline_step(state.pipeline_state, action)
        return state.replace(pipeline_state=ps, obs=ps.q)
