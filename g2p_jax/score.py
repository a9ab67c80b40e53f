"""Scoring saved policies on their task's fixed episodes, outside training.

    python experiments/evaluate.py results/predator_prey/cpu-1m/n3/shaped/expert.policy
    python experiments/evaluate.py runs/pointnav/cpu-small/terminal/expert/seed0 --split test

A policy is a run directory (``runs/...``), its ``checkpoints/`` folder, or a policy export
(``<results folder>/<routine>.policy``). Its recorded config names the task, the preset, the
reward structure, the task's options and the world overrides it was trained with; the task is
rebuilt from them and the policy scored on the task's fixed episodes of a split, as training's
evaluations score it (:func:`g2p_jax.evaluate.make_evaluate`), with sampled actions and with
each distribution's mode. With its run's own evaluation key (the default), the sampled score of
a run's last checkpoint is the one its metrics recorded at that point.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import jax

from g2p_envs.core import Env, wrap_for_training
from g2p_jax.checkpoint import LoadedPolicy, load_policy
from g2p_jax.evaluate import make_evaluate, summarize
from g2p_jax.experiment import device_name, processor_name, world_field_differences
from g2p_jax.tasks import TaskSpec

ACTIONS = {"sampled": False, "mode": True}  # name -> make_evaluate's ``deterministic``
SPLITS = ("val", "test")


def policy_settings(spec: TaskSpec, config: Mapping[str, Any], reward: str | None = None
                    ) -> dict[str, Any]:
    """The settings (:meth:`TaskSpec.settings`) a policy's recorded ``config`` was trained in,
    under ``reward`` instead of its own structure when given. Raises ValueError naming what
    ``spec`` lacks (a preset or reward structure it no longer has)."""
    preset = config.get("preset")
    if preset not in spec.world_presets:
        raise ValueError(f"it was trained on preset {preset!r}, which {spec.name} does not have "
                         f"(presets: {', '.join(sorted(spec.world_presets))})")
    structure = reward or config.get("reward")
    if structure not in spec.reward_structures:
        raise ValueError(f"reward structure {structure!r} is not one of {spec.name}'s "
                         f"({', '.join(sorted(spec.reward_structures))})")
    options = {o.name: config.get(o.name, o.default) for o in spec.options}
    return spec.settings(preset, structure, options, world=config.get("world_overrides", ()))


def world_differences(spec: TaskSpec, settings: Mapping[str, Any],
                      config: Mapping[str, Any]) -> list[str]:
    """``"field: recorded -> now"`` for each world field where the world the policy was
    trained in (its config's ``world``) differs from the one ``settings`` builds now, e.g.
    after the preset changed; empty when the run recorded no world."""
    differences = world_field_differences(spec, settings, config.get("world")) or []
    return [f"{field}: {theirs} -> {ours}" for field, theirs, ours in differences]


def run_eval_key(policy: LoadedPolicy) -> jax.Array:
    """The key its run's evaluation after its checkpoint's chunk used (the trainer's
    ``fold_in(PRNGKey(seed + 1), chunk)``, chunk = step - 1)."""
    if policy.step is None:
        raise ValueError("a policy without a checkpoint step has no run evaluation key")
    seed = int(policy.config["train"]["seed"])
    return jax.random.fold_in(jax.random.PRNGKey(seed + 1), policy.step - 1)


def score_policy(policy: LoadedPolicy, env: Env, env_params: Any, split: str, key: jax.Array,
                 actions: Sequence[str] = tuple(ACTIONS)) -> dict[str, dict[str, float]]:
    """``{actions: {metric key: mean over the episodes}}``: ``policy`` on the fixed episodes of
    ``split`` of ``env`` (the task wrapped for training under a reward structure), with every
    way of choosing actions in ``actions`` (names of :data:`ACTIONS`), each from ``key``."""
    out = {}
    for name in actions:
        evaluate = jax.jit(make_evaluate(env, policy.view, policy.network, split,
                                         deterministic=ACTIONS[name]))
        out[name] = summarize(evaluate(policy.params, env_params, key))
    return out


def _table(spec: TaskSpec, scores: Mapping[str, Mapping[str, float]]) -> list[str]:
    lines = ["| actions | " + " | ".join(m.heading for m in spec.metrics) + " |",
             "|---" * (len(spec.metrics) + 1) + "|"]
    for name, metrics in scores.items():
        cells = [m.format(metrics.get(m.key)) for m in spec.metrics]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="evaluate.py", description="Score saved policies (run directories or policy "
        "exports) on their task's fixed episodes, with sampled actions and with each "
        "distribution's mode.")
    p.add_argument("policies", nargs="+", metavar="POLICY",
                   help="a run directory, its checkpoints/ folder or a <routine>.policy export")
    p.add_argument("--split", choices=SPLITS, default=None,
                   help="the fixed episodes to score on (default: each task's evaluation split)")
    p.add_argument("--reward", default=None,
                   help="score under this reward structure (default: the policy's own)")
    p.add_argument("--actions", choices=(*ACTIONS, "both"), default="both")
    p.add_argument("--step", type=int, default=None,
                   help="checkpoint step of a run directory (default: its latest)")
    p.add_argument("--key", type=int, default=None, help="evaluation PRNG seed (default: the "
                   "key its run evaluated that checkpoint with)")
    p.add_argument("--out", default=None, help="also write the scores to this JSON file")
    return p.parse_args(argv)


def main(tasks: Mapping[str, TaskSpec], argv: list[str] | None = None) -> list[dict]:
    """Runs the command line ``argv`` (default ``sys.argv[1:]``) over the registered ``tasks``;
    prints one table per policy and returns ``[{"policy", "task", "settings", "step", "split",
    "episodes", "key", "device", "processor", "world_differences", "scores": {actions:
    {metric: mean}}}]``. Every policy is loaded and checked before any env is built; a problem
    exits with one line."""
    args = parse_args(argv)
    if args.out and not os.path.isdir(os.path.dirname(os.path.abspath(args.out))):
        raise SystemExit(f"--out {args.out}: its folder does not exist")
    actions = tuple(ACTIONS) if args.actions == "both" else (args.actions,)
    loaded = []
    for path in args.policies:
        if not os.path.exists(path):
            raise SystemExit(f"{path}: no such run or policy export")
        try:
            policy = load_policy(path, args.step)
        except Exception as err:  # noqa: BLE001 - any unreadable checkpoint is the same answer
            first = str(err).splitlines()[0] if str(err) else ""
            raise SystemExit(f"{path}: not a loadable policy ({type(err).__name__}: "
                             f"{first})") from None
        name = policy.config.get("task")
        if name not in tasks:
            raise SystemExit(f"{path}: trained on task {name!r}, which is not registered "
                             f"(tasks: {', '.join(sorted(tasks))})")
        spec = tasks[name]
        try:
            settings = policy_settings(spec, policy.config, args.reward)
        except ValueError as err:
            raise SystemExit(f"{path}: {err}") from None
        if args.key is None and policy.step is None:
            raise SystemExit(f"{path}: no checkpoint step to take the run's key from; "
                             "pass --key")
        loaded.append((path, policy, spec, settings))

    envs: dict[str, tuple[Env, Any]] = {}
    out = []
    for path, policy, spec, settings in loaded:
        where = spec.path(settings)
        if where not in envs:
            task = spec.build_env(settings)
            envs[where] = (wrap_for_training(task, spec.reward_structures[settings["reward"]]),
                           task.default_params)
        env, env_params = envs[where]
        split = args.split or policy.config["train"].get("eval_split", spec.eval_split)
        try:
            episodes = env.num_eval_episodes(split)
        except (KeyError, ValueError) as err:
            raise SystemExit(f"{path}: {spec.name} has no {split!r} episodes ({err})") from None
        differences = world_differences(spec, settings, policy.config)
        for line in differences:
            print(f"note: {path}: world field {line} (recorded -> now)", file=sys.stderr)
        key = run_eval_key(policy) if args.key is None else jax.random.PRNGKey(args.key)
        scores = score_policy(policy, env, env_params, split, key, actions)
        title = spec.title.format(**settings)
        print(f"{path}: {title}, step {policy.step}, {split} split ({episodes} episodes), "
              f"on {device_name()}")
        print("\n".join(_table(spec, scores)) + "\n")
        out.append({"policy": path, "task": spec.name, "settings": settings,
                    "step": policy.step, "split": split, "episodes": episodes,
                    "key": "run" if args.key is None else args.key, "device": device_name(),
                    "processor": processor_name(), "world_differences": differences,
                    "scores": scores})
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return out
