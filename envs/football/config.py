"""Static configuration of football "3 vs 1 with keeper" (Google Research Football's academy
scenario), its actions, presets and reward structures. Every field is a plain Python value, so
the config is hashable and never traced.

Units: the state and the physics are in metres and seconds on an isotropic pitch; views and
rules that GRF states in its own coordinates convert with GRF's scales (an x-unit is
``x_scale`` = 54.4 m, a y-unit ``y_scale`` = 83.6 m: GRF's pitch x in [-1, 1], y in
[-0.42, 0.42] is 108.8 m x 70.2 m). GRF's y axis points down the screen ("top" is -y); ours is
the same axis, so GRF's action names keep their meaning.
"""

from __future__ import annotations

import dataclasses

from g2p_envs.core import RewardStructure

# GRF's default action set, in GRF's order.
ACTIONS = (
    "idle", "left", "top_left", "top", "top_right", "right", "bottom_right", "bottom",
    "bottom_left", "long_pass", "high_pass", "short_pass", "shot", "sprint",
    "release_direction", "release_sprint", "sliding", "dribble", "release_dribble",
)
(IDLE, LEFT, TOP_LEFT, TOP, TOP_RIGHT, RIGHT, BOTTOM_RIGHT, BOTTOM, BOTTOM_LEFT, LONG_PASS,
 HIGH_PASS, SHORT_PASS, SHOT, SPRINT, RELEASE_DIRECTION, RELEASE_SPRINT, SLIDING, DRIBBLE,
 RELEASE_DRIBBLE) = range(len(ACTIONS))
NUM_ACTIONS = len(ACTIONS)

# Why an episode ended (the metric ``end_<name>`` is 1 on the episode's last step).
END_REASONS = ("goal", "out", "lost", "time")


@dataclasses.dataclass(frozen=True)
class FootballConfig:
    """One football world. Positions of the scenario are GRF units; everything else metres,
    seconds, kilograms.

    The scenario (gfootball/scenarios/academy_3_vs_1_with_keeper.py): our three players at
    (0.6, 0) with the ball, (0.7, 0.2), (0.7, -0.2); the ball at (0.62, 0); their keeper at
    (1, 0) and a centre back at (0.75, 0). GRF's speeds per 0.1 s step: dribbling 3.5 m/s,
    walking 5 m/s, sprinting 8 m/s.
    """

    # --- pitch (GRF units) and scales ---
    x_scale: float = 54.4  # metres per GRF x-unit
    y_scale: float = 83.6  # metres per GRF y-unit
    half_width: float = 0.42  # |y| beyond this: out of play
    goal_half_width: float = 0.044
    # --- the scenario's start (GRF units) ---
    our_start: tuple[tuple[float, float], ...] = ((0.6, 0.0), (0.7, 0.2), (0.7, -0.2))
    ball_start: tuple[float, float] = (0.62, 0.0)
    keeper_start: tuple[float, float] = (1.0, 0.0)
    defender_start: tuple[float, float] = (0.75, 0.0)
    # Uniform jitter (metres) of every start position; the fixed evaluation episodes are
    # seeded draws of it. GRF's scenario has none; its engine's randomness plays that part.
    start_jitter: float = 0.5
    # --- time ---
    dt: float = 0.1  # one env step (GRF: 10 physics steps of 10 ms)
    substeps: int = 2  # MJX steps per env step
    max_steps: int = 400
    # --- bodies ---
    player_radius: float = 0.5
    player_mass: float = 75.0
    # The velocity servo's time constant (s): how fast a player reaches its target speed.
    player_response: float = 0.15
    ball_radius: float = 0.11
    ball_mass: float = 0.43
    # Rolling decay time (s): a free ball's speed falls as exp(-t / ball_decay).
    ball_decay: float = 2.0
    contact_timeconst: float = 0.1  # >= 2 MJX steps (0.05 s each)
    solver_iterations: int = 2
    # --- speeds (m/s) ---
    walk_speed: float = 5.0
    sprint_speed: float = 8.0
    dribble_speed: float = 3.5
    # A choice standing for GRF's built-in AI at difficulty 0.6: between walk and sprint.
    defender_speed: float = 6.5
    keeper_speed: float = 6.0
    # --- ball control ---
    control_radius: float = 1.0  # a free ball this close to a player becomes his
    ball_offset: float = 0.7  # an owned ball sits this far ahead of its owner
    kick_cooldown: int = 3  # steps before a kicker can take back the ball he kicked
    # Passes: the ball starts at the speed that brings it to the receiver at ``*_arrival``
    # m/s, with Gaussian spread (radians) around the aim.
    short_arrival: float = 4.0
    long_arrival: float = 8.0
    high_arrival: float = 6.0
    short_spread: float = 0.03
    long_spread: float = 0.08
    high_spread: float = 0.06
    # A high pass flies over the defender for this long (s); it cannot be intercepted.
    high_flight: float = 0.8
    shot_speed: float = 25.0
    shot_spread: float = 0.02  # radians, plus shot_spread_per_m per metre to the goal
    shot_spread_per_m: float = 0.003
    # --- opponents ---
    tackle_radius: float = 1.2  # the defender tackles the owner within this distance...
    tackle_prob: float = 0.5  # ...with this probability per step
    intercept_radius: float = 0.8  # a free, low ball passing this close to the defender is his
    keeper_reach: float = 1.5  # the keeper stops balls passing this close...
    keeper_catch_speed: float = 18.0  # ...catching those slower than this, blocking the rest
    keeper_block_keep: float = 0.3  # a blocked ball keeps this fraction of its speed
    keeper_out_distance: float = 16.5  # the keeper comes out to a ball this close to goal
    # --- rewards ---
    # "paper": three zones of +0.1 between the centre player's start and the goal; "grf": GRF's
    # wrapper's ten, seven of which the start already pays (see REWARD notes in env.py).
    checkpoints: str = "paper"
    # --- views ---
    image_width: int = 96  # GRF's super mini map: 96 x 72 pixels over x in [-1, 1] and
    image_height: int = 72  # y in [-0.444, 0.444]
    # Fixed evaluation episodes (seeded start jitter).
    num_eval_episodes: int = 256
    eval_seed: int = 4321

    def __post_init__(self) -> None:
        if self.checkpoints not in ("paper", "grf"):
            raise ValueError(f"unknown checkpoint scheme {self.checkpoints!r} (paper, grf)")
        if self.substeps < 1 or self.max_steps < 1:
            raise ValueError("substeps and max_steps must be positive")
        if self.contact_timeconst < 2 * self.dt / self.substeps:
            raise ValueError("contact_timeconst must be >= 2 MJX steps (MuJoCo's stability "
                             "limit)")
        if self.player_response <= self.dt / self.substeps:
            raise ValueError("player_response must exceed one MJX step (the servo is explicit)")
        if not 0.0 <= self.tackle_prob <= 1.0:
            raise ValueError("tackle_prob must be in [0, 1]")

    @property
    def pitch_length(self) -> float:
        """Half-length of the pitch in metres (x = +-1 GRF unit)."""
        return self.x_scale

    @property
    def pitch_width(self) -> float:
        """Half-width of the pitch in metres."""
        return self.half_width * self.y_scale

    @property
    def goal_width(self) -> float:
        """Half-width of the goal mouth in metres."""
        return self.goal_half_width * self.y_scale


# Terminal: +1 for a goal. Shaped: plus the checkpoint reward (``progress``, 0.1 a zone).
REWARD_STRUCTURES: dict[str, RewardStructure] = {
    "terminal": RewardStructure(success_reward=1.0, progress_weight=0.0, name="terminal"),
    "shaped": RewardStructure(success_reward=1.0, progress_weight=1.0, name="shaped"),
}

PRESETS: dict[str, FootballConfig] = {
    "paper": FootballConfig(),
    # Small images and few evaluation episodes for unit tests.
    "test": FootballConfig(image_width=48, image_height=36, num_eval_episodes=8),
}
