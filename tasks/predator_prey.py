"""Visual predator-prey (MPE simple_tag on MJX), declared: n predators (``--n``) on the n3
world of :mod:`g2p_envs.predator_prey` with each preset's image size, the paper's feed-forward
learners (the cpu presets' pixel models add a GRU, and their GridToPix imitates under teacher
forcing), the grid expert, GridToPix, GridToPix->DirectPix and DirectPix, and the team's
episode reward (the sum over predators, the paper's measure) beside one predator's and the
collisions."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from g2p_envs.predator_prey import PRESETS, REWARD_STRUCTURES, PredatorPrey, PredatorPreyConfig
from g2p_jax.distill import ILConfig
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.tasks import PAPER_ROUTINES, Metric, PaperNumbers, TaskOption, TaskSpec


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Learning-side sizes of a preset (the world is :data:`WORLD_PRESETS`' of the same name)."""

    steps: int  # every routine's budget (env steps; each moves all n predators)
    expert_steps: int
    num_envs: int
    rollout_len: int
    conv_widths: tuple[int, ...] | None  # None: the paper's 32-64-64
    feature_size: int = 256
    mlp_layers: tuple[int, ...] = (128, 128)
    lr: float = 3e-4  # the pixel learners' RL
    # The grid expert's: with the reward scale below, 1e-3 took the n = 3 sparse expert from
    # 58.7 to 221.4 team reward in 3M steps (3e-4: 58.7).
    expert_lr: float = 1e-3
    # The critic and the advantages see the rewards times this: +10 per collision, shared by
    # every predator, gives returns of tens, which a value loss clipped at 0.1 per update
    # follows slowly; at 0.1 the n = 3 expert learns 11 times the team reward in the same 3M
    # steps (results/predator_prey/README.md#why-the-grid-experts-learn-slowly).
    reward_scale: float = 0.1
    il_lr: float = 1e-3
    num_minibatches: int = 4
    il_epochs: int = 4
    # Imitation's minibatches per epoch (None: num_minibatches, as PPO's).
    il_minibatches: int | None = None
    # The pixel models' core: "none" (the paper's feed-forward CNN) or "gru" of hidden_size.
    pixel_core: str = "none"
    hidden_size: int = 128
    # A LayerNorm over the pixel models' CNN features (NetConfig.feature_norm). With the GRU,
    # the 32x32 frames' features barely vary across states at initialisation and a student
    # can sit on the imitation loss's starting plateau for its whole budget
    # (results/predator_prey/README.md#the-student-plateau).
    pixel_feature_norm: bool = False
    # GridToPix's teacher-forcing schedule (ILConfig.schedule; GridToPix->DirectPix's imitation
    # phase keeps DAgger). At n = 6, cpu-1m, teacher forcing ended 324.6 team-reward points
    # above DAgger, paired over two seeds: DAgger's student falls back once its own play
    # drives the rollouts (results/predator_prey/README.md#teacher-forcing-against-dagger-at-n--6).
    gridtopix_schedule: str = "dagger"
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)
    # The grid expert's envs per update and PPO minibatches (None: num_envs, num_minibatches).
    # Its budget is fixed in env steps, so more envs per update means fewer updates.
    expert_num_envs: int | None = None
    expert_num_minibatches: int | None = None


TRAIN_PRESETS = {
    # Sized for 2 CPU cores: the expert gets the paper's 3M steps (2 min), the pixel routines
    # 0.3M with a 32x32 image and quarter-width convs (at 40x40 and half width GridToPix's first
    # chunk, compile included, ran at 347 steps/s and the next took over 45 s for 28.8k steps).
    # The pixel models have a GRU of 128 after the CNN, which sees the motion one frame hides
    # (the paper's are feed-forward), and imitation takes 4 epochs of 4 minibatches per update,
    # which a recurrent student needs (results/predator_prey/README.md#a-recurrent-student).
    # GridToPix imitates under teacher forcing throughout.
    "cpu": TrainPreset(steps=300_000, expert_steps=3_000_000, num_envs=64, rollout_len=50,
                       conv_widths=(8, 16, 16), num_minibatches=2, il_epochs=4,
                       il_minibatches=4, pixel_core="gru", pixel_feature_norm=True,
                       gridtopix_schedule="teacher", eval_fracs=(0.1, 0.5, 1.0)),
    # The cpu preset with the pixel routines at 1M steps (about 3.3x).
    "cpu-1m": TrainPreset(steps=1_000_000, expert_steps=3_000_000, num_envs=64, rollout_len=50,
                          conv_widths=(8, 16, 16), num_minibatches=2, il_epochs=4,
                          il_minibatches=4, pixel_core="gru", pixel_feature_norm=True,
                          gridtopix_schedule="teacher", eval_fracs=(0.1, 0.5, 1.0)),
    # The paper's: 84x84, Nature-style CNN 32-64-64 (k4 s2), 3M steps, DAgger (the paper's
    # main schedule; it gives none for this task). The pixel routines
    # step 512 envs per update; the grid expert learns with cpu-1m's 64 envs and 2 minibatches:
    # 3M steps at 512 envs and 4 minibatches (120 updates) gave an n = 6 team reward of 12.1,
    # against 1020.8 with 64 and 2 (940 updates), on the same world
    # (results/predator_prey/README.md#the-paper-preset-on-one-gpu).
    "paper": TrainPreset(steps=3_000_000, expert_steps=3_000_000, num_envs=512, rollout_len=50,
                         conv_widths=None, expert_num_envs=64, expert_num_minibatches=2),
    # Seconds-long runs for smoke tests.
    "test": TrainPreset(steps=2 * 8 * 25 * 10, expert_steps=2 * 8 * 25 * 10, num_envs=8,
                        rollout_len=25, conv_widths=(8, 8, 8), feature_size=16,
                        mlp_layers=(16,), num_minibatches=2, il_epochs=1,
                        eval_fracs=(0.1, 1.0)),
}
# Per preset, the world (``--n`` sets its number of predators): MPE's n3 world with the
# preset's image size (32x32 on CPUs, the paper's 84x84) and all 256 evaluation episodes.
WORLD_PRESETS: dict[str, PredatorPreyConfig] = {
    "cpu": dataclasses.replace(PRESETS["n3"], image_size=32),
    "cpu-1m": dataclasses.replace(PRESETS["n3"], image_size=32),
    "paper": PRESETS["n3"],
    "test": dataclasses.replace(PRESETS["n3"], image_size=32),
}

ROUTINES = dict(PAPER_ROUTINES)


def net_config(view: str, preset: TrainPreset) -> NetConfig:
    """The paper's models: an MLP on the grid vector, the Nature-style CNN (k4 s2 convs,
    linear 256) on pixels, feed-forward or with the preset's recurrent core after the CNN
    (``preset.pixel_core``, with ``preset.pixel_feature_norm``'s LayerNorm between); shared by
    all predators over the agent axis."""
    if view == "grid":
        return NetConfig(encoder="mlp", num_actions=5, vector_keys=("vec",),
                         mlp_layers=preset.mlp_layers, core="none")
    return NetConfig(encoder="nature_cnn_k4", num_actions=5, image_key="rgb",
                     conv_widths=preset.conv_widths, feature_size=preset.feature_size,
                     core=preset.pixel_core, feature_norm=preset.pixel_feature_norm,
                     # (a feed-forward model's config keeps NetConfig's unused default)
                     **({} if preset.pixel_core == "none" else {"hidden_size": preset.hidden_size}))


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    """The config of the task's routine ``routine`` (a key of :data:`ROUTINES`) on ``preset``;
    ``steps`` (None: the preset's budget) overrides the budget."""
    spec = ROUTINES[routine]
    expert = routine == "expert"
    budget = steps or (preset.expert_steps if expert else preset.steps)
    num_envs, num_minibatches = preset.num_envs, preset.num_minibatches
    if expert:
        num_envs = preset.expert_num_envs or num_envs
        num_minibatches = preset.expert_num_minibatches or num_minibatches
    return TrainConfig(
        routine=spec.routine, teacher=spec.teacher, total_steps=budget, view=spec.view,
        net=net_config(spec.view, preset), num_envs=num_envs, rollout_len=preset.rollout_len,
        # MPE's short episodes: gamma 0.95 (the MPE papers' discount), habitat's other PPO
        # settings.
        ppo=PPOConfig(lr=preset.expert_lr if expert else preset.lr, gamma=0.95,
                      num_minibatches=num_minibatches, reward_scale=preset.reward_scale),
        il=ILConfig(lr=preset.il_lr, num_epochs=preset.il_epochs,
                    num_minibatches=preset.il_minibatches or preset.num_minibatches,
                    schedule=preset.gridtopix_schedule if routine == "gridtopix" else "dagger"),
        eval_fracs=preset.eval_fracs, seed=seed,
    )


def make_env(world: PredatorPreyConfig, options: Mapping[str, Any]) -> PredatorPrey:
    return PredatorPrey(dataclasses.replace(world, num_predators=options["n"]))


def _check_n(n: int) -> str | None:
    return None if n >= 3 else "--n must be at least 3 (n // 3 prey)"


# The paper's appendix table "Visual predator-prey": the shaped structure's team episode
# reward at 10% / 100% of the budget (the expert's one number). For n = 6 GridToPix the
# appendix prose gives 237.1 where the table gives 192.5.
PAPER = PaperNumbers(by="n", label="paper (shaped)", values={
    (3, "expert"): {"reward": (65.0,)},
    (3, "gridtopix"): {"reward": (-16.9, 48.7)},
    (3, "gridtopix_then_directpix"): {"reward": (-17.1, 37.9)},
    (3, "directpix"): {"reward": (-27.6, -28.0)},
    (6, "expert"): {"reward": (281.1,)},
    (6, "gridtopix"): {"reward": (52.3, 192.5)},
    (6, "gridtopix_then_directpix"): {"reward": (47.3, 175.5)},
    (6, "directpix"): {"reward": (-71.2, -70.2)},
})

SPEC = TaskSpec(
    name="predator_prey",
    description="Visual predator-prey (MPE simple_tag on MJX): the grid expert, GridToPix, "
    "GridToPix->DirectPix and DirectPix, evaluated by the predators' episode reward on fixed "
    "episodes.",
    make_env=make_env,
    world_presets=WORLD_PRESETS,
    pixel_fields=("image_size", "view_extent"),
    learner_presets=TRAIN_PRESETS,
    net_config=net_config,
    train_config=train_config,
    reward_structures=REWARD_STRUCTURES,
    routines=ROUTINES,
    metrics=(
        # Rewards are shared: the team's is n times one predator's.
        Metric("reward", "team_return"),
        Metric("per-predator", "return", plot=False),
        Metric("collisions", "collisions", fmt=".2f", at=("@100%",)),
    ),
    title="Predator-prey n={n}, {preset}, {reward} reward",
    caption="Predator-prey, n = {n}, {reward} reward, {device}; reward: the team's episode "
    "reward (summed over the predators), per-predator: one predator's, on the fixed evaluation "
    "episodes.",
    default_preset="cpu",
    default_reward="shaped",
    groups={"main": tuple(ROUTINES)},
    teacher_routine="expert",
    options=(TaskOption("n", int, 3, "number of predators (prey: n // 3)", path="n{}",
                        check=_check_n),),
    paper=PAPER,
    eval_split="val",
    # The pixel routines at 1M steps on CPUs (at the cpu preset's 0.3M GridToPix had not
    # started to chase).
    references={"random": "random policy", "oracle": "scripted chaser"},
    scales={"cpu": ({"preset": "cpu-1m", "n": 3}, {"preset": "cpu-1m", "n": 6}),
            "paper": ({"preset": "paper", "n": 3}, {"preset": "paper", "n": 6})},
)
