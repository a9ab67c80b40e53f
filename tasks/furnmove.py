"""Furniture moving (cordial-sync's FurnMove), declared: the worlds of :mod:`g2p_envs.furnmove`,
SYNC policies (a mixture of 13 products of marginals, talk-and-reply communication, LSTM) for
the grid expert, GridToPix, GridToPix->DirectPix and DirectPix, a grid expert with independent
marginals and the grid net imitating the env's privileged lookahead beside them, synchronous
A2C with the CORDIAL loss, and the paper's tables 1 and 2 with the appendix's metrics (episode
length, invalid probability mass, final distance)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from g2p_envs.furnmove import NUM_ACTIONS, PRESETS, REWARD_STRUCTURES, FurnMove, FurnMoveConfig
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.tasks import Metric, PaperNumbers, RoutineSpec, TaskSpec


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Learning-side sizes of a preset (the world is :data:`g2p_envs.furnmove.PRESETS`' of the
    same name)."""

    steps: int  # budget of the pixel routines (joint env steps)
    expert_steps: int
    num_envs: int
    hidden_size: int
    feature_size: int
    grid_conv_widths: tuple[int, ...]  # the grid CNN's four convs
    pixel_conv_widths: tuple[int, ...] | None  # None: the Nature-k4 CNN's 32-64-64
    rollout_len: int = 50  # cordial-sync's
    # "a2c": cordial-sync's A3C as synchronous A2C (one pass, GAE lambda 1, raw advantages);
    # "ppo": clipped PPO (4 epochs of 4 minibatches, GAE lambda 0.95, normalised advantages),
    # which learns the task within a CPU budget where A2C did not
    # (results/furnmove/README.md#a2c-and-ppo).
    learner: str = "a2c"
    lr: float = 1e-4  # cordial-sync's Adam lr
    il_lr: float = 1e-4
    il_epochs: int = 1
    il_minibatches: int = 1
    # CORDIAL's weight anneals over cordial-sync's 5000 episodes, counted here in joint steps
    # (the episodes of an untrained policy run to the 250-step limit).
    coordination_anneal_steps: int = 5000 * 250
    # CORDIAL's weight starts at coordination_coef and anneals to coordination_coef x
    # coordination_floor (g2p_jax.ppo.PPOConfig).
    coordination_coef: float = 1.0
    coordination_floor: float = 0.01
    # Gain of the mixture components' logit init (NetConfig.component_init_scale).
    component_init_scale: float = 0.01
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)

    def __post_init__(self) -> None:
        if self.learner not in ("a2c", "ppo"):
            raise ValueError(f"unknown learner {self.learner!r}; choose 'a2c' or 'ppo'")


TRAIN_PRESETS = {
    # The paper's sizes: LSTM 512, grid CNN 32-64-128-256; 500k episodes of the visual agents
    # are about 125M joint steps at the 250-step limit.
    "paper": TrainPreset(steps=125_000_000, expert_steps=125_000_000, num_envs=256,
                         hidden_size=512, feature_size=512, grid_conv_widths=(32, 64, 128, 256),
                         pixel_conv_widths=None),
    # Sized for 2 CPU cores: narrower nets, PPO, three evaluations; the pixel routines are
    # bound by rendering (about 8k states/s at 32x32). Imitation takes 4 epochs of 4
    # minibatches per rollout. CORDIAL's weight anneals over 100k steps: cordial-sync's 5000
    # episodes are about 1% of its budget, and while the weight is high the policy sits at
    # CORDIAL's own optimum and learns nothing from the rewards.
    "cpu": TrainPreset(steps=1_000_000, expert_steps=3_000_000, num_envs=32, hidden_size=128,
                       feature_size=128, grid_conv_widths=(16, 32, 32, 64),
                       pixel_conv_widths=(16, 32, 32), learner="ppo", lr=3e-4, il_lr=1e-3,
                       il_epochs=4, il_minibatches=4, coordination_anneal_steps=100_000,
                       eval_fracs=(0.1, 0.5, 1.0)),
    # Seconds-long runs for smoke tests.
    "test": TrainPreset(steps=2 * 4 * 10 * 20, expert_steps=2 * 4 * 10 * 20, num_envs=4,
                        hidden_size=16, feature_size=16, grid_conv_widths=(8, 8, 8, 8),
                        pixel_conv_widths=(8, 8, 8), rollout_len=10,
                        coordination_anneal_steps=400, eval_fracs=(0.1, 1.0)),
}

# With terminal rewards the cpu preset's learner falls to passing or stalls at the
# coordination-only level (results/furnmove/README.md#a2c-and-ppo): its 13 components start at
# nearly the same marginals and do not separate. Started apart (gain 3.0) under a CORDIAL
# weight of 10 annealed to 1 over 0.5M steps, the pair keeps coordinating and its success
# goes on rising past that level for millions of steps, hence the longer expert budget. Its
# pixel students imitate a stronger teacher than the shaped one's and go on gaining past 1M
# steps, so every routine but the expert gets 2M.
REWARD_LEARNERS = {
    "cpu": {"terminal": dataclasses.replace(
        TRAIN_PRESETS["cpu"], steps=2_000_000, expert_steps=6_000_000, component_init_scale=3.0,
        coordination_coef=10.0, coordination_anneal_steps=500_000, coordination_floor=0.1)},
}

ROUTINES = {
    "expert": RoutineSpec("expert", "grid"),
    # cordial-sync's marginal baseline: the same model with one mixture component.
    "marginal_expert": RoutineSpec("expert", "grid", colour="tab:gray"),
    "gridtopix": RoutineSpec("gridtopix", "pixels"),
    "gridtopix_then_directpix": RoutineSpec("gridtopix_then_directpix", "pixels"),
    "directpix": RoutineSpec("directpix", "pixels"),
    # A diagnostic beside the paper's routines: the SYNC grid network imitating the env's
    # privileged one-step lookahead (oracle_action) with DAgger, as PointNav's shortest-path
    # imitation does for the pixel student.
    "lookahead_il": RoutineSpec("gridtopix", "grid", teacher="oracle", colour="tab:purple"),
}


def net_config(view: str, preset: TrainPreset, mixture_components: int = NUM_ACTIONS
               ) -> NetConfig:
    """SYNC: per agent, the grid CNN on embedded cells (or a Nature-k4 CNN on pixels, standing
    in for cordial-sync's 5 convs with max-pooling), an LSTM, talk-and-reply communication and
    a mixture of ``mixture_components`` products of marginals (cordial-sync's 13), with a
    per-agent critic."""
    common = dict(num_actions=NUM_ACTIONS, hidden_size=preset.hidden_size,
                  feature_size=preset.feature_size, core="lstm", joint=True,
                  mixture_components=mixture_components, comm="talk_reply",
                  component_init_scale=preset.component_init_scale)
    if view == "grid":
        return NetConfig(encoder="grid_cnn", image_key="cells", cell_embedding=8,
                         conv_widths=preset.grid_conv_widths, **common)
    return NetConfig(encoder="nature_cnn_k4", image_key="rgb",
                     conv_widths=preset.pixel_conv_widths, **common)


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    """The config of the task's routine ``routine`` (a key of :data:`ROUTINES`) on ``preset``;
    ``steps`` (None: the preset's budget) overrides the budget."""
    spec = ROUTINES[routine]
    expert = spec.routine == "expert"
    k = 1 if routine == "marginal_expert" else NUM_ACTIONS
    # Both learners: cordial-sync's gamma, entropy and CORDIAL loss.
    common = dict(lr=preset.lr, gamma=0.99, entropy_coef=0.01, max_grad_norm=1.0,
                  coordination_coef=preset.coordination_coef,
                  coordination_floor=preset.coordination_floor,
                  coordination_anneal_steps=preset.coordination_anneal_steps)
    if preset.learner == "ppo":
        ppo = PPOConfig(gae_lambda=0.95, clip=0.2, num_epochs=4, num_minibatches=4,
                        linear_decay=False, **common)
    else:
        # cordial-sync's A3C as synchronous A2C: one pass, GAE lambda 1, raw advantages;
        # plain Adam (cordial-sync uses its amsgrad variant).
        ppo = PPOConfig.a2c(gae_lambda=1.0, normalize_advantage=False, **common)
    return TrainConfig(
        routine=spec.routine, teacher=spec.teacher,
        total_steps=steps or (preset.expert_steps if expert else preset.steps),
        view=spec.view, net=net_config(spec.view, preset, k),
        num_envs=preset.num_envs, rollout_len=preset.rollout_len,
        ppo=ppo,
        il=ILConfig(decay="linear", lr=preset.il_lr, num_epochs=preset.il_epochs,
                    num_minibatches=preset.il_minibatches),
        eval_fracs=preset.eval_fracs, seed=seed,
    )


def make_env(world: FurnMoveConfig, options: Mapping[str, Any]) -> FurnMove:
    return FurnMove(world)


# The paper's tables 1 and 2 (MD-SPL and success in %, @10% / @100%; the expert's one number).
PAPER = PaperNumbers(by="reward", values={
    ("terminal", "directpix"): {"md_spl": (0.0, 0.0), "success": (0.8, 0.8)},
    ("terminal", "gridtopix"): {"md_spl": (1.6, 4.0), "success": (16.4, 24.6)},
    ("terminal", "gridtopix_then_directpix"): {"md_spl": (2.7, 3.1), "success": (19.8, 14.5)},
    ("terminal", "expert"): {"md_spl": (19.2,), "success": (56.0,)},
    ("shaped", "directpix"): {"md_spl": (2.8, 11.2), "success": (22.5, 58.4)},
    ("shaped", "gridtopix"): {"md_spl": (8.4, 9.7), "success": (57.7, 62.0)},
    ("shaped", "gridtopix_then_directpix"): {"md_spl": (7.1, 15.3), "success": (55.3, 68.6)},
    ("shaped", "expert"): {"md_spl": (22.2,), "success": (76.3,)},
})

SPEC = TaskSpec(
    name="furnmove",
    description="FurnMove (two agents carry a TV onto a dresser): the SYNC grid expert, a "
    "marginal grid expert, GridToPix, GridToPix->DirectPix, DirectPix and the grid net "
    "imitating the privileged lookahead, evaluated on the fixed val episodes.",
    make_env=make_env,
    world_presets=PRESETS,
    pixel_fields=("image_size", "camera_height_m", "hfov_deg"),
    learner_presets=TRAIN_PRESETS,
    reward_learners=REWARD_LEARNERS,
    net_config=net_config,
    train_config=train_config,
    reward_structures=REWARD_STRUCTURES,
    routines=ROUTINES,
    metrics=(
        Metric("md_spl", "md_spl", label="MD-SPL", scale=100.0, ylim=(-0.02, 1.02)),
        Metric("success", "success", label="Success", scale=100.0, ylim=(-0.02, 1.02)),
        # The appendix's tables A.3/A.4.
        Metric("ep_length", "ep_length", label="Ep length", higher_is_better=False, fmt=".0f",
               at=("@100%",), plot=False),
        Metric("invalid_mass", "invalid_mass", label="Invalid mass", higher_is_better=False,
               fmt=".3f", at=("@100%",)),
        Metric("final_distance", "final_distance", label="Final dist (m)",
               higher_is_better=False, fmt=".2f", at=("@100%",), plot=False),
        Metric("tvd", "tvd", label="TVD", fmt=".3f", at=("@100%",), plot=False),
    ),
    title="FurnMove {preset}, {reward} reward",
    caption="FurnMove, {preset} preset, {reward} reward, {device}; ours on our procedural val "
    "rooms, the paper's on AI2-THOR's val living rooms (x100).",
    default_preset="cpu",
    default_reward="terminal",
    groups={"main": ("expert", "gridtopix", "directpix"),
            "experts": ("expert", "marginal_expert"),
            "paper": ("expert", "gridtopix", "gridtopix_then_directpix", "directpix")},
    teacher_routine="expert",
    paper=PAPER,
    eval_split="val",
    # Uniform over the valid joint actions is what a pair that has learnt coordination and
    # nothing about the goal does; the lookahead is the env's privileged planner.
    references={"random": "random policy", "random_valid": "random valid joint action",
                "oracle": "privileged lookahead"},
    scales={"cpu": ({"preset": "cpu"},), "paper": ({"preset": "paper"},)},
)
