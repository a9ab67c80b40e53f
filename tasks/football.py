"""Football "3 vs 1 with keeper", declared: the world of :mod:`g2p_envs.football` at each preset's
image size, the paper's learners (parameter-shared PPO over our three players; an MLP of three
64-wide layers on the grid vector, the Nature CNN on the grayscale frame, with a GRU after it
in the ``cpu`` preset; GridToPix's DAgger with exponential decay), the four routines, and the
game score."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from g2p_envs.football import PRESETS, REWARD_STRUCTURES, Football, FootballConfig
from g2p_envs.football.config import NUM_ACTIONS
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.tasks import PAPER_ROUTINES, Metric, PaperNumbers, TaskSpec


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Learning-side sizes of a preset (the world is :data:`WORLD_PRESETS`' of the same name)."""

    steps: int  # the pixel routines' budget (env steps; each moves all three players)
    expert_steps: int
    num_envs: int
    rollout_len: int
    conv_widths: tuple[int, ...] | None  # None: the Nature CNN's 32-64-64
    feature_size: int = 512
    # The pixel models' core: "none" (the paper's feed-forward CNN) or "gru" of hidden_size.
    pixel_core: str = "none"
    hidden_size: int = 128
    lr: float = 2.5e-4
    num_minibatches: int = 4
    il_epochs: int = 4
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)


TRAIN_PRESETS = {
    # Sized for 2 CPU cores: 48 x 36 frames and quarter-width convs for the pixel routines;
    # the grid expert gets the paper's 8M steps (it trains at about 13k steps/s there). The
    # pixel models carry a GRU: one of our frames shows no velocities and no sticky-action
    # state, and a feed-forward student fitted offline to the expert gets no closer to it
    # than the grid vector without them does (results/football/diagnosis/).
    "cpu": TrainPreset(steps=1_000_000, expert_steps=8_000_000, num_envs=64, rollout_len=64,
                       conv_widths=(8, 16, 16), feature_size=128, eval_fracs=(0.1, 0.5, 1.0),
                       pixel_core="gru", hidden_size=128),
    # The paper's: 96 x 72 frames, the Nature CNN, 8M steps.
    "paper": TrainPreset(steps=8_000_000, expert_steps=8_000_000, num_envs=512, rollout_len=64,
                         conv_widths=None),
    # Seconds-long runs for smoke tests.
    "test": TrainPreset(steps=20 * 8 * 16, expert_steps=20 * 8 * 16, num_envs=8,
                        rollout_len=16, conv_widths=(4, 8, 8), feature_size=16,
                        num_minibatches=2, il_epochs=1, eval_fracs=(0.1, 1.0),
                        pixel_core="gru", hidden_size=16),
}
WORLD_PRESETS: dict[str, FootballConfig] = {
    "cpu": dataclasses.replace(PRESETS["paper"], image_width=48, image_height=36,
                               num_eval_episodes=128),
    "paper": PRESETS["paper"],
    "test": PRESETS["test"],
}

ROUTINES = dict(PAPER_ROUTINES)


def net_config(view: str, preset: TrainPreset) -> NetConfig:
    """The paper's models, shared by the three players: three linear layers of 64 on the grid
    vector; the Nature CNN (8/4, 4/2, 3/1 convs, linear 512) on the frame, feed-forward as the
    paper's or with the preset's GRU after it (``preset.pixel_core``)."""
    if view == "grid":
        return NetConfig(encoder="mlp", num_actions=NUM_ACTIONS, vector_keys=("vec",),
                         mlp_layers=(64, 64, 64), core="none")
    return NetConfig(encoder="nature_cnn", num_actions=NUM_ACTIONS, image_key="image",
                     conv_widths=preset.conv_widths, feature_size=preset.feature_size,
                     core=preset.pixel_core, hidden_size=preset.hidden_size)


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    """The config of the task's routine ``routine`` (a key of :data:`ROUTINES`) on ``preset``;
    ``steps`` (None: the preset's budget) overrides the budget."""
    spec = ROUTINES[routine]
    budget = steps or (preset.expert_steps if routine == "expert" else preset.steps)
    return TrainConfig(
        routine=spec.routine, teacher=spec.teacher, total_steps=budget, view=spec.view,
        net=net_config(spec.view, preset), num_envs=preset.num_envs,
        rollout_len=preset.rollout_len,
        # A long horizon for 400-step games: gamma 0.993 (gfootball's own PPO example scripts
        # use 0.997 with clip 0.115 and entropy 0.00155); clip 0.2, entropy 0.01, 4 epochs.
        ppo=PPOConfig(lr=preset.lr, gamma=0.993, clip=0.2,
                      num_minibatches=preset.num_minibatches),
        # The paper's football distillation: DAgger with exponential decay.
        il=ILConfig(decay="exponential", lr=preset.lr, num_epochs=preset.il_epochs,
                    num_minibatches=preset.num_minibatches),
        eval_fracs=preset.eval_fracs, seed=seed,
    )


def make_env(world: FootballConfig, options: Mapping[str, Any]) -> Football:
    """The world as configured (``FootballConfig(checkpoints="grf")`` for GRF's ten zones)."""
    return Football(world)


# The paper's tables 1 and 2: the 3 vs 1 game score (mean goals per test episode).
PAPER = PaperNumbers(by="reward", values={
    ("terminal", "directpix"): {"score": (0.03, 0.07)},
    ("terminal", "gridtopix"): {"score": (0.33, 0.63)},
    ("terminal", "gridtopix_then_directpix"): {"score": (0.35, 0.6)},
    ("terminal", "expert"): {"score": (0.9,)},
    ("shaped", "directpix"): {"score": (0.0, 0.6)},
    ("shaped", "gridtopix"): {"score": (0.37, 0.65)},
    ("shaped", "gridtopix_then_directpix"): {"score": (0.38, 0.61)},
    ("shaped", "expert"): {"score": (0.95,)},
})

SPEC = TaskSpec(
    name="football",
    description="Football 3 vs 1 with keeper (GRF's academy scenario on MJX): the grid expert, "
    "GridToPix, GridToPix->DirectPix and DirectPix, evaluated by the game score on fixed "
    "episodes.",
    make_env=make_env,
    world_presets=WORLD_PRESETS,
    pixel_fields=("image_width", "image_height"),
    learner_presets=TRAIN_PRESETS,
    net_config=net_config,
    train_config=train_config,
    reward_structures=REWARD_STRUCTURES,
    routines=ROUTINES,
    metrics=(
        Metric("score", "score", fmt=".2f", ylim=(0.0, 1.0)),
        Metric("lost", "end_lost", label="lost possession", higher_is_better=False,
               fmt=".2f", at=("@100%",), plot=False),
        Metric("out", "end_out", label="out of play", higher_is_better=False, fmt=".2f",
               at=("@100%",), plot=False),
    ),
    title="Football 3 vs 1, {preset}, {reward} reward",
    caption="Football 3 vs 1 with keeper, {reward} reward, {device}; score: goals per episode "
    "on the fixed evaluation episodes; lost, out: the share of episodes that ended so.",
    default_preset="cpu",
    default_reward="terminal",
    groups={"main": tuple(ROUTINES)},
    teacher_routine="expert",
    paper=PAPER,
    eval_split="val",
    references={"random": "random policy", "oracle": "scripted attack"},
    scales={"cpu": ({"preset": "cpu"},), "paper": ({"preset": "paper"},)},
)
