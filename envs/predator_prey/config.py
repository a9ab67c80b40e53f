"""Static configuration of visual predator-prey (MPE simple_tag with n predators), its presets
and reward structures. Every field is a plain Python value, so the config is hashable and
never traced."""

from __future__ import annotations

import dataclasses

from g2p_envs.core import RewardStructure


@dataclasses.dataclass(frozen=True)
class PredatorPreyConfig:
    """One predator-prey world. Lengths in MPE's world units, times in seconds.

    Constants are MPE simple_tag's (openai/multiagent-particle-envs): dt 0.1, damping 0.25,
    mass 1; predators size 0.075, accel 3, max speed 1.0; prey size 0.05, accel 4, max speed 1.3;
    landmarks size 0.2; agents start uniform in [-1, 1]^2, landmarks in [-0.9, 0.9]^2, at rest.
    """

    num_predators: int = 3
    num_prey: int | None = None  # None: num_predators // 3 (the paper's n/3)
    num_landmarks: int = 2
    max_steps: int = 25  # MPE's episode length
    dt: float = 0.1
    damping: float = 0.25
    mass: float = 1.0
    predator_size: float = 0.075
    predator_accel: float = 3.0
    predator_max_speed: float = 1.0
    prey_size: float = 0.05
    prey_accel: float = 4.0
    prey_max_speed: float = 1.3
    landmark_size: float = 0.2
    spawn_range: float = 1.0
    landmark_range: float = 0.9
    # The environment's prey policy: "escape" (scripted, greedy one-step lookahead away from
    # the predators, kept near the arena) or "random" (uniform actions, for parity checks).
    prey_policy: str = "escape"
    # --- MJX contact (the physics's one free choice: MPE uses a stiff penalty force) ---
    contact_timeconst: float = 0.2  # MuJoCo needs >= 2 dt for a stable soft contact
    contact_dampratio: float = 1.0
    solver_iterations: int = 4
    # --- views ---
    image_size: int = 84
    view_extent: float = 1.6  # the top-down image covers [-extent, extent]^2
    # Fixed evaluation episodes (seeded initial layouts).
    num_eval_episodes: int = 256
    eval_seed: int = 1234

    def __post_init__(self) -> None:
        if self.num_predators < 1 or self.prey_count < 1 or self.num_landmarks < 0:
            raise ValueError("need at least one predator and one prey")
        if self.prey_policy not in ("escape", "random"):
            raise ValueError(f"unknown prey policy {self.prey_policy!r}")
        if self.contact_timeconst < 2 * self.dt:
            raise ValueError("contact_timeconst must be >= 2 dt (MuJoCo's stability limit)")

    @property
    def prey_count(self) -> int:
        return self.num_prey if self.num_prey is not None else max(1, self.num_predators // 3)

    @property
    def num_agents_total(self) -> int:
        return self.num_predators + self.prey_count


# The paper reports predator-prey with the shaped structure; "sparse" is the collision reward
# alone. Parts: success = predator-prey collisions this step; indep = -0.1 x the sum over
# predators of the distance to the nearest prey (MPE's shape=True adversary term).
REWARD_STRUCTURES: dict[str, RewardStructure] = {
    "sparse": RewardStructure(success_reward=10.0, alpha=0.0, progress_weight=0.0,
                              indep_weight=0.0, name="sparse"),
    "shaped": RewardStructure(success_reward=10.0, alpha=0.0, progress_weight=0.0,
                              indep_weight=1.0, name="shaped"),
}

PRESETS: dict[str, PredatorPreyConfig] = {
    "n3": PredatorPreyConfig(num_predators=3),
    "n6": PredatorPreyConfig(num_predators=6),
    # Small images for unit tests.
    "test": PredatorPreyConfig(num_predators=3, image_size=32, num_eval_episodes=16),
}
