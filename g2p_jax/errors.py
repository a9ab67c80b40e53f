"""The errors a run stops on with one line (the experiment scripts print the message and exit
with status 1, never a traceback), and the exit status of a clean stop."""

from __future__ import annotations

# ``--time-limit`` stopped the command cleanly after a checkpoint: the same command resumes.
# EX_TEMPFAIL of sysexits.h, distinct from success (0), failure (1) and bad usage (2), so a
# scheduler loop knows to resubmit.
EXIT_TIME_LIMIT = 75


class RunError(Exception):
    """A run stopped on a problem said in one line."""


class NonFiniteError(RunError):
    """A watched quantity (a loss term, the gradient norm or the params) became NaN or
    infinite; the chunk that made it was not saved."""


class CheckpointError(RunError):
    """No checkpoint of a folder can be read, or seeds' checkpoints cannot resume together."""


class ConfigMismatchError(RunError, ValueError):
    """A run folder holds a run of another config than the one asked for."""
