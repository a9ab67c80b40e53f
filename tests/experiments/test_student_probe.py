"""experiments/student_probe.py: its masked grid views hide exactly what they name (checked
against states in which that information is changed or absent), and bad input fails before any
compute."""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from g2p_envs.football import PRESETS, Football
from g2p_envs.predator_prey import PRESETS as PP_PRESETS
from g2p_envs.predator_prey import PredatorPrey

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import student_probe  # noqa: E402

FOOTBALL = student_probe.probe_env(Football(PRESETS["test"]), student_probe.MASKS["football"])


def _moving_state():
    """A state where every body moves and every player has sticky state set."""
    env = FOOTBALL
    pos = jnp.array([(5.0, 0.0), (10.0, 8.0), (10.0, -8.0), (20.0, 1.0), (50.0, 0.0),
                     (0.0, 0.0)], jnp.float32)
    state = env.init_state(pos, owner=0)
    vel = jnp.arange(12, dtype=jnp.float32).reshape(6, 2) / 4.0 + 0.5
    return state.replace(vel=vel, direction=jnp.array([3, 5, 8], jnp.int32),
                         sprint=jnp.array([True, False, True]),
                         dribble=jnp.array([False, True, True]),
                         facing=jnp.array([[0.6, 0.8], [0.0, -1.0], [-1.0, 0.0]], jnp.float32),
                         flight=jnp.asarray(3, jnp.int32), cooldown=jnp.asarray(2, jnp.int32),
                         kicker=jnp.asarray(1, jnp.int32), t=jnp.asarray(7, jnp.int32))


def _vec(name, state):
    return np.asarray(FOOTBALL.view(name, state, FOOTBALL.default_params)["vec"])


def test_football_noveloc_is_the_grid_view_of_the_same_state_at_rest():
    state = _moving_state()
    at_rest = state.replace(vel=jnp.zeros_like(state.vel))
    assert not np.array_equal(_vec("grid", state), _vec("grid", at_rest))
    np.testing.assert_array_equal(_vec("grid-noveloc", state), _vec("grid", at_rest))


def test_football_nosticky_and_frame_ignore_what_one_frame_cannot_show():
    state = _moving_state()
    other = state.replace(direction=jnp.array([0, 1, 2], jnp.int32),
                          sprint=~state.sprint, dribble=~state.dribble,
                          facing=-state.facing)
    assert not np.array_equal(_vec("grid", state), _vec("grid", other))
    np.testing.assert_array_equal(_vec("grid-nosticky", state), _vec("grid-nosticky", other))
    # What one frame shows: positions and the owner. Velocities, sticky state, the flight,
    # cooldown and clock change nothing; positions still do.
    blind = other.replace(vel=-state.vel, flight=jnp.asarray(0, jnp.int32),
                          cooldown=jnp.asarray(0, jnp.int32), t=jnp.asarray(300, jnp.int32))
    np.testing.assert_array_equal(_vec("grid-frame", state), _vec("grid-frame", blind))
    moved = state.replace(pos=state.pos.at[3].add(1.0))
    assert not np.array_equal(_vec("grid-frame", state), _vec("grid-frame", moved))


def test_predator_prey_noveloc_zeroes_own_and_prey_velocities():
    env = student_probe.probe_env(PredatorPrey(PP_PRESETS["test"]),
                                  student_probe.MASKS["predator_prey"])
    vec = np.asarray(env.view("grid", _pp_state(env), env.default_params)["vec"])
    masked = np.asarray(env.view("grid-noveloc", _pp_state(env), env.default_params)["vec"])
    p = env.num_prey
    want = vec.copy()
    want[..., :2] = 0.0
    want[..., -2 * p:] = 0.0
    np.testing.assert_array_equal(masked, want)
    assert np.abs(vec[..., :2]).sum() > 0 and np.abs(vec[..., -2 * p:]).sum() > 0


def _pp_state(env):
    state, _ = env.reset(jax.random.PRNGKey(0), env.default_params)
    action = jnp.full((env.num_agents,), 1, jnp.int32)
    for k in range(3):
        state, _ = env.step(jax.random.PRNGKey(k + 1), state, action, env.default_params)
    return state


@pytest.mark.parametrize("argv, message", [
    (["football", "x", "--out", "o", "--students", "grid-nothing"], "unknown student"),
    (["football", "x", "--out", "o", "--students", "pixels-48x36x2-8,16"], "expected pixels"),
    (["football", "x", "--out", "o", "--students", "pixels-48x36-8,16-rnn"], "core one of"),
    (["football", "x", "--out", "o", "--option", "n=6"], "not an option of football"),
    (["predator_prey", "x", "--out", "o", "--option", "n"], "expected NAME=VALUE"),
    (["football", "x", "--out", "o", "--reward", "sparse"], "not a reward structure"),
    (["football", "x", "--out", "o", "--preset", "huge"], "not a preset"),
])
def test_bad_arguments_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit):
        student_probe.parse_args(argv)
    assert message in capsys.readouterr().err


def test_students_parse_to_views_and_pixel_fields():
    args = student_probe.parse_args(["football", "x", "--out", "o", "--students", "grid-frame",
                                     "pixels-96x72-8,16,16", "pixels-64-4,8,8-gru"])
    assert args.parsed == [("grid-frame", None, None, None),
                           ("pixels-96x72-8,16,16", {"image_width": 96, "image_height": 72},
                            (8, 16, 16), "none"),
                           ("pixels-64-4,8,8-gru", {"image_width": 64, "image_height": 64},
                            (4, 8, 8), "gru")]
    default = student_probe.parse_args(["predator_prey", "x", "--out", "o", "--option", "n=6"])
    assert default.options == {"n": 6}
    assert default.students[:2] == ["grid", "grid-noveloc"]


@pytest.mark.slow  # a predator-prey expert to probe, then two students fitted
def test_the_probe_runs_end_to_end_on_a_tiny_expert(tmp_path):
    import predator_prey

    results, runs = str(tmp_path / "results"), str(tmp_path / "runs")
    predator_prey.main(["--preset", "test", "--routine", "expert", "--results", results,
                        "--runs", runs, "--no-progress"])
    expert = os.path.join(runs, "predator_prey/test/n3/shaped/expert/seed0")
    out = student_probe.main(["predator_prey", expert, "--preset", "test", "--out",
                              str(tmp_path / "probe"), "--envs", "4", "--steps", "8",
                              "--updates", "4", "--batch-states", "8", "--feature-norm", "on",
                              "--students", "grid", "pixels-32-8,8,8-gru"])
    assert (out["train_states"], out["test_states"]) == (32, 8)
    grid, pixels = out["students"]
    assert pixels["net"]["core"] == "gru" and pixels["net"]["feature_norm"] is True
    assert grid["net"]["encoder"] == "mlp"
    assert [c["update"] for c in pixels["curve"]] == [1, 2, 3, 4]
    assert set(pixels["eval"]) == {m.key for m in student_probe.TASKS["predator_prey"].metrics}
    table = open(tmp_path / "probe" / "probe.md").read()
    assert "the pixel students' features normalised (LayerNorm)" in table
    assert table.count("\n| pixels-32-8,8,8-gru |") == 1
