"""PointGoal navigation, declared: the world presets of :mod:`g2p_envs.pointnav`, the learners'
sizes per preset, the paper's routines plus the shortest-path imitation baseline, SPL and
success (in % in tables), and the paper's tables 1 and 2."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from g2p_envs.pointnav import PRESETS, REWARD_STRUCTURES, PointNav, PointNavConfig
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.tasks import PAPER_ROUTINES, Metric, PaperNumbers, RoutineSpec, TaskSpec


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Learning-side sizes of a preset (the world's sizes are the env's PointNavConfig)."""

    steps: int  # budget of the pixel routines
    expert_steps: int  # the expert trains until it saturates
    num_envs: int
    rollout_len: int
    hidden_size: int
    feature_size: int
    num_minibatches: int
    il_epochs: int
    il_lr: float = 2.5e-4
    il_minibatches: int | None = None  # None: num_minibatches
    # Initial log-prior over (STOP, FORWARD, LEFT, RIGHT) of the RL learners; None = uniform.
    action_bias: tuple[float, ...] | None = None
    grid_conv_widths: tuple[int, ...] | None = None  # None: the paper's widths
    pixel_conv_widths: tuple[int, ...] | None = None
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)
    # Environments of the expert's updates; None: num_envs. A terminal-reward expert's progress
    # is bound by its number of PPO updates more than by their size, so fewer envs per update
    # make it learn in fewer env steps (results/pointnav/before-2a0f14e/cpu-paper-world/evidence/).
    expert_num_envs: int | None = None
    # Pixel learners' losses encode their frames in this many rematerialised chunks (memory
    # for compute; see NetConfig.encode_chunks).
    encode_chunks: int = 1


TRAIN_PRESETS = {
    # Half-width convs and a 128-wide GRU; three evaluations (a pixel evaluation of 994
    # episodes costs minutes on 2 CPU cores).
    # Imitation takes 4 epochs of 8 minibatches per rollout: on a CPU the rollout (render,
    # teacher and student forward) costs about 4x an epoch, so more SGD steps per rollout are
    # nearly free and the student learns faster per env step.
    "cpu-small": TrainPreset(steps=1_000_000, expert_steps=4_000_000, num_envs=32,
                             rollout_len=128, hidden_size=128, feature_size=256,
                             num_minibatches=2, il_epochs=4, il_minibatches=8, il_lr=1e-3,
                             grid_conv_widths=(16, 32, 32, 32),
                             pixel_conv_widths=(16, 32, 16), eval_fracs=(0.1, 0.5, 1.0),
                             action_bias=(-3.0, 0.0, 0.0, 0.0)),
    # The paper's sizes: SimpleCNN/GRU 512 and 50M steps per routine. The pixel losses encode
    # their 32k frames per minibatch in 8 chunks: at 256x256 the whole batch's conv activations
    # need about 105 GiB by XLA's CPU estimate, 8 chunks about 41 (results/bench/cpu-memory-*.md),
    # which should fit one 80 GB H100 (not yet run on a GPU). The STOP prior is cpu-small's:
    # with a uniform policy (p(STOP) = 0.25) episodes end after 3-4 steps, and on 24 m maps a
    # terminal-reward grid expert so initialised had 9 training successes in 40M steps. The
    # expert updates on 256 envs: 1,520 PPO updates in 50M steps rather than 380 at 1024.
    "paper": TrainPreset(steps=50_000_000, expert_steps=50_000_000, num_envs=1024,
                         rollout_len=128, hidden_size=512, feature_size=512,
                         num_minibatches=4, il_epochs=2, encode_chunks=8,
                         action_bias=(-3.0, 0.0, 0.0, 0.0), expert_num_envs=256),
    # Seconds-long runs for smoke tests.
    "test": TrainPreset(steps=4096, expert_steps=4096, num_envs=8, rollout_len=16,
                        hidden_size=16, feature_size=16, num_minibatches=2, il_epochs=1,
                        grid_conv_widths=(8, 8, 8, 8), pixel_conv_widths=(8, 8, 8),
                        eval_fracs=(0.1, 1.0)),
}
# cpu-small's learners on the paper's floorplans; longer paths need a longer expert budget.
TRAIN_PRESETS["cpu-paper-world"] = dataclasses.replace(
    TRAIN_PRESETS["cpu-small"], expert_steps=8_000_000, steps=2_000_000
)
# The paper's learners and budget with a 64x64 camera: a minibatch's conv activations are
# 1/16 of 256x256's, so the pixel losses encode their frames in one batch.
TRAIN_PRESETS["paper-64"] = dataclasses.replace(TRAIN_PRESETS["paper"], encode_chunks=1)

ROUTINES = {
    **PAPER_ROUTINES,
    # The paper's extra baseline: GridToPix's distillation with the shortest-path follower
    # (the env's oracle_action) as the teacher instead of the grid expert.
    "shortest_path_il": RoutineSpec("gridtopix", "pixels", teacher="oracle", colour="tab:purple"),
}


def net_config(view: str, preset: TrainPreset) -> NetConfig:
    """The paper's recurrent models: grid CNN on the egocentric map, SimpleCNN on the camera,
    both with the (rho, phi) goal sensor as polar features and a GRU."""
    common = dict(num_actions=4, polar_keys=("goal",), hidden_size=preset.hidden_size,
                  feature_size=preset.feature_size, action_bias=preset.action_bias)
    if view == "grid":
        return NetConfig(encoder="grid_cnn", image_key="map", conv_widths=preset.grid_conv_widths,
                         **common)
    return NetConfig(encoder="simple_cnn", image_key="rgb", conv_widths=preset.pixel_conv_widths,
                     encode_chunks=preset.encode_chunks, **common)


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    """The config of the task's routine ``routine`` (a key of :data:`ROUTINES`) on ``preset``;
    ``steps`` (None: the preset's budget) overrides the budget."""
    spec = ROUTINES[routine]
    expert = routine == "expert"
    return TrainConfig(
        routine=spec.routine,
        teacher=spec.teacher,
        total_steps=steps or (preset.expert_steps if expert else preset.steps),
        view=spec.view,
        net=net_config(spec.view, preset),
        num_envs=(preset.expert_num_envs or preset.num_envs) if expert else preset.num_envs,
        rollout_len=preset.rollout_len,
        ppo=PPOConfig(num_minibatches=preset.num_minibatches),
        il=ILConfig(num_minibatches=preset.il_minibatches or preset.num_minibatches,
                    num_epochs=preset.il_epochs,
                    lr=preset.il_lr),
        eval_fracs=preset.eval_fracs,
        seed=seed,
    )


def make_env(world: PointNavConfig, options: Mapping[str, Any]) -> PointNav:
    return PointNav(world)


# The paper's tables 1 and 2 (Gibson val; SPL and success in %, @10% / @100% of the budget; the
# expert's one number each).
_SHORTEST_PATH = {"spl": (30.1, 68.7), "success": (35.5, 76.7)}
PAPER = PaperNumbers(by="reward", values={
    ("terminal", "directpix"): {"spl": (0.0, 0.1), "success": (0.0, 0.2)},
    ("terminal", "gridtopix"): {"spl": (45.4, 63.8), "success": (63.5, 81.8)},
    ("terminal", "gridtopix_then_directpix"): {"spl": (44.6, 59.7), "success": (62.1, 77.7)},
    ("terminal", "expert"): {"spl": (78.8,), "success": (94.2,)},
    ("terminal", "shortest_path_il"): _SHORTEST_PATH,
    ("shaped", "directpix"): {"spl": (35.9, 54.7), "success": (60.5, 79.0)},
    ("shaped", "gridtopix"): {"spl": (57.6, 69.0), "success": (77.5, 86.4)},
    ("shaped", "gridtopix_then_directpix"): {"spl": (53.6, 69.1), "success": (71.9, 84.9)},
    ("shaped", "expert"): {"spl": (85.3,), "success": (97.5,)},
    ("shaped", "shortest_path_il"): _SHORTEST_PATH,
})

SPEC = TaskSpec(
    name="pointnav",
    description="PointGoal navigation: the grid expert, DirectPix, GridToPix, "
    "GridToPix->DirectPix and the shortest-path imitation baseline, evaluated on the 994 fixed "
    "val episodes.",
    make_env=make_env,
    world_presets=PRESETS,
    pixel_fields=("image_size", "camera_height_m", "hfov_deg", "wall_height_m"),
    learner_presets=TRAIN_PRESETS,
    net_config=net_config,
    train_config=train_config,
    reward_structures=REWARD_STRUCTURES,
    routines=ROUTINES,
    metrics=(
        Metric("spl", "spl", label="SPL", scale=100.0, ylim=(-0.02, 1.02)),
        Metric("success", "success", label="Success", scale=100.0, ylim=(-0.02, 1.02)),
    ),
    title="PointNav {preset}, {reward} reward",
    caption="PointNav, {preset} preset, {reward} reward, {device}; ours on our procedural val "
    "scenes, the paper's on Gibson val (x100).",
    default_preset="cpu-small",
    default_reward="terminal",
    groups={"main": ("expert", "gridtopix", "directpix"),
            "paper": ("expert", "gridtopix", "gridtopix_then_directpix", "directpix")},
    teacher_routine="expert",
    paper=PAPER,
    eval_split="val",
    scales={"cpu": ({"preset": "cpu-small"},), "paper": ({"preset": "paper-64"},)},
)
