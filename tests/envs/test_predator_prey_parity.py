"""Parity of our MJX predator-prey physics with JaxMARL's MPE_simple_tag_v3, an independent
pure-JAX implementation of MPE (test-only dependency).

Facts checked (and stated in results/predator_prey/README.md):
- JaxMARL moves positions with the velocity from before the step (``p += v dt`` first), MPE's
  core.py (and our model) with the velocity after it. Velocities therefore agree step by step
  and our positions at step t are JaxMARL's at step t + 1.
- Away from contacts the two agree to float precision; contacts differ (MPE's penalty force vs
  MuJoCo's soft constraint), which the mean-reward comparison bounds.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

jaxmarl = pytest.importorskip("jaxmarl")

from g2p_envs.predator_prey import PredatorPrey, PredatorPreyConfig  # noqa: E402

STEPS = 25
EPISODES = 1024


@functools.cache
def envs():
    theirs = jaxmarl.make("MPE_simple_tag_v3")  # 3 adversaries, 1 good agent, 2 obstacles
    ours = PredatorPrey(PredatorPreyConfig(num_predators=3, num_landmarks=2,
                                           prey_policy="random"))
    return theirs, ours


@functools.cache
def rollouts():
    """Both worlds from JaxMARL's initial states under the same uniform random actions.

    Returns per-episode arrays: our pos/vel [E, T+1, N, 2], theirs [E, T+2, N, 2] (one step
    more, for the position lag), our and their adversary rewards summed over T steps [E] (theirs
    from steps 2..T+1, which see the positions ours see at steps 1..T), and landmarks."""
    theirs, ours = envs()
    n = ours.cfg.num_agents_total

    def episode(key):
        key_reset, key_actions = jax.random.split(key)
        _, state = theirs.reset(key_reset)
        actions = jax.random.randint(key_actions, (STEPS + 1, n), 0, 5)
        landmarks = state.p_pos[n:]

        def their_step(state, act):
            acts = {a: act[i] for i, a in enumerate(theirs.agents)}
            _, state, reward, _, _ = theirs.step_env(jax.random.PRNGKey(0), state, acts)
            return state, (state.p_pos[:n], state.p_vel[:n], reward["adversary_0"])

        _, (tp, tv, tr) = jax.lax.scan(their_step, state, actions)

        def our_step(carry, act):
            pos, vel = carry
            pos, vel = ours.physics.step(pos, vel, landmarks, act)
            reward = 10.0 * ours.collisions(pos)
            return (pos, vel), (pos, vel, reward)

        start = (state.p_pos[:n], state.p_vel[:n])
        _, (op, ov, orw) = jax.lax.scan(our_step, start, actions[:STEPS])
        cat = functools.partial(jnp.concatenate, axis=0)
        return (cat([start[0][None], op]), cat([start[1][None], ov]),
                cat([start[0][None], tp]), cat([start[1][None], tv]),
                orw.sum(), tr[1:].sum(), landmarks)

    keys = jax.random.split(jax.random.PRNGKey(0), EPISODES)
    return jax.jit(jax.vmap(episode))(keys)


def _contact_free(pos, landmarks, sizes, landmark_size, slack=0.02):
    """bool[E]: no two discs within ``slack`` of touching at any step (pos [E, T, N, 2])."""
    n = pos.shape[2]
    d = np.linalg.norm(pos[:, :, :, None] - pos[:, :, None, :], axis=-1)
    reach = sizes[:, None] + sizes[None, :] + slack
    off_diag = ~np.eye(n, dtype=bool)
    agents_ok = np.all((d > reach) | ~off_diag, axis=(1, 2, 3))
    dl = np.linalg.norm(pos[:, :, :, None] - landmarks[:, None, None], axis=-1)
    landmarks_ok = np.all(dl > sizes[:, None] + landmark_size + slack, axis=(1, 2, 3))
    return agents_ok & landmarks_ok


def test_contact_free_trajectories_agree():
    _, ours = envs()
    op, ov, tp, tv, _, _, landmarks = map(np.asarray, rollouts())
    sizes = np.asarray(ours.physics.sizes)
    free = _contact_free(tp, landmarks, sizes, ours.cfg.landmark_size)
    assert free.sum() > 100, free.sum()  # enough episodes without any contact
    # Velocities agree step by step; our positions lead JaxMARL's by one step.
    np.testing.assert_allclose(ov[free], tv[free][:, : STEPS + 1], atol=2e-5)
    np.testing.assert_allclose(op[free], tp[free][:, 1:], atol=2e-5)


def test_mean_episode_reward_of_random_policies_agrees():
    _, _, _, _, our_reward, their_reward, _ = map(np.asarray, rollouts())
    # Both see collisions: the comparison is not vacuous.
    assert their_reward.mean() > 1.0 and our_reward.mean() > 1.0
    diff = our_reward - their_reward
    se = diff.std() / np.sqrt(len(diff))
    # The worlds share initial states and actions, so paired differences come from contacts
    # only: MuJoCo's softer contacts let discs overlap for longer, so ours count more
    # collision steps (measured: 5.22 vs 4.38 per episode, +19% +- 8% over 1024 episodes).
    # Stated margin: 25% of JaxMARL's mean, plus 2 standard errors of the paired difference.
    margin = 0.25 * their_reward.mean()
    assert abs(diff.mean()) < margin + 2 * se, (our_reward.mean(), their_reward.mean(), se)


def test_collision_rule_matches_jaxmarl_on_the_same_states():
    theirs, ours = envs()
    _, state = theirs.reset(jax.random.PRNGKey(3))
    n = ours.cfg.num_agents_total
    # Put predator 1 exactly touching-minus-epsilon the prey, predator 2 just outside.
    prey = state.p_pos[3]
    r = 0.075 + 0.05
    pos = state.p_pos.at[1].set(prey + jnp.array([r - 1e-3, 0.0]))
    pos = pos.at[2].set(prey + jnp.array([0.0, r + 1e-3]))
    pos = pos.at[0].set(prey + jnp.array([-0.5, -0.5]))
    state = state.replace(p_pos=pos)
    theirs_reward = theirs.rewards(state)["adversary_0"]
    assert float(theirs_reward) == 10.0
    assert float(10.0 * ours.collisions(pos[:n])) == float(theirs_reward)
