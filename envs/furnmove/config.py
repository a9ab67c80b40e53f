"""Static configuration of furniture moving (FurnMove), its presets and reward structures.

Every field is a plain Python value (the config decides shapes and seeds), so it is hashable and
never traced. The rules are cordial-sync's FurnMove (``../shared/TASKS.md`` section 2) on
procedural living rooms of 0.25 m cells; presets change the world's size, never the rules.
"""

from __future__ import annotations

import dataclasses

from g2p_envs.core import RewardStructure


@dataclasses.dataclass(frozen=True)
class FurnMoveConfig:
    """One FurnMove world: rooms, episodes and views. Lengths in cells of ``cell_m`` metres.

    Rooms are rectangles of ``room_cells`` interior cells per side (walls around them), padded to
    one ``grid_size`` for all rooms, with ``furniture`` pieces of ``furniture_cells`` per side
    standing against the walls.
    """

    seed: int = 0
    cell_m: float = 0.25
    max_steps: int = 250  # joint steps (cordial-sync counts 500 agent steps)
    # --- rooms ---
    room_cells: tuple[int, int] = (14, 22)
    furniture: tuple[int, int] = (1, 4)
    furniture_cells: tuple[int, int] = (2, 6)
    num_train_rooms: int = 20
    num_val_rooms: int = 5
    num_test_rooms: int = 5
    # --- episodes ---
    # Training episodes are drawn from a fixed bank of this many per train room; val and test
    # have ``eval_episodes_per_room`` fixed episodes per room.
    train_episodes_per_room: int = 500
    eval_episodes_per_room: int = 200
    # Dresser placements per room; each carries an equal share of the room's episodes.
    dressers_per_room: int = 10
    # The TV starts at least this many grid steps (Manhattan, TV centre to dresser centre).
    min_start_distance: int = 3
    # --- rules (cordial-sync's) ---
    ring_m: float = 0.76  # agents stand within this distance of the TV's centre
    min_agent_separation: int = 2  # Chebyshev cells between the agents after an own MoveAhead
    success_m: float = 0.26  # TV centre within this Manhattan distance of the dresser centre
    # --- views ---
    grid_view: int = 15  # the grid view is grid_view x grid_view cells, the agent at the bottom
    image_size: int = 84
    hfov_deg: float = 90.0
    camera_height_m: float = 1.5

    def __post_init__(self) -> None:
        lo, hi = self.room_cells
        if not 9 <= lo <= hi:
            raise ValueError(f"room_cells {self.room_cells}: a TV (5 x 3 cells) and its ring "
                             "need rooms of at least 9 interior cells per side")
        if self.furniture[0] < 0 or self.furniture[0] > self.furniture[1]:
            raise ValueError(f"furniture {self.furniture} must be an increasing pair >= 0")
        if min(self.num_train_rooms, self.num_val_rooms, self.num_test_rooms) < 1:
            raise ValueError("every split needs at least one room")
        if self.train_episodes_per_room < self.dressers_per_room or \
                self.eval_episodes_per_room < self.dressers_per_room:
            raise ValueError("each dresser placement needs at least one episode")
        if self.grid_view % 2 != 1:
            raise ValueError("grid_view must be odd (the agent sits in the middle column)")

    @property
    def grid_size(self) -> int:
        """Cells per side of every room's padded grid (largest interior plus its walls)."""
        return self.room_cells[1] + 2

    @property
    def num_eval_rooms(self) -> dict[str, int]:
        return {"val": self.num_val_rooms, "test": self.num_test_rooms}


# Reward parts (per agent, paper table A.1): success = 1 on the solving step; progress = the
# number of grid steps by which the TV beats its closest Manhattan distance to the dresser so
# far (cordial-sync's moved-closer reward); indep = step -0.01, failed action -0.02 (a named
# term, "failed_action"), failed coordination -0.1.
REWARD_STRUCTURES: dict[str, RewardStructure] = {
    "terminal": RewardStructure(success_reward=1.0, alpha=0.0, progress_weight=0.0,
                                indep_weight=1.0, name="terminal"),
    "shaped": RewardStructure(success_reward=1.0, alpha=0.0, progress_weight=1.0,
                              indep_weight=1.0, name="shaped"),
    # The paper's appendix variant (table A.2): terminal without the failed-action penalty.
    "terminal_no_failed_action": RewardStructure(
        success_reward=1.0, alpha=0.0, progress_weight=0.0, indep_weight=1.0,
        drop=("failed_action",), name="terminal_no_failed_action"),
}

PRESETS: dict[str, FurnMoveConfig] = {
    # The paper's scale: 20/5/5 rooms of 3.5-5.5 m, 200 episodes per eval room, 84x84 images.
    "paper": FurnMoveConfig(),
    # Two CPU cores: rooms of 2.5-3.25 m with at most two pieces of furniture, 32x32 images.
    "cpu": FurnMoveConfig(room_cells=(10, 13), furniture=(0, 2), furniture_cells=(2, 4),
                          image_size=32),
    # Tiny and quick to build, for unit tests.
    "test": FurnMoveConfig(room_cells=(9, 10), furniture=(0, 1), furniture_cells=(2, 3),
                           num_train_rooms=2, num_val_rooms=1, num_test_rooms=1,
                           train_episodes_per_room=20, eval_episodes_per_room=8,
                           dressers_per_room=2, image_size=24),
}
