"""experiments/reproduce.py: bad options exit with a usage error naming what is allowed, before
anything is planned or built."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "experiments"))
import reproduce  # noqa: E402


@pytest.mark.parametrize("argv, message", [
    (["--scale", "cpu", "--routines", "expert", "teacher"],
     "--routines teacher: not a table routine of the tasks (directpix, expert, gridtopix, "
     "gridtopix_then_directpix)"),
    (["--scale", "cpu", "--tasks", "pointnav", "--rewards", "sparse"],
     "--rewards sparse: not a reward structure of the tasks (shaped, terminal)"),
    (["--scale", "cpu", "--seeds", "0"], "--seeds must be >= 1"),
])
def test_bad_options_are_usage_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        reproduce.parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_routines_are_parsed():
    args = reproduce.parse_args(["--scale", "cpu", "--tasks", "predator_prey", "--routines",
                                 "expert"])
    assert args.routines == ["expert"] and args.tasks == ["predator_prey"]
