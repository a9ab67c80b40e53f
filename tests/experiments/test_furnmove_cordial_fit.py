"""experiments/furnmove_cordial_fit.py on the test world: CORDIAL's optimum against its closed
form, the grid window's sight of the other agent against the agents' positions, and the
untrained SYNC policy's invalid mass against the count of uncoordinated joint actions."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import furnmove_cordial_fit  # noqa: E402

from g2p_envs.furnmove import FurnMove  # noqa: E402
from g2p_envs.furnmove.rooms import DIRECTIONS  # noqa: E402
from g2p_jax.ppo import cordial_loss  # noqa: E402
from g2p_tasks import TASKS  # noqa: E402


@pytest.fixture(scope="module")
def task():
    return FurnMove(TASKS["furnmove"].world_config("test"))


@pytest.fixture(scope="module")
def states(task):
    return furnmove_cordial_fit.random_walk_states(task, jax.random.PRNGKey(3), 6, 8)


def test_the_optimum_is_half_the_mass_on_each_valid_set(task, states):
    coord = jax.vmap(lambda s: task.coordination(s, task.default_params))(states)
    # FurnMove has 7 valid individual pairs and 9 valid object actions in every state.
    assert np.all(np.asarray((coord == 0).sum(-1)) == 7)
    assert np.all(np.asarray((coord > 0).sum(-1)) == 9)
    opt = furnmove_cordial_fit.cordial_optimum(coord)
    np.testing.assert_allclose(opt, 0.5 * (np.log(14) + np.log(18)), rtol=1e-6)
    # The policy with half the mass evenly on each set attains it; moving mass between the
    # sets costs.
    p = 0.5 * (coord == 0) / 7 + 0.5 * (coord > 0) / 9
    logp = jnp.log(jnp.maximum(p, 1e-30))
    assert float(cordial_loss(logp, coord)) == pytest.approx(float(opt.mean()), rel=1e-5)
    q = jnp.where(coord == 0, 0.6 / 7, jnp.where(coord > 0, 0.4 / 9, 0.0))
    assert float(cordial_loss(jnp.log(jnp.maximum(q, 1e-30)), coord)) > float(opt.mean())


def test_sight_of_the_other_agent_matches_the_window_geometry(task, states):
    cells = jax.vmap(lambda s: task.view("grid", s, task.default_params))(states)["cells"]
    seen = np.asarray(furnmove_cordial_fit.sees_other(cells))
    agents = np.asarray(states.agents)  # [N, 2, 3]: cell and rotation
    assert seen.any() and not seen.all()  # both cases occur among these states
    v = task.cfg.grid_view
    for i in range(2):
        d = agents[:, 1 - i, :2] - agents[:, i, :2]
        ahead = (d * DIRECTIONS[agents[:, i, 2]]).sum(-1)
        side = (d * DIRECTIONS[(agents[:, i, 2] + 1) % 4]).sum(-1)
        expected = (ahead >= 0) & (ahead <= v - 1) & (np.abs(side) <= v // 2)
        np.testing.assert_array_equal(seen[:, i], expected)


def test_an_untrained_policy_puts_the_uncoordinated_share_on_invalid_pairs(tmp_path):
    result = furnmove_cordial_fit.main(["--preset", "test", "--gains", "0.01", "--iters", "2",
                                        "--walks", "4", "--walk-steps", "5", "--log-every", "1",
                                        "--out", str(tmp_path)])
    first = result["fits"]["0.01"][0]
    # Near-uniform logits at gain 0.01: 153 of the 169 joint actions are uncoordinated.
    assert first["invalid_mass"] == pytest.approx(153 / 169, abs=5e-3)
    assert len(result["fits"]["0.01"]) == 2
    data = json.loads((tmp_path / "test.json").read_text())
    assert data["states"] == 20 and data["cordial_optimum"] == pytest.approx(2.765, abs=1e-3)
    assert (tmp_path / "test.md").exists() and (tmp_path / "test.png").exists()


def test_bad_arguments_are_refused_before_any_compute(tmp_path):
    with pytest.raises(SystemExit):
        furnmove_cordial_fit.main(["--preset", "test", "--iters", "0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        furnmove_cordial_fit.main(["--preset", "test", "--gains", "0", "--out", str(tmp_path)])
    assert not os.listdir(tmp_path)
