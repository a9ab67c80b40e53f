"""FurnMove (cordial-sync's furniture moving): two agents carry a TV onto a dresser in
procedural living rooms. One state, two views: ``"grid"`` (each agent's 9-channel egocentric
grid) and ``"pixels"`` (each agent's first-person RGB view)."""

from g2p_envs.furnmove.config import PRESETS, REWARD_STRUCTURES, FurnMoveConfig
from g2p_envs.furnmove.env import (
    NUM_ACTIONS,
    FurnMove,
    FurnMoveParams,
    FurnMoveState,
    coordination_type,
)

__all__ = [
    "NUM_ACTIONS",
    "PRESETS",
    "REWARD_STRUCTURES",
    "FurnMove",
    "FurnMoveConfig",
    "FurnMoveParams",
    "FurnMoveState",
    "coordination_type",
]
