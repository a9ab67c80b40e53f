"""MJX model of MPE's particle world: discs on a plane with damping, a speed limit and contacts.

Each agent is a body with two slide joints (x, y) and two motors; landmarks are mocap bodies
(static, placed per episode). One env step is one MuJoCo step of ``dt`` with the Euler
integrator, whose joint damping is implicit:

    v' = (m v + dt f) / (m + dt D),   p' = p + dt v'.

MPE integrates ``v' = (1 - d) v + dt u / m`` then ``p' = p + dt v'``. Choosing
``dt D / m = d / (1 - d)`` and the motor force ``f = u / (1 - d)`` makes the two the same
update, so away from contacts the MJX world moves exactly as MPE's. MPE clips the speed before
the position update; MuJoCo has no speed limit, so the step is corrected afterwards
(``v'' = clip(v')``, ``p'' = p' - dt (v' - v'')``), which is again MPE's update.

Contacts differ: MPE pushes overlapping discs apart with a stiff penalty force
(100 * 0.001 * softplus(-(dist - r1 - r2) / 0.001)); MuJoCo uses soft constraints whose time
constant must be at least 2 dt to be stable at dt = 0.1, so its contacts are softer. Only
explicit frictionless contact pairs (agent-agent and agent-landmark) are checked, with few
solver iterations. The difference is measured against JaxMARL in the tests and stated in
results/predator_prey/README.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from g2p_envs.mjx_util import import_mjx, vmap_in_blocks
from g2p_envs.predator_prey.config import PredatorPreyConfig

mjx = import_mjx()


def model_xml(cfg: PredatorPreyConfig) -> str:
    """MJCF of the world: predators, then prey, then landmarks."""
    n_agents, d = cfg.num_agents_total, cfg.damping
    joint_damping = d / (1.0 - d) * cfg.mass / cfg.dt
    bodies, actuators, pairs = [], [], []
    sizes = [cfg.predator_size] * cfg.num_predators + [cfg.prey_size] * cfg.prey_count
    for i, size in enumerate(sizes):
        bodies.append(
            f'<body name="agent{i}">'
            f'<joint name="x{i}" type="slide" axis="1 0 0" damping="{joint_damping}"/>'
            f'<joint name="y{i}" type="slide" axis="0 1 0" damping="{joint_damping}"/>'
            f'<geom name="g{i}" type="sphere" size="{size}" mass="{cfg.mass}" '
            'contype="0" conaffinity="0"/></body>'
        )
        actuators += [f'<motor joint="x{i}" gear="1"/>', f'<motor joint="y{i}" gear="1"/>']
    for j in range(cfg.num_landmarks):
        bodies.append(
            f'<body name="landmark{j}" mocap="true">'
            f'<geom name="l{j}" type="sphere" size="{cfg.landmark_size}" '
            'contype="0" conaffinity="0"/></body>'
        )
    solref = f'solref="{cfg.contact_timeconst} {cfg.contact_dampratio}"'
    for i in range(n_agents):
        for k in range(i + 1, n_agents):
            pairs.append(f'<pair geom1="g{i}" geom2="g{k}" condim="1" {solref}/>')
        for j in range(cfg.num_landmarks):
            pairs.append(f'<pair geom1="g{i}" geom2="l{j}" condim="1" {solref}/>')
    return (
        '<mujoco model="predator_prey">'
        f'<option timestep="{cfg.dt}" integrator="Euler" gravity="0 0 0" '
        f'iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_iterations}"/>'
        f'<worldbody>{"".join(bodies)}</worldbody>'
        f'<actuator>{"".join(actuators)}</actuator>'
        f'<contact>{"".join(pairs)}</contact>'
        "</mujoco>"
    )


# Discrete action -> unit direction (no-op, -x, +x, -y, +y), MPE's order.
DIRECTIONS = jnp.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


class Physics:
    """The compiled MJX world of one config. ``step`` is pure and jittable."""

    def __init__(self, cfg: PredatorPreyConfig):
        self.cfg = cfg
        self.mj_model = mujoco.MjModel.from_xml_string(model_xml(cfg))
        self.model = mjx.put_model(self.mj_model)
        self.template = mjx.make_data(self.model)
        n = cfg.num_agents_total
        self.accel = jnp.array(
            [cfg.predator_accel] * cfg.num_predators + [cfg.prey_accel] * cfg.prey_count,
            jnp.float32,
        )
        self.max_speed = jnp.array(
            [cfg.predator_max_speed] * cfg.num_predators + [cfg.prey_max_speed] * cfg.prey_count,
            jnp.float32,
        )
        self.sizes = jnp.array(
            [cfg.predator_size] * cfg.num_predators + [cfg.prey_size] * cfg.prey_count,
            jnp.float32,
        )
        self.num_agents = n

        self._step = vmap_in_blocks(self.step_unblocked, lambda: self.block_size)

    # Vmapped on a CPU, worlds step in blocks of this many (g2p_envs.mjx_util: larger MJX
    # batches inside a rollout deadlocked XLA's CPU runtime).
    block_size: int = 64

    def step(self, pos: jax.Array, vel: jax.Array, landmarks: jax.Array,
             action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One step of ``dt``: :meth:`step_unblocked`, whose shapes it takes and gives;
        vmapped on a CPU, it steps the batch in blocks of :attr:`block_size` worlds."""
        return self._step(pos, vel, landmarks, action)

    def step_unblocked(self, pos: jax.Array, vel: jax.Array, landmarks: jax.Array,
                       action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One step of ``dt``.

        Args:
            pos, vel: f32[N, 2] of every agent (predators first, then prey).
            landmarks: f32[L, 2].
            action: int32[N] discrete actions in [0, 5).

        Returns:
            (pos, vel) after the step, f32[N, 2] each.
        """
        cfg = self.cfg
        u = DIRECTIONS[action] * self.accel[:, None]  # MPE's action force (sensitivity = accel)
        force = u / (1.0 - cfg.damping)
        zeros = jnp.zeros((landmarks.shape[0], 1), landmarks.dtype)
        data = self.template.replace(
            qpos=pos.reshape(-1),
            qvel=vel.reshape(-1),
            ctrl=force.reshape(-1),
            mocap_pos=jnp.concatenate([landmarks, zeros], axis=1),
        )
        data = mjx.step(self.model, data)
        new_pos = data.qpos.reshape(-1, 2)
        new_vel = data.qvel.reshape(-1, 2)
        speed = jnp.linalg.norm(new_vel, axis=-1, keepdims=True)
        clipped = new_vel * jnp.minimum(1.0, self.max_speed[:, None] / jnp.maximum(speed, 1e-12))
        return new_pos - cfg.dt * (new_vel - clipped), clipped
