"""FurnMove's SYNC grid network fitted to the CORDIAL loss alone: how close the network can get
to CORDIAL's own optimum without any reward, and what each agent can see of the other.

States come from random walks (both agents draw each of the 13 actions uniformly, from the
training episodes' starts). The task's grid network of the preset (SYNC: grid CNN, LSTM, talk
and reply, a mixture of products of marginals), its recurrent state zeroed at every state,
is trained by Adam on cordial-sync's coordination loss over minibatches of those states, once
per component-logit init gain in ``--gains`` (``NetConfig.component_init_scale``), from the
same key. Logged every few steps: the loss, and the mass the joint policy puts on uncoordinated
joint actions (invalid mass). CORDIAL's optimum in a state with ``n0`` valid individual pairs
and ``n1`` valid object actions is ``0.5 (log 2 n0 + log 2 n1)`` (half the mass spread evenly
on each set).

The coordination of an object action needs the agents' rotations, which each agent sees only
through its 15 x 15 egocentric grid: the other agent's cell carries its rotation relative to
the viewer. The script counts the states in which each agent has the other in its window.

    python experiments/furnmove_cordial_fit.py --preset cpu --out results/furnmove/cordial-fit

Writes ``<out>/<preset>.json``, ``<preset>.md`` and ``<preset>.png`` (loss and invalid mass
against gradient steps, one line per gain).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from g2p_envs.furnmove import PRESETS, FurnMove
from g2p_jax.experiment import device_name
from g2p_jax.networks import flat_distribution, init_params, initial_carry, make_policy
from g2p_jax.ppo import cordial_loss
from g2p_tasks import TASKS
from g2p_tasks.furnmove import NUM_ACTIONS, TRAIN_PRESETS, net_config


def random_walk_states(task: FurnMove, key: jax.Array, walks: int, steps: int):
    """The states of ``walks`` random walks, each the first ``steps`` joint steps of a training
    episode with uniform actions per agent, as a FurnMoveState with leaves
    ``[walks * steps, ...]``."""
    params = task.default_params

    def walk(key):
        state, _ = task.reset(key, params)

        def body(state, key):
            k_act, k_step = jax.random.split(key)
            action = jax.random.randint(k_act, (2,), 0, NUM_ACTIONS)
            nxt, _ = task.step(k_step, state, action, params)
            return nxt, state

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    states = jax.jit(jax.vmap(walk))(jax.random.split(key, walks))
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)


def sees_other(cells: jax.Array) -> jax.Array:
    """bool[N, 2]: whether agent i's grid view (uint8[N, 2, V, V, 9]) holds the other agent
    (one of channels 3-6, its rotation relative to the viewer)."""
    return cells[..., 3:7].sum((2, 3, 4)) > 0


def cordial_optimum(coord: jax.Array) -> jax.Array:
    """f32[N]: CORDIAL's least value in each state, from its coordination types int[N, 169]."""
    n0 = (coord == 0).sum(-1).astype(jnp.float32)
    n1 = (coord > 0).sum(-1).astype(jnp.float32)
    return 0.5 * (jnp.log(2.0 * n0) + jnp.log(2.0 * n1))


def fit(task: FurnMove, preset: str, obs: dict, coord: jax.Array, gain: float, lr: float,
        iters: int, batch: int, log_every: int, seed: int) -> list[dict]:
    """Adam on CORDIAL alone for the preset's SYNC grid net at component init ``gain``;
    ``[{"step", "loss", "invalid_mass"}]`` on the minibatch every ``log_every`` steps (and the
    last). obs: ``{"cells": uint8[N, 2, V, V, 9]}``; coord: int32[N, 169]."""
    cfg = dataclasses.replace(net_config("grid", TRAIN_PRESETS[preset]),
                              component_init_scale=gain)
    net = make_policy(cfg)
    spec = jax.tree.map(lambda v: jax.ShapeDtypeStruct(v.shape[1:], v.dtype), obs)
    params = init_params(net, jax.random.PRNGKey(seed), spec)
    opt = optax.adam(lr)
    opt_state = opt.init(params)
    n = coord.shape[0]

    def loss_fn(params, o, c):
        b = c.shape[0]
        _, pi, _ = net.apply(params, o, initial_carry(net, b, task.num_agents),
                             jnp.ones((b,), bool))
        logits = flat_distribution(pi).logits
        invalid = (jnp.exp(logits) * (c < 0)).sum(-1).mean()
        return cordial_loss(logits, c), invalid

    @jax.jit
    def update(params, opt_state, key):
        idx = jax.random.randint(key, (batch,), 0, n)
        o = jax.tree.map(lambda x: x[idx], obs)
        (loss, invalid), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, o, coord[idx])
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, invalid

    log = []
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), iters)
    for i in range(iters):
        params, opt_state, loss, invalid = update(params, opt_state, keys[i])
        if i % log_every == 0 or i == iters - 1:
            log.append({"step": i + 1, "loss": float(loss), "invalid_mass": float(invalid)})
            print(f"gain {gain:g} step {i + 1}: CORDIAL {float(loss):.3f}, invalid mass "
                  f"{float(invalid):.3f}", file=sys.stderr, flush=True)
    return log


def plot(path: str, fits: dict[str, list[dict]], optimum: float, caption: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    for gain, log in fits.items():
        steps = [r["step"] for r in log]
        ax0.plot(steps, [r["loss"] for r in log], label=f"init gain {gain}")
        ax1.plot(steps, [r["invalid_mass"] for r in log], label=f"init gain {gain}")
    ax0.axhline(optimum, color="k", ls="--", lw=1, label=f"CORDIAL optimum {optimum:.2f}")
    ax0.set(xlabel="gradient steps", ylabel="CORDIAL loss")
    ax1.set(xlabel="gradient steps", ylabel="invalid probability mass", ylim=(0, 1))
    ax0.legend()
    ax1.legend()
    fig.suptitle(caption, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu", choices=sorted(set(PRESETS) & set(TRAIN_PRESETS)))
    p.add_argument("--gains", type=float, nargs="+", default=[0.01, 1.0])
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--iters", type=int, default=2000)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--walks", type=int, default=512)
    p.add_argument("--walk-steps", type=int, default=40)
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/furnmove/cordial-fit")
    args = p.parse_args(argv)
    for name in ("iters", "batch", "walks", "walk_steps", "log_every"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if any(not g > 0 for g in args.gains) or not args.lr > 0:
        p.error("--gains and --lr must be > 0")

    t0 = time.perf_counter()
    task = FurnMove(TASKS["furnmove"].world_config(args.preset))
    states = random_walk_states(task, jax.random.PRNGKey(args.seed), args.walks, args.walk_steps)
    params = task.default_params
    obs = jax.jit(jax.vmap(lambda s: task.view("grid", s, params)))(states)
    coord = jax.jit(jax.vmap(lambda s: task.coordination(s, params)))(states)
    seen = np.asarray(sees_other(obs["cells"]))
    optimum = float(cordial_optimum(coord).mean())
    fits = {f"{g:g}": fit(task, args.preset, obs, coord, g, args.lr, args.iters, args.batch,
                          args.log_every, args.seed) for g in args.gains}
    seconds = time.perf_counter() - t0

    command = ("python experiments/furnmove_cordial_fit.py "
               + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    visibility = {"agent0_sees_agent1": float(seen[:, 0].mean()),
                  "agent1_sees_agent0": float(seen[:, 1].mean()),
                  "both": float((seen[:, 0] & seen[:, 1]).mean()),
                  "neither": float((~seen[:, 0] & ~seen[:, 1]).mean())}
    result = {"command": command, "device": device_name(), "seconds": seconds,
              "states": int(coord.shape[0]), "cordial_optimum": optimum,
              "visibility": visibility, "lr": args.lr, "batch": args.batch, "fits": fits}
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, args.preset)
    with open(base + ".json", "w") as f:
        json.dump(result, f, indent=1)
    caption = (f"FurnMove `{args.preset}`: SYNC grid net on CORDIAL alone, "
               f"{coord.shape[0]} random-walk states, Adam {args.lr:g}, batch {args.batch}")
    lines = [f"{caption}; {device_name()}, {seconds:.0f} s; `{command}`.", "",
             f"CORDIAL's optimum over these states: {optimum:.3f}. The other agent is in the "
             f"grid window of agent 0 in {100 * visibility['agent0_sees_agent1']:.1f}% of "
             f"states, of agent 1 in {100 * visibility['agent1_sees_agent0']:.1f}%, of both "
             f"in {100 * visibility['both']:.1f}%, of neither in "
             f"{100 * visibility['neither']:.1f}%.", "",
             "| init gain | loss, first step | loss, last step | min loss "
             "| invalid mass, last step |",
             "|---|---|---|---|---|"]
    for gain, log in fits.items():
        lines.append(f"| {gain} | {log[0]['loss']:.3f} | {log[-1]['loss']:.3f} | "
                     f"{min(r['loss'] for r in log):.3f} | {log[-1]['invalid_mass']:.3f} |")
    with open(base + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    plot(base + ".png", fits, optimum, caption)
    print(f"wrote {base}.json, .md, .png ({seconds:.0f} s)", file=sys.stderr)
    return result


if __name__ == "__main__":
    main()
