"""Static configuration of the PointGoal-navigation task, its presets and reward structures.

Every field is a plain Python value: the config decides shapes (map, image and grid sizes, pool
sizes) and the seeds of the procedural scene and episode generators, so it is hashable and never
traced. Array data built from it lives in :class:`g2p_envs.pointnav.env.PointNavParams`.
"""

from __future__ import annotations

import dataclasses

from g2p_envs.core import RewardStructure


@dataclasses.dataclass(frozen=True)
class PointNavConfig:
    """Settings of one PointNav world (scenes, episodes, dynamics and views).

    Lengths are metres, angles degrees. The occupancy grid has ``round(map_size_m / cell_m)``
    cells per side.
    """

    seed: int = 0
    # --- world and dynamics (habitat-lab defaults) ---
    map_size_m: float = 8.0
    cell_m: float = 0.1
    agent_radius_m: float = 0.1
    max_steps: int = 500
    forward_m: float = 0.25
    turn_deg: float = 10.0
    success_distance_m: float = 0.2
    # The forward move is split into sub-steps no longer than this, shorter than a cell, so the
    # agent can never jump over a cell.
    substep_m: float = 0.05
    # --- procedural floorplans ---
    min_rooms: int = 2
    max_rooms: int = 4
    min_room_m: float = 1.8
    wall_thickness_m: tuple[float, float] = (0.2, 0.3)
    door_width_m: tuple[float, float] = (0.8, 1.2)
    min_obstacles_per_room: int = 0
    max_obstacles_per_room: int = 2
    obstacle_size_m: tuple[float, float] = (0.3, 1.0)
    # --- episodes (habitat's PointNav generator rules) ---
    min_geodesic_m: float = 1.0
    max_geodesic_m: float = 30.0
    # Habitat's geodesic-to-Euclid ratio threshold: a start whose geodesic is less than this many
    # times its straight-line distance is kept only with probability 20 (ratio - 0.98)^2.
    # 0 keeps every start.
    min_geodesic_ratio: float = 1.1
    min_island_radius_m: float = 1.5
    # Val and test scenes are unseen: a candidate whose solid layout differs from some train
    # scene's in less than this share of the map's cells (e.g. the empty one-room box, which
    # one room and no furniture make every time) is redrawn.
    min_layout_difference: float = 0.02
    num_train_scenes: int = 100
    train_goals_per_scene: int = 8
    train_starts_per_goal: int = 4
    num_val_scenes: int = 14
    num_val_episodes: int = 994
    num_test_scenes: int = 14
    num_test_episodes: int = 994
    # Goals (distance fields) per val/test scene; the scene's episodes are spread over them.
    eval_goals_per_scene: int = 12
    # Storage dtype of the distance fields ("float32" or "float16"; float16 halves the memory of
    # the big preset, its error is below 2 cm at 30 m).
    field_dtype: str = "float32"
    # --- views ---
    image_size: int = 64
    grid_size: int = 32
    grid_cell_m: float = 0.2
    hfov_deg: float = 90.0
    camera_height_m: float = 1.25
    wall_height_m: float = 2.5

    @property
    def map_cells(self) -> int:
        """Cells per side of the square occupancy grid."""
        return int(round(self.map_size_m / self.cell_m))

    @property
    def num_substeps(self) -> int:
        """Number of equal sub-steps of one forward move."""
        return max(1, int(-(-self.forward_m // self.substep_m)))

    @property
    def episodes_per_train_scene(self) -> int:
        return self.train_goals_per_scene * self.train_starts_per_goal


REWARD_STRUCTURES: dict[str, RewardStructure] = {
    # Table A.1: terminal = 10 * (1 - 0.9 t/T) * I[success].
    "terminal": RewardStructure(
        success_reward=10.0, alpha=0.9, progress_weight=0.0, indep_weight=0.0, name="terminal"
    ),
    # Table A.1: shaped = 10 * I[success] + (d_{t-1} - d_t) - 0.01.
    "shaped": RewardStructure(
        success_reward=10.0, alpha=0.0, progress_weight=1.0, indep_weight=1.0, name="shaped"
    ),
}


PRESETS: dict[str, PointNavConfig] = {
    # Small world: an agent trains in minutes on 2 CPU cores.
    "cpu-small": PointNavConfig(
        # 5 m floorplans of 1-3 rooms: geodesic start-goal distances of 1 to about 7 m, so that
        # an expert learns from terminal rewards inside a CPU budget (with 8 m maps and 2-4
        # rooms a uniform-init expert had 0.02% training success after 1.2M steps).
        map_size_m=5.0,
        min_rooms=1,
        max_rooms=3,
        min_room_m=1.5,
        max_obstacles_per_room=1,
        num_train_scenes=100,
        train_goals_per_scene=8,
        train_starts_per_goal=4,
        # Sized for 2 CPU cores: a 48x48 camera (SimpleCNN needs >= 36) and a 16x16 egocentric
        # map at 0.3 m (4.8 m ahead, 2.4 m to each side); the goal sensor covers the rest.
        image_size=48,
        grid_size=16,
        grid_cell_m=0.3,
    ),
    # The paper's sizes: 256x256 RGB, a 100x100 egocentric map at 0.1 m, apartment-sized
    # floorplans. 8 m maps of 2-4 rooms give val geodesic start distances of median 6.8 m
    # (6.8% under 3 m, 90% under 10.1 m), and 1.0% of the train starts see their goal. 24 m
    # maps of 6-12 rooms gave a median of 19.3 m (0.6% under 3 m), on which a terminal-reward
    # grid expert had 9 training successes in 40M steps, none after the first 10M
    # (results/pointnav/paper-24m-evidence/, results/pointnav/explore/).
    "paper": PointNavConfig(
        map_size_m=8.0,
        min_rooms=2,
        max_rooms=4,
        min_room_m=2.5,
        max_obstacles_per_room=3,
        obstacle_size_m=(0.3, 1.5),
        num_train_scenes=200,
        train_goals_per_scene=6,
        train_starts_per_goal=10,
        field_dtype="float16",
        image_size=256,
        grid_size=100,
        grid_cell_m=0.1,
    ),
    # Tiny world for unit tests (builds in about a second); still 14 val scenes / 994 episodes.
    "test": PointNavConfig(
        map_size_m=4.0,
        min_rooms=1,
        max_rooms=2,
        min_room_m=1.5,
        max_obstacles_per_room=1,
        obstacle_size_m=(0.3, 0.6),
        num_train_scenes=4,
        train_goals_per_scene=4,
        train_starts_per_goal=4,
        num_test_scenes=2,
        num_test_episodes=20,
        eval_goals_per_scene=8,
        image_size=64,
        grid_size=16,
        grid_cell_m=0.2,
    ),
}
# The paper's floorplans seen through cpu-small's views: a CPU-sized check of whether a
# recipe learns on the paper world before GPU time is spent on it.
PRESETS["cpu-paper-world"] = dataclasses.replace(
    PRESETS["paper"], image_size=48, grid_size=16, grid_cell_m=0.3
)
# The paper's world and grid view with a 64x64 camera: the BPS line of work (Shacklett et
# al., 2021) finds 64x64 enough for PointNav, and it trains several times faster than 256x256.
PRESETS["paper-64"] = dataclasses.replace(PRESETS["paper"], image_size=64)
