"""Pictures of football's two views along one evaluation episode, our players driven by the
scripted attack (``Football.oracle_action``), and brax's own viewer of the same episode.

Writes into ``--out``: ``football_views.png`` (rows: steps; columns: player 0's grayscale
frame, the same frame cropped to the attacking half, and player 0's grid vector as bars),
``football_episode.gif`` (player 0's frame cropped to the attacking half, every step) and
``football_episode.html`` (``brax.io.html.render`` of the MJX bodies along the episode).

    python experiments/football_views.py --out results/football/views
"""

from __future__ import annotations

import argparse
import functools
import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from brax.io import html  # noqa: E402
from PIL import Image  # noqa: E402

from g2p_envs.football import END_REASONS, PRESETS, Football  # noqa: E402


def rollout(env: Football, index: int) -> list[dict]:
    """The episode's frames: {"t", "image" uint8[3, H, W, 1], "vec" f32[3, 48], "pos", "vel",
    "end"} per step, the last one the state the episode ended in."""
    params = env.default_params
    reset = jax.jit(env.reset_eval, static_argnames="split")
    step = jax.jit(env.step)
    act = jax.jit(env.oracle_action)
    grid = jax.jit(functools.partial(env.view, "grid"))
    pixels = jax.jit(functools.partial(env.view, "pixels"))
    state, ts = reset(jnp.int32(index), params, split="val")
    frames = []
    for t in range(env.cfg.max_steps + 1):
        end = [name for name in END_REASONS if float(ts.metrics[f"end_{name}"]) == 1.0]
        frames.append({"t": t, "image": np.asarray(pixels(state, params)["image"]),
                       "vec": np.asarray(grid(state, params)["vec"]), "pos": state.pos,
                       "vel": state.vel, "end": end[0] if end else None})
        if bool(ts.done):
            break
        state, ts = step(jax.random.PRNGKey(t), state, act(state, params), params)
    return frames


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--index", type=int, default=0, help="evaluation episode")
    p.add_argument("--out", default="results/football/views")
    args = p.parse_args()
    env = Football(PRESETS["paper"])
    frames = rollout(env, args.index)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    half = env.cfg.image_width // 2  # columns of the attacking half (x >= 0)

    picks = sorted({0, len(frames) // 3, 2 * len(frames) // 3, len(frames) - 1})
    fig, axes = plt.subplots(len(picks), 3, figsize=(11, 2.4 * len(picks)), squeeze=False,
                             gridspec_kw={"width_ratios": [2, 1, 1.2]})
    for row, t in zip(axes, picks, strict=True):
        frame = frames[t]
        image = frame["image"][0, ..., 0]
        row[0].imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        row[0].set_title(f"t={t}: player 0's pixels (the whole pitch)", fontsize=7)
        row[1].imshow(image[:, half:], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ended = f", ended: {frame['end']}" if frame["end"] else ""
        row[1].set_title(f"the attacking half{ended}", fontsize=7)
        for ax in row[:2]:
            ax.set_xticks([])
            ax.set_yticks([])
        row[2].barh(np.arange(frame["vec"].shape[1]), frame["vec"][0], color="tab:gray")
        row[2].invert_yaxis()
        row[2].set_title("player 0's grid view (48 values)", fontsize=7)
        row[2].tick_params(labelsize=6)
    fig.suptitle("Football 3 vs 1 with keeper, the scripted attack: pixels (ours 120, theirs "
                 "200, ball 255, the controlled player 60) and grid views", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "football_views.png", dpi=110)
    plt.close(fig)

    scale = 6
    images = [Image.fromarray(f["image"][0, :, half:, 0]).resize(
        ((env.cfg.image_width - half) * scale, env.cfg.image_height * scale), Image.NEAREST)
        for f in frames]
    images[0].save(out / "football_episode.gif", save_all=True, append_images=images[1:],
                   duration=100, loop=0)
    states = [env.physics.init_pipeline(f["pos"], f["vel"]) for f in frames]
    (out / "football_episode.html").write_text(html.render(env.physics.sys, states))
    print(f"wrote {out}/football_views.png, football_episode.gif and football_episode.html "
          f"({len(frames) - 1} steps, ended: {frames[-1]['end']})")


if __name__ == "__main__":
    main()
