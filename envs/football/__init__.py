"""Football "3 vs 1 with keeper" (Google Research Football's academy scenario) on MJX physics
through brax, with GRF's actions and rules on top.

One state, two views: ``"grid"`` (a complete vector per player, relative to him) and
``"pixels"`` (a grayscale top-down frame per player from :mod:`g2p_envs.render.raster`).
"""

from g2p_envs.football.config import (
    ACTIONS,
    END_REASONS,
    NUM_ACTIONS,
    PRESETS,
    REWARD_STRUCTURES,
    FootballConfig,
)
from g2p_envs.football.env import Football, FootballParams, FootballState, direction_action
from g2p_envs.football.physics import FootballPhysics, model_xml

__all__ = [
    "ACTIONS",
    "END_REASONS",
    "NUM_ACTIONS",
    "PRESETS",
    "REWARD_STRUCTURES",
    "Football",
    "FootballConfig",
    "FootballParams",
    "FootballPhysics",
    "FootballState",
    "direction_action",
    "model_xml",
]
