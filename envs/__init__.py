"""g2p_envs: the GridToPix task suite (pure, jittable environments with two views of one state).

Installed under the import name ``g2p_envs`` (the folder is ``envs/``) so that it cannot clash
with the unrelated PyPI package ``envs``.
"""

from g2p_envs.core import (
    AutoReset,
    Env,
    EpisodeStats,
    RewardParts,
    RewardStructure,
    TimeStep,
    wrap_for_training,
)

__all__ = [
    "AutoReset",
    "Env",
    "EpisodeStats",
    "RewardParts",
    "RewardStructure",
    "TimeStep",
    "wrap_for_training",
]
