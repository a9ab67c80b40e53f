"""experiments/furnmove_fixed_policies.py on the test world: exact returns of the policy that
never acts and of the one that only draws coordinated joint actions."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import furnmove_fixed_policies  # noqa: E402

from g2p_envs.furnmove import PRESETS, REWARD_STRUCTURES  # noqa: E402


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixed")
    rows = furnmove_fixed_policies.main(["--preset", "test", "--out", str(out),
                                         "--policies", "valid", "pass"])
    return rows, out


def test_pass_never_succeeds_and_pays_the_step_penalty_every_step(scored):
    rows, _ = scored
    steps = PRESETS["test"].max_steps
    p = rows["pass"]
    assert p["success"] == 0.0 and p["md_spl"] == 0.0
    assert p["length"] == pytest.approx(steps)
    for structure in REWARD_STRUCTURES:  # nothing fails, nothing moves: no other term
        np.testing.assert_allclose(p[f"return:{structure}"], -0.01 * steps, rtol=1e-5)


def test_coordinated_moves_never_pay_the_coordination_penalty(scored):
    rows, _ = scored
    # Without failed actions in the structure, a policy that only draws coordinated joint
    # actions pays the step penalty alone (-0.01 per step) and the success reward: its
    # return is exactly what those two give.
    r = rows["valid"]
    np.testing.assert_allclose(r["return:terminal_no_failed_action"],
                               r["success"] - 0.01 * r["length"], rtol=1e-4, atol=1e-4)
    # With them, coordinated moves that fail cost more.
    assert r["return:terminal"] < r["return:terminal_no_failed_action"]


def test_writes_the_table_and_json(scored):
    rows, out = scored
    data = json.loads((out / "test.json").read_text())
    assert set(data["policies"]) == set(rows) and data["split"] == "val"
    text = (out / "test.md").read_text()
    assert all(f"| {name} |" in text for name in rows)


def test_world_overrides_reach_the_env_and_name_the_files(tmp_path):
    rows = furnmove_fixed_policies.main(["--preset", "test", "--out", str(tmp_path),
                                         "--policies", "pass", "--world", "max_steps=40"])
    assert rows["pass"]["length"] == pytest.approx(40)
    np.testing.assert_allclose(rows["pass"]["return:terminal"], -0.4, rtol=1e-5)
    text = (tmp_path / "test-world-max_steps=40.md").read_text()
    assert "`test-world-max_steps=40` world" in text
    for bad in ("room_cells=9,x", "rooms=3"):
        with pytest.raises(SystemExit) as err:
            furnmove_fixed_policies.main(["--preset", "test", "--out", str(tmp_path),
                                          "--world", bad])
        assert err.value.code == 2
