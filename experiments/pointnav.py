"""PointGoal navigation: the grid expert, DirectPix, GridToPix, GridToPix->DirectPix and the
shortest-path imitation baseline, evaluated on the 994 fixed val episodes.

    python experiments/pointnav.py                      # cpu-small, terminal rewards, main routines
    python experiments/pointnav.py --routine all --reward shaped
    python experiments/pointnav.py --routine gridtopix --teacher runs/.../expert

Writes under ``results/pointnav/<preset>/<reward>/``: ``<routine>.metrics.jsonl``,
``<routine>.config.json``, ``learning_curves.png`` and ``summary.json``
(``{"device", "command", "routines": {routine: {"@10%": {"spl", "success"}, "@100%": ...}}}``).
Checkpoints go to ``runs/pointnav/<preset>/<reward>/<routine>/`` (not committed); an
interrupted run resumes from there when started again with the same arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time

from g2p_envs.core import wrap_for_training
from g2p_envs.pointnav import PRESETS, REWARD_STRUCTURES, PointNav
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
from g2p_jax.rollout import oracle_teacher
from g2p_jax.routines import ROUTINES, TrainConfig

# Routine groups accepted by --routine besides the single routines.
GROUPS = {
    "main": ("expert", "gridtopix", "directpix"),
    "all": ("expert", "gridtopix", "gridtopix_then_directpix", "directpix", "shortest_path_il"),
}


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
    # make it learn in fewer env steps (results/pointnav/cpu-paper-world/).
    expert_num_envs: int | None = None
    # Pixel learners' losses encode their frames in this many rematerialised chunks (memory
    # for compute; see NetConfig.encode_chunks).
    encode_chunks: int = 1


TRAIN_PRESETS = {
    # Half-width convs and a 128-wide GRU; three evaluations (a pixel evaluation of 994
    # episodes costs minutes on 2 cores).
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

VIEWS = {"expert": "grid"}  # every other routine's learner sees pixels


def net_config(view: str, preset: TrainPreset) -> NetConfig:
    common = dict(num_actions=4, polar_keys=("goal",), hidden_size=preset.hidden_size,
                  feature_size=preset.feature_size, action_bias=preset.action_bias)
    if view == "grid":
        return NetConfig(encoder="grid_cnn", image_key="map", conv_widths=preset.grid_conv_widths,
                         **common)
    return NetConfig(encoder="simple_cnn", image_key="rgb", conv_widths=preset.pixel_conv_widths,
                     encode_chunks=preset.encode_chunks, **common)


def train_config(routine: str, preset: TrainPreset, steps: int | None, seed: int) -> TrainConfig:
    view = VIEWS.get(routine, "pixels")
    budget = steps or (preset.expert_steps if routine == "expert" else preset.steps)
    return TrainConfig(
        routine=routine,
        total_steps=budget,
        view=view,
        net=net_config(view, preset),
        num_envs=(preset.expert_num_envs or preset.num_envs) if routine == "expert"
        else preset.num_envs,
        rollout_len=preset.rollout_len,
        ppo=PPOConfig(num_minibatches=preset.num_minibatches),
        il=ILConfig(num_minibatches=preset.il_minibatches or preset.num_minibatches,
                    num_epochs=preset.il_epochs,
                    lr=preset.il_lr),
        eval_fracs=preset.eval_fracs,
        seed=seed,
    )


PAPER = {  # the paper's tables 1 and 2 (PointNav, SPL and success in %, @10% / @100%)
    ("terminal", "directpix"): "0.0 / 0.1 | 0.0 / 0.2",
    ("terminal", "gridtopix"): "45.4 / 63.8 | 63.5 / 81.8",
    ("terminal", "gridtopix_then_directpix"): "44.6 / 59.7 | 62.1 / 77.7",
    ("terminal", "expert"): "78.8 | 94.2",
    ("terminal", "shortest_path_il"): "30.1 / 68.7 | 35.5 / 76.7",
    ("shaped", "directpix"): "35.9 / 54.7 | 60.5 / 79.0",
    ("shaped", "gridtopix"): "57.6 / 69.0 | 77.5 / 86.4",
    ("shaped", "gridtopix_then_directpix"): "53.6 / 69.1 | 71.9 / 84.9",
    ("shaped", "expert"): "85.3 | 97.5",
    ("shaped", "shortest_path_il"): "30.1 / 68.7 | 35.5 / 76.7",
}


def summary_table(summary: dict, reward: str) -> str:
    """Markdown table of a summary (ours x100 like the paper's) beside the paper's numbers."""
    lines = [
        "| routine | SPL @10% / @100% | Success @10% / @100% | env steps | wall time | "
        "paper: SPL | paper: Success |",
        "|---|---|---|---|---|---|---|",
    ]
    for routine in GROUPS["all"]:
        entry = summary["routines"].get(routine)
        if entry is None:
            continue

        def pair(metric, entry=entry):
            vals = [entry.get(k, {}).get(metric) for k in ("@10%", "@100%")]
            return " / ".join("-" if v is None else f"{100 * v:.1f}" for v in vals)
        paper = PAPER.get((reward, routine), "- | -")
        lines.append(f"| {routine} | {pair('spl')} | {pair('success')} | "
                     f"{entry['env_steps'] / 1e6:.2f}M | {entry['wall_seconds'] / 60:.1f} min | "
                     f"{paper} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--routine", default="main", choices=ROUTINES + tuple(GROUPS),
                   help="one routine, or 'main' (expert, gridtopix, directpix) or 'all'")
    p.add_argument("--reward", default="terminal", choices=sorted(REWARD_STRUCTURES))
    p.add_argument("--preset", default="cpu-small", choices=sorted(TRAIN_PRESETS))
    add_run_arguments(p)
    args = p.parse_args(argv)
    check_run_arguments(p, args)
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python", "experiments/pointnav.py"] + [shlex.quote(a) for a in given])
    routines = GROUPS.get(args.routine, (args.routine,))
    preset = TRAIN_PRESETS[args.preset]
    results_dir = os.path.join(args.results, "pointnav", args.preset, args.reward)
    runs_dir = os.path.join(args.runs, "pointnav", args.preset, args.reward)
    os.makedirs(results_dir, exist_ok=True)

    t0 = time.perf_counter()
    task = PointNav(PRESETS[args.preset])
    env = wrap_for_training(task, REWARD_STRUCTURES[args.reward])
    env_params = task.default_params
    print(f"built {args.preset} PointNav in {time.perf_counter() - t0:.1f}s on {device_name()}",
          file=sys.stderr)

    summary = load_summary(results_dir, command)
    mesh = mesh_for(args.devices)
    if mesh is not None:
        summary["devices"] = mesh.size

    def table(summary: dict) -> str:
        return (f"PointNav, {args.preset} preset, {args.reward} reward, {summary['device']}; "
                "ours on our procedural val scenes, the paper's on Gibson val (x100).\n\n"
                + summary_table(summary, args.reward))

    deadline = None if args.time_limit is None else t0 + args.time_limit
    for routine in routines:
        if out_of_time(deadline, routine):
            break
        cfg = apply_run_arguments(train_config(routine, preset, args.steps, args.seed), args)
        run_dir, teacher, teacher_path = prepare_run(routine, runs_dir, args, env)
        if routine == "shortest_path_il":
            teacher = oracle_teacher(env, task.num_actions)
        done = run_and_record(cfg, env, env_params, summary, results_dir, run_dir, command,
                              metrics=("spl", "success"), teacher=teacher,
                              teacher_path=teacher_path,
                              run_info={"preset": args.preset, "reward": args.reward},
                              progress=not args.no_progress, mesh=mesh, table=table,
                              title=f"PointNav {args.preset}, {args.reward} reward",
                              time_limit_s=time_left(deadline))
        if done is None:  # out of time: the same command resumes here
            break
    return summary


if __name__ == "__main__":
    main()
