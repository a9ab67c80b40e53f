"""FurnMove's policies without learning, scored under every reward structure: where on the
return landscape a learner starts and where it can get stuck.

Each policy picks a joint action (of the 169) in every state, by weights over the joint actions
of that state's coordination types (``FurnMove.coordination``: -1 uncoordinated, 0 a valid pair
of individual actions, > 0 a valid object action):

- ``uniform``: every joint action alike (the per-agent random policy);
- ``valid``: uniform over the coordinated joint actions (the ``random_valid`` reference);
- ``cordial_optimum``: half the mass uniform over the valid individual pairs, half over the
  valid object actions, the policy the CORDIAL loss alone is minimised by;
- ``object``: uniform over the valid object actions (the TV always moves or turns, if it can);
- ``pass``: both agents Pass (nothing ever fails, nothing moves).

For each: val success, MD-SPL, episode length (joint steps) and one agent's episode return under
each reward structure, every val episode once, key 0. A learner compares policies by return:
where ``pass`` has a higher return than the policies that move the TV, a policy gradient leads
away from moving it.

    python experiments/furnmove_fixed_policies.py --preset cpu --out results/furnmove/fixed-policies

Writes ``<out>/<preset>.json`` and ``<out>/<preset>.md`` (``<preset>-world-<overrides>`` with
``--world FIELD=VALUE``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp

from g2p_envs.core import Env, wrap_for_training
from g2p_envs.furnmove import PRESETS, REWARD_STRUCTURES, FurnMove
from g2p_envs.furnmove import env as fm
from g2p_jax.evaluate import coordination_actor, make_evaluate_actor, summarize
from g2p_jax.experiment import device_name
from g2p_jax.tasks import sort_world_overrides, world_folder
from g2p_tasks import TASKS


def _share(mask: jax.Array) -> jax.Array:
    """f32[..., J]: ``mask`` spread evenly (zero where the mask is empty)."""
    m = mask.astype(jnp.float32)
    return m / jnp.maximum(m.sum(-1, keepdims=True), 1.0)


# Weights f32[B, 169] over the joint actions from their coordination types int32[B, 169].
WEIGHTS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "uniform": lambda types: jnp.ones(types.shape, jnp.float32),
    "valid": lambda types: (types >= 0).astype(jnp.float32),
    "cordial_optimum": lambda types: 0.5 * _share(types == 0) + 0.5 * _share(types > 0),
    "object": lambda types: (types > 0).astype(jnp.float32),
}


def pass_actor(env: Env) -> Callable:
    """Both agents Pass in every state."""
    def act(key, state, env_params):
        n = jax.tree.leaves(state)[0].shape[0]
        return jnp.full((n, env.num_agents), fm.PASS, jnp.int32)

    return act


POLICIES = (*WEIGHTS, "pass")


def score(task: FurnMove, split: str = "val", policies: tuple[str, ...] = POLICIES
          ) -> dict[str, dict]:
    """``{policy: {"success", "md_spl", "length", "return:<structure>" ...}}`` for each of
    ``policies``: the means over the fixed episodes of ``split`` (``length`` in joint steps,
    ``return`` one agent's)."""
    actors = {name: (lambda env, w=w: coordination_actor(env, w)) for name, w in WEIGHTS.items()}
    actors["pass"] = pass_actor
    out: dict[str, dict] = {}
    for name in policies:
        make_actor = actors[name]
        row: dict[str, float] = {}
        for structure, reward in REWARD_STRUCTURES.items():
            env = wrap_for_training(task, reward)
            ev = summarize(jax.jit(make_evaluate_actor(env, make_actor(env), split))(
                task.default_params, jax.random.PRNGKey(0)))
            row.update(success=ev["success"], md_spl=ev["md_spl"], length=ev["length"])
            row[f"return:{structure}"] = ev["return"]
        out[name] = row
    return out


def table(rows: dict[str, dict], caption: str) -> str:
    """The markdown table of :func:`score`'s rows under ``caption``."""
    structures = list(REWARD_STRUCTURES)
    lines = [caption, "",
             "| policy | success | MD-SPL | length (joint steps) | "
             + " | ".join(f"return, {s}" for s in structures) + " |",
             "|---|---|---|---|" + "---|" * len(structures)]
    for name, r in rows.items():
        lines.append(f"| {name} | {100 * r['success']:.1f}% | {100 * r['md_spl']:.1f} | "
                     f"{r['length']:.0f} | "
                     + " | ".join(f"{r[f'return:{s}']:.2f}" for s in structures) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    p.add_argument("--split", default="val", choices=("val", "test"))
    p.add_argument("--out", default="results/furnmove/fixed-policies")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    p.add_argument("--world", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a field of the preset's world, e.g. room_cells=9,10 "
                   "(repeatable); the files are named <preset>-world-<overrides>")
    args = p.parse_args(argv)
    world = sort_world_overrides(args.world)
    try:
        config = TASKS["furnmove"].world_config(args.preset, world)
    except ValueError as err:
        p.error(str(err))
    name = args.preset + ("-" + world_folder(world) if world else "")
    t0 = time.perf_counter()
    task = FurnMove(config)
    rows = score(task, args.split, tuple(args.policies))
    seconds = time.perf_counter() - t0
    command = "python experiments/furnmove_fixed_policies.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    caption = (f"FurnMove `{name}` world, {task.num_eval_episodes(args.split)} "
               f"{args.split} episodes, each once (key 0); {device_name()}, {seconds:.0f} s; "
               f"`{command.strip()}`. Success and MD-SPL x100; return: one agent's episode "
               "return under each reward structure.")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"{name}.json"), "w") as f:
        json.dump({"command": command.strip(), "device": device_name(), "seconds": seconds,
                   "split": args.split, "policies": rows}, f, indent=1)
    text = table(rows, caption)
    with open(os.path.join(args.out, f"{name}.md"), "w") as f:
        f.write(text)
    print(text)
    return rows


if __name__ == "__main__":
    main()
