"""Visual predator-prey (MPE simple_tag on MJX): the grid expert, GridToPix,
GridToPix->DirectPix and DirectPix, evaluated by the predators' average episode reward on fixed
episodes.

    python experiments/predator_prey.py                       # cpu preset, n = 3, shaped reward
    python experiments/predator_prey.py --reward sparse
    python experiments/predator_prey.py --preset paper --n 6  # the paper's 3M steps, 84x84

Writes under ``results/predator_prey/<preset>/n<k>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png``, ``table.md`` and ``summary.json``
(``{"device", "command", "routines": {routine: {"@10%": {"reward", "collisions"}, ...}}}``,
``reward`` being the average episode reward of a predator under ``--reward``). Checkpoints go
to ``runs/predator_prey/...`` (not committed); a run resumes from there.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time

from g2p_envs.core import wrap_for_training
from g2p_envs.predator_prey import PRESETS, REWARD_STRUCTURES, PredatorPrey
from g2p_jax.distill import ILConfig
from g2p_jax.experiment import (
    add_run_arguments,
    apply_run_arguments,
    check_run_arguments,
    device_name,
    load_summary,
    mesh_for,
    out_of_time,
    prepare_run,
    run_and_record,
    time_left,
)
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig

ROUTINES = ("expert", "gridtopix", "gridtopix_then_directpix", "directpix")


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Learning-side sizes of a preset (the world is the env's PredatorPreyConfig)."""

    steps: int  # every routine's budget (env steps; each moves all n predators)
    expert_steps: int
    num_envs: int
    rollout_len: int
    image_size: int
    conv_widths: tuple[int, ...] | None  # None: the paper's 32-64-64
    feature_size: int = 256
    mlp_layers: tuple[int, ...] = (128, 128)
    lr: float = 3e-4
    il_lr: float = 1e-3
    num_minibatches: int = 4
    il_epochs: int = 4
    eval_fracs: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)


TRAIN_PRESETS = {
    # 2 CPU cores: the expert gets the paper's 3M steps (2 min), the pixel routines 0.3M with a
    # 32x32 image and quarter-width convs (at 40x40 and half width GridToPix's first chunk,
    # compile included, ran at 347 steps/s and the next took over 45 s for 28.8k steps).
    "cpu": TrainPreset(steps=300_000, expert_steps=3_000_000, num_envs=64, rollout_len=50,
                       image_size=32, conv_widths=(8, 16, 16), num_minibatches=2,
                       il_epochs=2, eval_fracs=(0.1, 0.5, 1.0)),
    # The cpu preset with the pixel routines at 1M steps (about 3.3x): the largest runs a
    # 3-hour session's 2 cores finish for n = 3 and n = 6 together.
    "cpu-1m": TrainPreset(steps=1_000_000, expert_steps=3_000_000, num_envs=64, rollout_len=50,
                          image_size=32, conv_widths=(8, 16, 16), num_minibatches=2,
                          il_epochs=2, eval_fracs=(0.1, 0.5, 1.0)),
    # The paper's: 84x84, Nature-style CNN 32-64-64 (k4 s2), 3M steps.
    "paper": TrainPreset(steps=3_000_000, expert_steps=3_000_000, num_envs=512, rollout_len=50,
                         image_size=84, conv_widths=None),
    # Seconds-long runs for smoke tests.
    "test": TrainPreset(steps=2 * 8 * 25 * 10, expert_steps=2 * 8 * 25 * 10, num_envs=8,
                        rollout_len=25, image_size=32, conv_widths=(8, 8, 8), feature_size=16,
                        mlp_layers=(16,), num_minibatches=2, il_epochs=1,
                        eval_fracs=(0.1, 1.0)),
}


def net_config(view: str, preset: TrainPreset) -> NetConfig:
    """The paper's feed-forward models: an MLP on the grid vector, the Nature-style CNN
    (k4 s2 convs, linear 256) on pixels; shared by all predators over the agent axis."""
    if view == "grid":
        return NetConfig(encoder="mlp", num_actions=5, vector_keys=("vec",),
                         mlp_layers=preset.mlp_layers, core="none")
    return NetConfig(encoder="nature_cnn_k4", num_actions=5, image_key="rgb",
                     conv_widths=preset.conv_widths, feature_size=preset.feature_size,
                     core="none")


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    view = "grid" if routine == "expert" else "pixels"
    budget = steps or (preset.expert_steps if routine == "expert" else preset.steps)
    return TrainConfig(
        routine=routine, total_steps=budget, view=view, net=net_config(view, preset),
        num_envs=preset.num_envs, rollout_len=preset.rollout_len,
        # MPE's short episodes: gamma 0.95 (the MPE papers' discount), habitat's other PPO
        # settings.
        ppo=PPOConfig(lr=preset.lr, gamma=0.95, num_minibatches=preset.num_minibatches),
        il=ILConfig(lr=preset.il_lr, num_epochs=preset.il_epochs,
                    num_minibatches=preset.num_minibatches),
        eval_fracs=preset.eval_fracs, seed=seed,
    )


PAPER = {  # the paper's table A.3 / appendix text (shaped structure, average episode reward)
    (3, "gridtopix"): "48.7", (3, "gridtopix_then_directpix"): "37.9",
    (3, "directpix"): "no meaningful behaviour", (6, "gridtopix"): "237.1",
    (6, "directpix"): "-70.2", (6, "expert"): "281.1",
}


def summary_table(summary: dict, n: int, reward: str) -> str:
    lines = [f"Predator-prey, n = {n}, {reward} reward, {summary['device']}; average episode "
             "reward of a predator on the fixed evaluation episodes.", "",
             "| routine | reward @10% / @100% | collisions @100% | env steps | wall time | "
             "paper (shaped) |", "|---|---|---|---|---|---|"]
    for routine in ROUTINES:
        entry = summary["routines"].get(routine)
        if entry is None:
            continue
        r = [entry.get(k, {}).get("reward") for k in ("@10%", "@100%")]
        pair = " / ".join("-" if v is None else f"{v:.1f}" for v in r)
        hits = entry.get("@100%", {}).get("collisions")
        lines.append(f"| {routine} | {pair} | {'-' if hits is None else f'{hits:.2f}'} | "
                     f"{entry['env_steps'] / 1e6:.2f}M | {entry['wall_seconds'] / 60:.1f} min | "
                     f"{PAPER.get((n, routine), '-')} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--routine", default="main", choices=ROUTINES + ("main",),
                   help="one routine, or 'main' (all four)")
    p.add_argument("--reward", default="shaped", choices=sorted(REWARD_STRUCTURES))
    p.add_argument("--n", type=int, default=3, help="number of predators (prey: n // 3)")
    p.add_argument("--preset", default="cpu", choices=sorted(TRAIN_PRESETS))
    add_run_arguments(p)
    args = p.parse_args(argv)
    check_run_arguments(p, args)
    if args.n < 3:
        p.error("--n must be at least 3 (n // 3 prey)")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python", "experiments/predator_prey.py"] + [shlex.quote(a) for a in given])
    routines = ROUTINES if args.routine == "main" else (args.routine,)
    preset = TRAIN_PRESETS[args.preset]
    where = os.path.join("predator_prey", args.preset, f"n{args.n}", args.reward)
    results_dir, runs_dir = os.path.join(args.results, where), os.path.join(args.runs, where)
    os.makedirs(results_dir, exist_ok=True)

    t0 = time.perf_counter()
    world = dataclasses.replace(PRESETS["n3"], num_predators=args.n, image_size=preset.image_size)
    task = PredatorPrey(world)
    env = wrap_for_training(task, REWARD_STRUCTURES[args.reward])
    print(f"built predator-prey n={args.n} in {time.perf_counter() - t0:.1f}s on "
          f"{device_name()}", file=sys.stderr)
    summary = load_summary(results_dir, command)
    mesh = mesh_for(args.devices)
    deadline = None if args.time_limit is None else t0 + args.time_limit
    for routine in routines:
        if out_of_time(deadline, routine):
            break
        cfg = apply_run_arguments(train_config(routine, preset, args.steps, args.seed), args)
        run_dir, teacher, teacher_path = prepare_run(routine, runs_dir, args, env)
        # The env reports both structures' sums; "reward" is the one trained on.
        done = run_and_record(cfg, env, task.default_params, summary, results_dir, run_dir,
                              command,
                              metrics={"reward": f"reward_{args.reward}",
                                       "collisions": "collisions"},
                              teacher=teacher, teacher_path=teacher_path,
                              run_info={"preset": args.preset, "reward": args.reward, "n": args.n},
                              progress=not args.no_progress, mesh=mesh,
                              table=lambda s: summary_table(s, args.n, args.reward),
                              title=f"Predator-prey n={args.n}, {args.preset}, {args.reward} "
                              "reward",
                              plot={"metrics": (f"reward_{args.reward}", "collisions"),
                                    "ylim": None},
                              time_limit_s=time_left(deadline))
        if done is None:  # out of time: the same command resumes here
            break
    return summary


if __name__ == "__main__":
    main()
