"""Visual predator-prey (MPE simple_tag with n predators) on MJX physics.

One state, two views: ``"grid"`` (MPE's adversary observation vector) and ``"pixels"`` (a
top-down image per predator from :mod:`g2p_envs.render.raster`).
"""

from g2p_envs.predator_prey.config import PRESETS, REWARD_STRUCTURES, PredatorPreyConfig
from g2p_envs.predator_prey.env import PredatorPrey, PredatorPreyParams, PredatorPreyState
from g2p_envs.predator_prey.physics import Physics, model_xml

__all__ = [
    "PRESETS",
    "REWARD_STRUCTURES",
    "Physics",
    "PredatorPrey",
    "PredatorPreyConfig",
    "PredatorPreyParams",
    "PredatorPreyState",
    "model_xml",
]
