"""How often does an untrained policy succeed? The learning signal terminal rewards start from.

A policy that has not learned anything yet acts (nearly) at random; under terminal rewards its
only learning signal is the rare episode where it happens to STOP within 0.2 m of the goal. This
script measures that rate for a memoryless random policy with fixed action probabilities (the
softmax of an initial logit bias, as the learners' ``action_bias`` sets it) on a PointNav world's
train episodes, together with the start distances of the world's val episodes and how many
train episodes are easy (the start sees the goal, or the path is nearly straight):

    python experiments/pointnav_explore.py --preset paper --out results/pointnav/explore
    python experiments/pointnav_explore.py --preset paper --world map_size_m=24 min_rooms=6 \\
        max_rooms=12 --tag paper-24m --out results/pointnav/explore

Writes ``OUT/TAG.json`` and appends a row per policy to ``OUT/table.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from g2p_envs.pointnav.config import PRESETS
from g2p_envs.pointnav.env import PointNav
from g2p_jax.experiment import device_name
from g2p_jax.overrides import override_all

# Initial logits of (STOP, FORWARD, LEFT, RIGHT): uniform, and the STOP prior of the presets.
PRIORS = {"uniform": (0.0, 0.0, 0.0, 0.0), "stop-3": (-3.0, 0.0, 0.0, 0.0)}


def line_of_sight(nav: np.ndarray, scene: np.ndarray, start: np.ndarray, goal: np.ndarray,
                  cell: float) -> np.ndarray:
    """Whether the straight segment from each start to its goal crosses navigable cells only.

    Args:
        nav: bool[S, N, N] navigable cells of every scene.
        scene: int[E] each episode's scene.
        start, goal: f[E, 2] metres.
        cell: cell size (m).

    Returns:
        bool[E]; the segments are sampled every cell / 8 of the longest (a corner cut shorter
        than that is missed).
    """
    start = np.asarray(start, np.float64)
    goal = np.asarray(goal, np.float64)
    length = np.hypot(*(goal - start).T).max(initial=0.0)
    f = np.linspace(0.0, 1.0, int(np.ceil(8 * length / cell)) + 2)[None, :, None]
    ij = np.floor((start[:, None] + f * (goal - start)[:, None]) / cell).astype(np.int64)
    ij = np.clip(ij, 0, nav.shape[-1] - 1)
    return nav[np.asarray(scene)[:, None], ij[..., 0], ij[..., 1]].all(axis=-1)


def episode_shapes(env: PointNav, split: str = "train") -> dict[str, float]:
    """Shares of a split's fixed episodes that are easy: the start sees the goal (a straight
    segment of navigable cells), the geodesic is less than 1.1 times the straight-line distance
    (habitat's generator keeps such pairs with probability 20 (ratio - 0.98)^2), d0 under 2 m
    and under 3 m; plus the median d0 (m)."""
    params = env.default_params
    table = getattr(params, split)
    start, goal = np.asarray(table.start), np.asarray(table.goal)
    d0 = np.asarray(table.d0, np.float64)
    sees = line_of_sight(np.asarray(params.nav), np.asarray(table.scene), start, goal,
                         env.cfg.cell_m)
    ratio = d0 / np.maximum(np.hypot(*(start - goal).T), 1e-6)
    return {"episodes": len(d0), "sees_goal": float(sees.mean()),
            "ratio_under_1.1": float(np.mean(ratio < 1.1)),
            "d0_under_2m": float(np.mean(d0 < 2.0)), "d0_under_3m": float(np.mean(d0 < 3.0)),
            "d0_median": float(np.median(d0))}


def random_policy_episodes(
    env: PointNav, logits: tuple[float, ...], num_episodes: int, seed: int = 0
) -> dict[str, np.ndarray]:
    """Run ``num_episodes`` train episodes (one each, to the end) under fixed action logits.

    Returns numpy arrays of length ``num_episodes``: success (f32, 0/1), steps (int32, steps
    taken), d0 (f32, geodesic start distance in m).
    """
    params = env.default_params
    probs = jax.nn.softmax(jnp.asarray(logits, jnp.float32))

    def one(key: jax.Array):
        key, k0 = jax.random.split(key)
        state, _ = env.reset(k0, params)

        def body(carry, k):
            state, done, success, steps = carry
            a = jax.random.choice(k, env.num_actions, p=probs).astype(jnp.int32)
            new_state, ts = env.step(k, state, a[None], params)
            live = ~done
            success = jnp.where(live & ts.done, ts.metrics["success"], success)
            steps = jnp.where(live & ts.done, ts.metrics["episode_steps"], steps)
            state = jax.tree.map(lambda n, o: jnp.where(live, n, o), new_state, state)
            return (state, done | ts.done, success, steps), None

        init = (state, jnp.bool_(False), jnp.float32(0.0), jnp.float32(env.max_steps))
        keys = jax.random.split(key, env.max_steps)
        (_, _, success, steps), _ = jax.lax.scan(body, init, keys)
        return success, steps.astype(jnp.int32), state.d0

    keys = jax.random.split(jax.random.PRNGKey(seed), num_episodes)
    success, steps, d0 = jax.jit(jax.vmap(one))(keys)
    return {"success": np.asarray(success), "steps": np.asarray(steps), "d0": np.asarray(d0)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="cpu-small", choices=sorted(PRESETS))
    p.add_argument("--world", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="overrides of the preset's world (PointNavConfig fields)")
    p.add_argument("--tag", default=None, help="name of the outputs (default: the preset)")
    p.add_argument("--episodes", type=int, default=8192)
    p.add_argument("--out", default="runs/explore")
    args = p.parse_args(argv)
    if args.episodes < 1:
        raise SystemExit("--episodes must be positive")

    try:
        cfg = override_all(PRESETS[args.preset], args.world, flag="--world")
    except ValueError as err:
        raise SystemExit(str(err)) from None
    tag = args.tag or args.preset
    t0 = time.time()
    env = PointNav(cfg)
    build_s = time.time() - t0
    print(f"built {tag} ({cfg.map_size_m:g} m maps, {cfg.min_rooms}-{cfg.max_rooms} rooms) "
          f"in {build_s:.0f}s", flush=True)
    val_d0 = np.asarray(env.default_params.val.d0)
    out = {
        "tag": tag, "preset": args.preset, "world": args.world,
        "map_size_m": cfg.map_size_m, "rooms": [cfg.min_rooms, cfg.max_rooms],
        "device": device_name(),
        "jax": jax.__version__,
        "val_d0": {"median": float(np.median(val_d0)), "mean": float(val_d0.mean()),
                   "p10": float(np.percentile(val_d0, 10)),
                   "p90": float(np.percentile(val_d0, 90)),
                   "frac_under_3m": float(np.mean(val_d0 < 3.0))},
        "train_episodes": episode_shapes(env, "train"),
        "policies": {},
    }
    shapes = out["train_episodes"]
    print(f"  train episodes: {100 * shapes['sees_goal']:.1f}% see the goal, "
          f"{100 * shapes['ratio_under_1.1']:.1f}% geodesic/straight < 1.1, "
          f"{100 * shapes['d0_under_2m']:.1f}% d0 < 2 m", flush=True)
    rows = []
    for name, logits in PRIORS.items():
        t0 = time.time()
        r = random_policy_episodes(env, logits, args.episodes)
        n_succ = int(r["success"].sum())
        total_steps = int(r["steps"].sum())
        res = {
            "logits": list(logits), "episodes": args.episodes, "successes": n_succ,
            "success_rate": n_succ / args.episodes,
            "mean_episode_steps": total_steps / args.episodes,
            # Successes per million env steps: how much signal a learner's budget collects.
            "successes_per_1m_steps": 1e6 * n_succ / max(total_steps, 1),
            "median_d0_of_successes": float(np.median(r["d0"][r["success"] > 0]))
            if n_succ else None,
            "seconds": time.time() - t0,
        }
        out["policies"][name] = res
        print(f"  {name}: {n_succ}/{args.episodes} successes, "
              f"{res['mean_episode_steps']:.1f} steps per episode, "
              f"{res['successes_per_1m_steps']:.1f} per 1M steps", flush=True)
        rows.append(f"| {tag} | {cfg.map_size_m:g} m, {cfg.min_rooms}-{cfg.max_rooms} rooms | "
                    f"{out['val_d0']['median']:.1f} | {100 * out['val_d0']['frac_under_3m']:.1f} | "
                    f"{100 * shapes['sees_goal']:.1f} | {100 * shapes['d0_under_2m']:.1f} | "
                    f"{name} | {res['mean_episode_steps']:.1f} | {n_succ} / {args.episodes} | "
                    f"{res['successes_per_1m_steps']:.1f} |")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"{tag}.json"), "w") as f:
        json.dump(out, f, indent=1)
    table = os.path.join(args.out, "table.md")
    if not os.path.exists(table):
        with open(table, "w") as f:
            f.write("| world | floorplans | val d0 median (m) | val d0 < 3 m (%) | "
                    "train: start sees goal (%) | train: d0 < 2 m (%) | policy | "
                    "steps / episode | successes | per 1M steps |\n"
                    "|---|---|---|---|---|---|---|---|---|---|\n")
    with open(table, "a") as f:
        f.write("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
