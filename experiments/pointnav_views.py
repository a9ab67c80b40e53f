"""Pictures of PointNav's two views along one val episode driven by the shortest-path oracle.

Writes ``pointnav_views.png`` (a strip of frames: first-person pixels view on top, egocentric grid
view below, plus the floorplan with the walked path) and ``pointnav_episode.gif`` (every step).

    python experiments/pointnav_views.py --preset cpu-small --out results/pointnav/views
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
from PIL import Image, ImageDraw  # noqa: E402

from g2p_envs.pointnav import PRESETS, PointNav  # noqa: E402
from g2p_envs.pointnav.views import grid_to_rgb  # noqa: E402

ACTION_NAMES = ("STOP", "FORWARD", "LEFT", "RIGHT")


def rollout(env: PointNav, params, index: int):
    """Runs val episode ``index`` with the oracle; returns per-step records (step 0 = reset)."""
    reset = jax.jit(env.reset_eval, static_argnames="split")
    step = jax.jit(env.step)
    oracle = jax.jit(env.oracle_action)
    grid_view = jax.jit(functools.partial(env.view, "grid"))
    pixel_view = jax.jit(functools.partial(env.view, "pixels"))
    state, ts = reset(jnp.int32(index), params, split="val")
    frames = []
    action = None
    while True:
        grid = grid_view(state, params)
        frames.append(
            {
                "t": int(state.t),
                "rgb": np.asarray(pixel_view(state, params)["rgb"][0]),
                "grid": np.asarray(grid["map"][0]),
                "goal": np.asarray(grid["goal"][0]),
                "pos": np.asarray(state.pos[0]),
                "heading": float(state.heading[0]),
                "distance": float(ts.metrics["distance_to_goal"]),
                "action": action,
                "metrics": {k: float(v) for k, v in ts.metrics.items()},
            }
        )
        if bool(ts.done):
            return frames
        action = oracle(state, params)
        state, ts = step(jax.random.key(0), state, action, params)
        action = int(action[0])


def save_strip(env, params, frames, index, path: pathlib.Path, count: int = 8) -> None:
    picks = np.unique(np.linspace(0, len(frames) - 1, count).round().astype(int))
    fig = plt.figure(figsize=(2.0 * (len(picks) + 2), 4.6))
    grid_spec = fig.add_gridspec(2, len(picks) + 2)
    # Floorplan with the walked path (spans both rows, two columns).
    ax = fig.add_subplot(grid_spec[:, :2])
    scene = int(params.val.scene[index])
    solid = np.asarray(params.solid[scene])
    colors = np.asarray(params.palette.solid[scene])
    region = np.asarray(params.region[scene])
    floorplan = np.where((solid > 0)[..., None], 60, 235).astype(np.uint8)
    floorplan = np.broadcast_to(floorplan, solid.shape + (3,)).copy()
    floorplan[solid == 0] = (0.35 * colors[1, region[solid == 0]] + 0.65 * 255).astype(np.uint8)
    size = env.cfg.map_size_m
    ax.imshow(floorplan.transpose(1, 0, 2), origin="lower", extent=[0, size, 0, size])
    path_xy = np.array([f["pos"] for f in frames])
    ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="tab:blue", lw=1.5)
    ax.plot(*path_xy[0], "o", color="tab:blue", ms=6, label="start")
    goal = np.asarray(params.val.goal[index])
    ax.plot(*goal, "*", color="red", ms=12, label="goal")
    for k in picks:
        ax.annotate(str(frames[k]["t"]), frames[k]["pos"], fontsize=7, color="k")
    last = frames[-1]["metrics"]
    ax.set_title(
        f"val episode {index}: success {last['success']:.0f}, SPL {last['spl']:.2f}\n"
        f"d0 {float(params.val.d0[index]):.2f} m, path {last['path_length']:.2f} m",
        fontsize=8,
    )
    ax.legend(fontsize=7, loc="lower right")
    ax.set_xticks([])
    ax.set_yticks([])
    for col, k in enumerate(picks):
        f = frames[k]
        top = fig.add_subplot(grid_spec[0, col + 2])
        top.imshow(f["rgb"], interpolation="nearest")
        prev = "" if f["action"] is None else f" after {ACTION_NAMES[f['action']]}"
        top.set_title(
            f"t={f['t']}{prev}\nrho {f['goal'][0]:.2f} phi {f['goal'][1]:+.2f}", fontsize=7
        )
        bottom = fig.add_subplot(grid_spec[1, col + 2])
        g = f["grid"].shape[0]
        bottom.imshow(grid_to_rgb(f["grid"]), interpolation="nearest")
        bottom.plot([g / 2 - 0.5], [g - 1], "^", color="tab:blue", ms=5)  # the agent
        bottom.set_title(f"grid, geodesic {f['distance']:.2f} m", fontsize=7)
        for a in (top, bottom):
            a.set_xticks([])
            a.set_yticks([])
    fig.suptitle(
        f"PointNav ({env.cfg.map_size_m:.0f} m maps): pixels view (top) and grid view (bottom; "
        "agent at the bottom centre facing up, goal red) along an oracle episode",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_gif(frames, path: pathlib.Path, scale: int = 4) -> None:
    images = []
    for f in frames:
        rgb = Image.fromarray(f["rgb"])
        side = rgb.width * scale if rgb.width < 256 else rgb.width
        rgb = rgb.resize((side, side), Image.NEAREST)
        grid = Image.fromarray(grid_to_rgb(f["grid"])).resize((side, side), Image.NEAREST)
        canvas = Image.new("RGB", (2 * side + 8, side + 22), (255, 255, 255))
        canvas.paste(rgb, (0, 22))
        canvas.paste(grid, (side + 8, 22))
        draw = ImageDraw.Draw(canvas)
        prev = "" if f["action"] is None else ACTION_NAMES[f["action"]]
        draw.text(
            (4, 4),
            f"t={f['t']:3d} {prev:8s} geodesic {f['distance']:.2f} m "
            f"rho {f['goal'][0]:.2f} phi {f['goal'][1]:+.2f}",
            fill=(0, 0, 0),
        )
        images.append(canvas)
    images[0].save(path, save_all=True, append_images=images[1:], duration=120, loop=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu-small", choices=sorted(PRESETS))
    parser.add_argument(
        "--episode",
        type=int,
        default=None,
        help="val episode index (default: the longest of the first 71)",
    )
    parser.add_argument("--out", default="results/pointnav/views")
    args = parser.parse_args()
    env = PointNav(PRESETS[args.preset])
    params = env.default_params
    index = args.episode
    if index is None:
        index = int(np.argmax(np.asarray(params.val.d0)[:71]))
    frames = rollout(env, params, index)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_strip(env, params, frames, index, out / "pointnav_views.png")
    save_gif(frames, out / "pointnav_episode.gif")
    last = frames[-1]["metrics"]
    print(
        f"episode {index}: {len(frames) - 1} steps, success {last['success']:.0f}, "
        f"spl {last['spl']:.3f}; wrote {out}/pointnav_views.png and pointnav_episode.gif"
    )


if __name__ == "__main__":
    main()
