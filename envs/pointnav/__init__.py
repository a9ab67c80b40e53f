"""PointGoal navigation (habitat rules) in procedural multi-room floorplans.

One state, two views: ``"grid"`` (egocentric top-down occupancy + goal map) and ``"pixels"``
(first-person RGB from :mod:`g2p_envs.render.raycast`), both with the (rho, phi) goal sensor.
"""

from g2p_envs.pointnav.config import PRESETS, REWARD_STRUCTURES, PointNavConfig
from g2p_envs.pointnav.env import (
    MOVE_FORWARD,
    STOP,
    TURN_LEFT,
    TURN_RIGHT,
    EpisodeTable,
    PointNav,
    PointNavParams,
    PointNavState,
)

__all__ = [
    "MOVE_FORWARD",
    "PRESETS",
    "REWARD_STRUCTURES",
    "STOP",
    "TURN_LEFT",
    "TURN_RIGHT",
    "EpisodeTable",
    "PointNav",
    "PointNavConfig",
    "PointNavParams",
    "PointNavState",
]
