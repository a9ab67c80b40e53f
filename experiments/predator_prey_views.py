"""Pictures of predator-prey's two views along one evaluation episode, the predators driven by
a chase heuristic (each moves along the larger axis of its offset to the nearest prey).

Writes ``predator_prey_views.png`` (rows: steps; columns: each predator's pixels view, then its
grid vector drawn as bars) and ``predator_prey_episode.gif`` (predator 0's view, every step).

    python experiments/predator_prey_views.py --n 3 --out results/predator_prey/views
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from g2p_envs.predator_prey import PRESETS, PredatorPrey  # noqa: E402
from g2p_envs.predator_prey.env import DOWN, LEFT, RIGHT, UP  # noqa: E402


def chase(env: PredatorPrey, state) -> jax.Array:
    """int32[n]: each predator steps along the larger axis of its offset to the nearest prey."""
    n = env.cfg.num_predators
    offset = state.pos[None, n:] - state.pos[:n, None]  # [n, P, 2]
    nearest = jnp.argmin(jnp.linalg.norm(offset, axis=-1), axis=1)
    d = offset[jnp.arange(n), nearest]
    horizontal = jnp.abs(d[:, 0]) >= jnp.abs(d[:, 1])
    return jnp.where(horizontal, jnp.where(d[:, 0] > 0, RIGHT, LEFT),
                     jnp.where(d[:, 1] > 0, UP, DOWN)).astype(jnp.int32)


def rollout(env: PredatorPrey, index: int) -> list[dict]:
    params = env.default_params
    reset = jax.jit(env.reset_eval, static_argnames="split")
    step = jax.jit(env.step)
    grid = jax.jit(functools.partial(env.view, "grid"))
    pixels = jax.jit(functools.partial(env.view, "pixels"))
    state, ts = reset(jnp.int32(index), params, split="val")
    frames = []
    for t in range(env.cfg.max_steps + 1):
        frames.append({"t": t, "rgb": np.asarray(pixels(state, params)["rgb"]),
                       "vec": np.asarray(grid(state, params)["vec"]),
                       "collisions": float(ts.metrics["collisions"])})
        if t == env.cfg.max_steps:
            break
        state, ts = step(jax.random.PRNGKey(t), state, chase(env, state), params)
    return frames


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=3)
    p.add_argument("--index", type=int, default=0, help="evaluation episode")
    p.add_argument("--out", default="results/predator_prey/views")
    args = p.parse_args()
    env = PredatorPrey(dataclasses.replace(PRESETS["n3"], num_predators=args.n))
    frames = rollout(env, args.index)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    shown = [frames[t] for t in (0, 8, 16, 25)]
    n = env.cfg.num_predators
    fig, axes = plt.subplots(len(shown), n + 1, figsize=(2.3 * (n + 1), 2.3 * len(shown)),
                             squeeze=False)
    for row, frame in zip(axes, shown, strict=True):
        for i in range(n):
            row[i].imshow(frame["rgb"][i], interpolation="nearest")
            row[i].set_xticks([])
            row[i].set_yticks([])
            row[i].set_title(f"t={frame['t']}: predator {i} (green)", fontsize=7)
        row[n].barh(np.arange(frame["vec"].shape[1]), frame["vec"][0], color="tab:gray")
        row[n].invert_yaxis()
        row[n].set_title(f"grid view of predator 0 (collisions {frame['collisions']:.0f})",
                         fontsize=7)
        row[n].tick_params(labelsize=6)
    fig.suptitle(f"Predator-prey n={n}: pixels (one image per predator) and grid (vector) views")
    fig.tight_layout()
    fig.savefig(out / "predator_prey_views.png", dpi=110)
    plt.close(fig)

    scale = 4
    images = [Image.fromarray(f["rgb"][0]).resize((env.cfg.image_size * scale,) * 2,
                                                  Image.NEAREST) for f in frames]
    images[0].save(out / "predator_prey_episode.gif", save_all=True, append_images=images[1:],
                   duration=200, loop=0)
    print(f"wrote {out / 'predator_prey_views.png'} and {out / 'predator_prey_episode.gif'}")


if __name__ == "__main__":
    main()
