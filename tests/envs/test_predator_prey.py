"""Predator-prey: MPE's update rule on MJX, collisions and rewards, the escape policy, the
scripted chaser, views."""

import dataclasses
import functools
import os
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.core import EpisodeStats
from g2p_envs.predator_prey import PRESETS, REWARD_STRUCTURES, PredatorPrey, PredatorPreyConfig
from g2p_envs.predator_prey.env import COLOURS, DOWN, LEFT, NO_OP, RIGHT, UP
from g2p_envs.render import raster
from g2p_envs.testing import check_env

KEY = jax.random.PRNGKey(0)


@functools.cache
def env() -> PredatorPrey:
    return PredatorPrey(PRESETS["test"])


@functools.cache
def jitted(name):
    e = env()
    if name == "physics":
        return jax.jit(e.physics.step)
    if name in ("grid", "pixels"):
        return jax.jit(functools.partial(e.view, name))
    return jax.jit(getattr(e, name))


def far_apart():
    """Predators, prey and landmarks far from one another (no contacts for a few steps)."""
    pos = jnp.array([[-0.8, -0.8], [0.8, -0.8], [-0.8, 0.8], [0.8, 0.8]])
    landmarks = jnp.array([[0.0, 0.0], [0.0, 0.6]])
    return env().init_state(pos, landmarks)


def test_free_motion_is_mpes_update_exactly():
    cfg = env().cfg
    s = far_apart()
    action = jnp.array([RIGHT, UP, NO_OP, LEFT])
    pos, vel = s.pos, s.vel
    for _ in range(3):
        accel = jnp.array([cfg.predator_accel] * 3 + [cfg.prey_accel])[:, None]
        u = jnp.array([[1, 0], [0, 1], [0, 0], [-1, 0]], jnp.float32) * accel
        want_v = (1 - cfg.damping) * vel + cfg.dt * u
        speed = jnp.linalg.norm(want_v, axis=-1, keepdims=True)
        limit = jnp.array([1.0, 1.0, 1.0, 1.3])[:, None]
        want_v = want_v * jnp.minimum(1.0, limit / jnp.maximum(speed, 1e-9))
        want_p = pos + cfg.dt * want_v
        pos, vel = jitted("physics")(pos, vel, s.landmarks, action)
        np.testing.assert_allclose(vel, want_v, atol=1e-6)
        np.testing.assert_allclose(pos, want_p, atol=1e-6)
    # From rest, one step of +x: v = accel dt = 0.3, p moves by 0.03 (MPE's numbers).
    p1, v1 = jitted("physics")(s.pos, s.vel, s.landmarks, action)
    np.testing.assert_allclose(v1[0], [0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(p1[0] - s.pos[0], [0.03, 0.0], atol=1e-6)


def test_speed_limits_hold_under_constant_thrust():
    e = env()
    s = far_apart()
    # Far outside the arena and moving apart: no contacts on the way.
    pos, vel = jnp.array([[-3.0, -3.0], [3.0, -3.0], [-3.0, 3.0], [3.0, 3.0]]), s.vel
    for _ in range(30):
        pos, vel = jitted("physics")(pos, vel, s.landmarks, jnp.array([RIGHT, UP, LEFT, RIGHT]))
    speed = np.linalg.norm(vel, axis=-1)
    np.testing.assert_allclose(speed, [1.0, 1.0, 1.0, 1.3], rtol=1e-5)
    assert e.physics.max_speed.shape == (4,)


def test_contacts_push_discs_apart_and_landmarks_stay():
    s = far_apart()
    # A predator driven into a landmark never passes through it.
    pos = s.pos.at[0].set(jnp.array([-0.5, 0.0]))
    vel = s.vel
    for _ in range(25):
        pos, vel = jitted("physics")(pos, vel, s.landmarks, jnp.array([RIGHT, 0, 0, 0]))
    gap = float(jnp.linalg.norm(pos[0] - s.landmarks[0]))
    assert gap > 0.2, gap  # centre never reaches the landmark's radius (0.2)
    assert float(pos[0, 0]) < 0.0  # still on the near side


@pytest.mark.slow
def test_collisions_and_both_reward_structures():
    e = env()
    prey = jnp.array([0.3, 0.3])
    pos = jnp.array([[0.3 + 0.1, 0.3], [-0.7, -0.7], [0.3, 0.3 - 0.12], prey])
    s = e.init_state(pos, jnp.array([[-0.9, 0.9], [0.9, -0.9]]))
    assert float(e.collisions(s.pos)) == 2.0  # 0.1 and 0.12 < 0.125
    nearest = np.array([0.1, np.hypot(1.0, 1.0), 0.12])
    np.testing.assert_allclose(float(e.shaping(s.pos)), -0.1 * nearest.sum(), rtol=1e-6)
    wrapped = {name: EpisodeStats(e, structure) for name, structure in REWARD_STRUCTURES.items()}
    # Two predators right on the prey: still overlapping after one step (the prey moves at
    # most 0.04 per step).
    s = e.init_state(pos.at[0].set(prey + 0.01).at[2].set(prey - 0.01), s.landmarks)
    for name, w in wrapped.items():
        state, _ = w.reset(KEY, e.default_params)
        state = state.replace(env_state=s)
        _, ts = w.step(KEY, state, jnp.zeros(3, jnp.int32), e.default_params)
        hits = float(ts.reward_parts.success[0])
        expected = 10.0 * hits + (float(ts.reward_parts.indep[0]) if name == "shaped" else 0.0)
        np.testing.assert_allclose(ts.reward, expected, rtol=1e-6)  # shared by all predators
        assert hits >= 1.0


def test_escape_policy_runs_from_the_nearest_predator():
    e = env()
    landmarks = jnp.array([[-0.9, 0.9], [0.9, -0.9]])
    # A predator just to the prey's left: the prey goes right (+x).
    s = e.init_state(jnp.array([[-0.3, 0.0], [-0.9, -0.9], [-0.9, -0.5], [0.0, 0.0]]), landmarks)
    assert int(jitted("prey_actions")(KEY, s)[0]) == RIGHT
    # One above it: the prey goes down.
    s = e.init_state(jnp.array([[0.0, 0.3], [-0.9, -0.9], [-0.9, -0.5], [0.0, 0.0]]), landmarks)
    assert int(jitted("prey_actions")(KEY, s)[0]) == DOWN
    # At the arena's right edge with a predator on its left: MPE's bound penalty stops it
    # from running further out.
    s = e.init_state(jnp.array([[0.85, 0.0], [-0.9, -0.9], [-0.9, -0.5], [1.05, 0.0]]),
                     landmarks)
    assert int(jitted("prey_actions")(KEY, s)[0]) in (UP, DOWN, LEFT)


def test_the_scripted_chaser_heads_for_its_assigned_prey():
    e = env()
    landmarks = jnp.array([[-0.9, 0.9], [0.9, -0.9]])
    # The prey at the origin: a predator on its left goes right, one above goes down, one
    # below goes up.
    s = e.init_state(jnp.array([[-0.5, 0.0], [0.0, 0.5], [0.0, -0.5], [0.0, 0.0]]), landmarks)
    assert jitted("oracle_action")(s, e.default_params).tolist() == [RIGHT, DOWN, UP]
    # A moving prey is led: a predator straight below a prey running right goes right first.
    s = s.replace(pos=jnp.array([[0.0, -0.05], [0.8, 0.8], [-0.8, 0.8], [0.0, 0.0]]),
                  vel=jnp.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.2, 0.0]]))
    assert int(jitted("oracle_action")(s, e.default_params)[0]) == RIGHT
    # n = 6: predator i chases prey i mod 2, even ones the prey on the left.
    six = PredatorPrey(dataclasses.replace(PRESETS["test"], num_predators=6))
    pos = jnp.array([[0.0, 0.0]] * 6 + [[-0.6, 0.0], [0.6, 0.0]])
    act = jax.jit(six.oracle_action)(six.init_state(pos, landmarks), six.default_params)
    assert act.tolist() == [LEFT, RIGHT] * 3


def _hits_and_shaping(pos, cfg):
    """Numpy, from positions f32[N, 2] alone: (collisions, MPE's shaped adversary term)."""
    n = cfg.num_predators
    dist = np.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)  # [n, P]
    return ((dist < cfg.predator_size + cfg.prey_size).sum(), -0.1 * dist.min(axis=1).sum())


def test_episodes_truncate_and_the_wrapped_env_scores_them():
    e = env()
    wrapped = EpisodeStats(e, REWARD_STRUCTURES["shaped"])
    step = jax.jit(wrapped.step)
    state, ts = jax.jit(wrapped.reset)(KEY, e.default_params)
    # Two predators start on the prey, so the episode has collisions as well as shaping.
    prey = jnp.array([0.3, 0.3])
    pos = jnp.array([[0.31, 0.3], [-0.7, -0.7], [0.3, 0.29], prey])
    state = state.replace(env_state=e.init_state(pos, jnp.array([[-0.9, 0.9], [0.9, -0.9]])))
    hits = shaping = 0.0
    for t in range(e.cfg.max_steps):
        action = jnp.full((3,), RIGHT if t % 2 else UP, jnp.int32)
        state, ts = step(jax.random.fold_in(KEY, t), state, action, e.default_params)
        h, sh = _hits_and_shaping(np.asarray(state.env_state.pos, np.float64), e.cfg)
        hits, shaping = hits + h, shaping + sh
        assert bool(ts.truncated) == (t == e.cfg.max_steps - 1)
    assert set(ts.metrics) == {"collisions", "return", "team_return", "length"}
    assert float(ts.metrics["collisions"]) == hits >= 2
    # The shared reward: every predator gets 10 per collision plus the shaping term, so the
    # per-predator return is 10 collisions + shaping and the team's is n times that.
    np.testing.assert_allclose(float(ts.metrics["return"]), 10 * hits + shaping, rtol=1e-5)
    np.testing.assert_allclose(float(ts.metrics["team_return"]), 3 * (10 * hits + shaping),
                               rtol=1e-5)


def test_views_match_specs_and_layout():
    e = env()
    s = far_apart()
    vec = jitted("grid")(s, e.default_params)["vec"]
    spec = e.observation_spec("grid", e.default_params)["vec"]
    assert vec.shape == spec.shape == (3, 4 + 2 * 2 + 2 * 3 + 2 * 1)
    # Predator 1's vector: own vel, own pos, landmarks, others (pred 0, pred 2, prey), prey vel.
    own = s.pos[1]
    want = np.concatenate([s.vel[1], own, (s.landmarks - own).ravel(),
                           (s.pos[jnp.array([0, 2, 3])] - own).ravel(), s.vel[3]])
    np.testing.assert_allclose(vec[1], want)
    img = jitted("pixels")(s, e.default_params)["rgb"]
    spec = e.observation_spec("pixels", e.default_params)["rgb"]
    assert img.shape == spec.shape == (3, 32, 32, 3) and img.dtype == jnp.uint8
    chex.assert_trees_all_equal(img, e.view("pixels", s, e.default_params)["rgb"])  # jit == eager


def _pixel_of(xy, size, extent):
    col = int((xy[0] + extent) / (2 * extent) * size)
    row = int((extent - xy[1]) / (2 * extent) * size)
    return row, col


def test_each_predator_sees_itself_in_its_own_colour():
    e = env()
    s = far_apart()
    img = np.asarray(jitted("pixels")(s, e.default_params)["rgb"])
    size, extent = e.cfg.image_size, e.cfg.view_extent
    for i in range(3):
        for j in range(3):
            r, c = _pixel_of(np.asarray(s.pos[j]), size, extent)
            want = COLOURS["self"] if i == j else COLOURS["predator"]
            assert tuple(img[i, r, c]) == want, (i, j)
        r, c = _pixel_of(np.asarray(s.pos[3]), size, extent)
        assert tuple(img[i, r, c]) == COLOURS["prey"]
        r, c = _pixel_of(np.asarray(s.landmarks[0]), size, extent)
        assert tuple(img[i, r, c]) == COLOURS["landmark"]
    # Only the self colour differs between the predators' images.
    assert not np.array_equal(img[0], img[1])


def _painted_by_hand(e: PredatorPrey, s) -> np.ndarray:
    """uint8[n, S, S, 3]: every pixel of every predator's image, by a loop over pixels and
    discs (arena square, then landmarks, prey and predators, the last covering disc on top)."""
    cfg, n = e.cfg, e.cfg.num_predators
    size, ex = cfg.image_size, cfg.view_extent
    half = ex / size
    sizes = np.asarray(e.physics.sizes)
    discs = ([(xy, cfg.landmark_size, "landmark") for xy in np.asarray(s.landmarks)]
             + [(np.asarray(s.pos[k]), sizes[k], "prey") for k in range(n, len(sizes))]
             + [(np.asarray(s.pos[k]), sizes[k], k) for k in range(n)])
    out = np.zeros((n, size, size, 3), np.uint8)
    for row in range(size):
        for col in range(size):
            # The docstring's pixel centres, in the renderer's float32 (a centre may fall on
            # the arena's edge, where float64 would round the other way).
            f = np.float32
            x = f(-ex) + (f(col) + f(0.5)) * f(2 * ex / size)
            y = f(ex) - (f(row) + f(0.5)) * f(2 * ex / size)
            inside = abs(x) <= cfg.spawn_range and abs(y) <= cfg.spawn_range
            base = COLOURS["arena"] if inside else COLOURS["background"]
            top = None
            for xy, radius, kind in discs:
                if (x - xy[0]) ** 2 + (y - xy[1]) ** 2 <= (radius + half) ** 2:
                    top = kind
            for i in range(n):
                if top is None:
                    out[i, row, col] = base
                elif isinstance(top, str):
                    out[i, row, col] = COLOURS[top]
                else:
                    out[i, row, col] = COLOURS["self" if top == i else "predator"]
    return out


def test_images_match_a_pixel_by_pixel_painting_at_n6():
    # Crowded random worlds (discs overlapping one another and the arena's edge): each
    # predator's image is the hand-painted one, pixel for pixel.
    e = PredatorPrey(dataclasses.replace(PRESETS["n6"], image_size=24))
    for seed in range(3):
        s, _ = e.reset(jax.random.PRNGKey(seed), e.default_params)
        s = s.replace(pos=s.pos * 0.3)  # pack the discs together so that they overlap
        img = np.asarray(jax.jit(e.images)(s))
        np.testing.assert_array_equal(img, _painted_by_hand(e, s))


def test_raster_draws_discs_with_the_right_extent():
    bg = jnp.zeros((40, 40, 3), jnp.uint8)
    out = raster.draw_discs(jnp.array([[0.0, 0.0]]), jnp.array([0.5]),
                            jnp.array([[255, 0, 0]], jnp.uint8), bg, extent=1.0)
    red = np.asarray(out[..., 0] == 255)
    # A disc of radius 0.5 of a 2x2 square: area ratio pi/16 of the image (plus a half-pixel rim).
    assert abs(red.mean() - np.pi * (0.5 + 1 / 40) ** 2 / 4) < 0.01
    # Pixel column 29's centre is at x = 0.475 (inside), column 31's at 0.575 (outside).
    assert red[20, 20] and red[20, 29] and not red[0, 0] and not red[:, 31].any()


def test_fixed_episodes_differ_by_index():
    # check_env pins that an index always gives the same episode (and one trace per jit).
    e = env()
    a, _ = jitted("reset_eval")(jnp.asarray(3), e.default_params)
    c, _ = jitted("reset_eval")(jnp.asarray(4), e.default_params)
    test, _ = jax.jit(e.reset_eval, static_argnames="split")(jnp.asarray(3), e.default_params,
                                                             split="test")
    assert not np.allclose(a.pos, c.pos) and not np.allclose(a.pos, test.pos)


def test_check_env():
    # A step limit of 2 (a leaf of the params) ends an episode on the second scripted step;
    # two steps keep the eager MJX reference short.
    e = env()
    check_env(e, e.default_params.replace(max_steps=jnp.asarray(2, jnp.int32)), num_steps=2)


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="prey policy"):
        PredatorPreyConfig(prey_policy="clever")
    with pytest.raises(ValueError, match="2 dt"):
        PredatorPreyConfig(contact_timeconst=0.1)
    assert PredatorPreyConfig(num_predators=6).prey_count == 2


def test_vmapped_physics_steps_in_blocks_with_the_plain_numbers():
    from g2p_envs.predator_prey.physics import Physics

    physics = Physics(PRESETS["n3"])
    physics.block_size = 16  # 40 worlds: three blocks, the last padded
    n, lm = physics.num_agents, PRESETS["n3"].num_landmarks
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    pos = jax.random.uniform(keys[0], (40, n, 2), minval=-1, maxval=1)
    vel = jax.random.normal(keys[1], (40, n, 2))
    act = jax.random.randint(keys[2], (40, n), 0, 5)
    landmarks = jnp.array([[0.3, -0.2], [-0.5, 0.4]])[:lm]
    args = (pos, vel, landmarks, act)
    axes = (0, 0, None, 0)
    blocked = jax.vmap(physics.step, in_axes=axes)
    got = jax.jit(blocked)(*args)
    want = jax.jit(jax.vmap(physics.step_unblocked, in_axes=axes))(*args)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape == (40, n, 2)
        np.testing.assert_array_equal(g, w)
    # The batch really goes through a map over 3 blocks; up to block_size worlds it does not.
    assert "length=3" in str(jax.make_jaxpr(blocked)(*args))
    physics.block_size = 64
    assert "length=3" not in str(jax.make_jaxpr(jax.vmap(physics.step, in_axes=axes))(*args))


HANG = """
import dataclasses, jax, jax.numpy as jnp
from g2p_envs.predator_prey.config import PRESETS
from g2p_envs.predator_prey.physics import Physics
cfg = dataclasses.replace(PRESETS["n3"], num_predators=6)
physics = Physics(cfg)
B, n, L = 2048, physics.num_agents, cfg.num_landmarks
def rollout(pos, vel, landmarks, actions):
    def body(carry, action):
        carry = jax.vmap(physics.step)(carry[0], carry[1], landmarks, action)
        return carry, carry[0].sum()
    return jax.lax.scan(body, (pos, vel), actions)
key = jax.random.PRNGKey(0)
pos = jax.random.uniform(key, (B, n, 2), minval=-1, maxval=1)
landmarks = jax.random.uniform(key, (B, L, 2), minval=-0.9, maxval=0.9)
actions = jax.random.randint(key, (25, B, n), 0, 5)
out = jax.jit(rollout)(pos, jnp.zeros((B, n, 2)), landmarks, actions)
jax.block_until_ready(out)
print("stepped", B, "worlds")
"""


def test_2048_worlds_of_six_predators_step_through_a_rollout_on_the_cpu():
    # Stepped as one vmapped batch, this deadlocks XLA's CPU runtime in most runs (every
    # thread idle); in blocks it returns in seconds. A subprocess, so a hang fails the test.
    try:
        proc = subprocess.run([sys.executable, "-c", HANG], capture_output=True, text=True,
                              timeout=600, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    except subprocess.TimeoutExpired:
        pytest.fail("2048 vmapped MJX worlds did not finish 25 steps in 10 minutes")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "stepped 2048 worlds" in proc.stdout
