"""Pictures of FurnMove's two views along one evaluation episode, the agents driven by the
env's privileged one-step lookahead (``FurnMove.oracle_action``: every step tries all 169
joint actions on the state and takes one that brings the TV closest to the dresser).

Writes ``furnmove_views.png`` (rows: steps; columns: a top-down map, then each agent's pixels
and grid views) and ``furnmove_episode.gif`` (the map and both agents' pixels, every step).
With ``--score`` it also plays the lookahead on every val episode and writes its success and
MD-SPL to ``lookahead_<preset>.json``: a privileged reference for how hard the episodes are.

    python experiments/furnmove_views.py --preset paper --out results/furnmove/views
    python experiments/furnmove_views.py --preset cpu --score --out results/furnmove/views
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from g2p_envs.furnmove import PRESETS, FurnMove  # noqa: E402
from g2p_envs.furnmove import env as fm  # noqa: E402

# Grid-view channels drawn as colours (later ones on top).
CHANNEL_COLOURS = [(0, (60, 60, 60)), (1, (120, 120, 120)), (2, (40, 140, 40)),
                   (8, (240, 170, 30)), (7, (20, 40, 200))] + \
                  [(3 + r, (220, 40, 40)) for r in range(4)]


def score(env: FurnMove, params, split: str = "val") -> dict:
    """The lookahead's mean episode metrics (success, MD-SPL, episode length in agent steps,
    final distance) over every fixed episode of ``split``, all episodes at once."""
    n = env.num_eval_episodes(split)
    state, ts0 = jax.vmap(env.reset_eval, in_axes=(0, None, None))(jnp.arange(n), params,
                                                                    split)
    act = jax.vmap(lambda s: env.oracle_action(s, params))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    @jax.jit
    def play(state):
        def body(loop, t):
            state, done, metrics = loop
            keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), t), n)
            nxt, ts = step(keys, state, act(state), params)
            new = ts.done & ~done
            metrics = jax.tree.map(lambda m, v: jnp.where(new, v, m), metrics, ts.metrics)
            state = jax.tree.map(lambda a, b: jnp.where(
                done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b), state, nxt)
            return (state, done | ts.done, metrics), None

        (_, done, metrics), _ = jax.lax.scan(body, (state, jnp.zeros((n,), bool), ts0.metrics),
                                             jnp.arange(env.max_steps))
        return done, metrics

    done, metrics = play(state)
    assert bool(done.all())
    return {"split": split, "episodes": n,
            **{k: float(np.mean(np.asarray(v))) for k, v in metrics.items()}}


def top_down(env: FurnMove, params, state) -> np.ndarray:
    """uint8[G, G, 3] map, north up: floor, walls, furniture, dresser, TV, agents."""
    g = env.grid
    xy = np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="ij"), -1)
    free = np.asarray(params.free[state.room])
    img = np.where(free[..., None], 160, 40).astype(np.uint8) * np.ones(3, np.uint8)
    img[np.asarray(params.furniture[state.room])] = fm.MATERIALS["furniture"][0]
    img[np.asarray(env.in_dresser(jnp.asarray(xy), state.dresser))] = fm.MATERIALS["dresser"][0]
    img[np.asarray(env.in_tv(jnp.asarray(xy), state.tv))] = fm.MATERIALS["tv"][0]
    for i, colour in enumerate([(220, 40, 40), (40, 200, 220)]):
        x, y = np.asarray(state.agents[i, :2])
        img[x, y] = colour
    return np.transpose(img, (1, 0, 2))[::-1]  # rows = y from the top


def grid_picture(cells: np.ndarray) -> np.ndarray:
    img = np.full(cells.shape[:2] + (3,), 15, np.uint8)
    for channel, colour in CHANNEL_COLOURS:
        img[cells[..., channel] > 0] = colour
    return img


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    p.add_argument("--index", type=int, default=0, help="val episode")
    p.add_argument("--out", default="results/furnmove/views")
    p.add_argument("--score", action="store_true",
                   help="also score the lookahead on every val episode")
    args = p.parse_args()
    env = FurnMove(PRESETS[args.preset])
    params = env.default_params
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.score:
        result = {"preset": args.preset, **score(env, params)}
        (out / f"lookahead_{args.preset}.json").write_text(json.dumps(result, indent=2) + "\n")
        print(f"lookahead on {args.preset} val: {result}")
    step, act = jax.jit(env.step), jax.jit(lambda s: env.oracle_action(s, params))
    views = jax.jit(lambda s: (env.view("pixels", s, params)["rgb"],
                               env.view("grid", s, params)["cells"]))
    state, ts = env.reset_eval(jnp.int32(args.index), params, "val")
    frames = []
    for t in range(env.max_steps + 1):
        rgb, cells = views(state)
        frames.append({"t": t, "map": top_down(env, params, state), "rgb": np.asarray(rgb),
                       "cells": np.asarray(cells)})
        if t > 0 and bool(ts.done):
            break
        state, ts = step(jax.random.PRNGKey(t), state, act(state), params)
    end = "success" if float(ts.metrics["success"]) else "time limit"
    print(f"episode {args.index}: {len(frames) - 1} joint steps, {end}")

    picks = sorted({0, len(frames) // 3, 2 * len(frames) // 3, len(frames) - 1})
    fig, axes = plt.subplots(len(picks), 5, figsize=(11, 2.3 * len(picks)), squeeze=False)
    for row, t in zip(axes, picks, strict=True):
        f = frames[t]
        panels = [(f["map"], f"t={t}: map (agent 0 red, 1 cyan)")]
        for i in range(2):
            panels += [(f["rgb"][i], f"agent {i}: pixels"),
                       (grid_picture(f["cells"][i]), f"agent {i}: grid (9 channels)")]
        for ax, (img, title) in zip(row, panels, strict=True):
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(title, fontsize=7)
    fig.suptitle(f"FurnMove ({args.preset}): both views along val episode {args.index} "
                 f"({end} after {len(frames) - 1} joint steps)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "furnmove_views.png", dpi=110)
    plt.close(fig)

    size = env.cfg.image_size
    images = []
    for f in frames:
        m = Image.fromarray(f["map"]).resize((size, size), Image.NEAREST)
        row = np.concatenate([np.asarray(m), f["rgb"][0], f["rgb"][1]], axis=1)
        images.append(Image.fromarray(row).resize((row.shape[1] * 3, row.shape[0] * 3),
                                                  Image.NEAREST))
    images[0].save(out / "furnmove_episode.gif", save_all=True, append_images=images[1:],
                   duration=150, loop=0)
    print(f"wrote {out / 'furnmove_views.png'} and {out / 'furnmove_episode.gif'}")


if __name__ == "__main__":
    main()
